import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uns_pose.align.symmetry import angle_modulo_symmetry, disagreement_modulo_symmetry, estimate_symmetry, turns_about

UP = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])


def _turn(degrees: float, axis=UP) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(degrees) * np.asarray(axis) / np.linalg.norm(axis)).as_matrix()
    return T


def _category(turn, rng, n=10, paths=10, wrong=0.3):
    """Chosen transforms and their paths: each path the chosen one with a few degrees of noise,
    a fraction ``wrong`` of them also turned by ``turn(rng)`` (4, 4)."""
    chosen = {f"v{i}": np.eye(4) @ _turn(rng.uniform(0, 360), rng.normal(size=3)) for i in range(n)}
    candidates = {}
    for s, C in chosen.items():
        candidates[s] = [(turn(rng) if rng.uniform() < wrong else np.eye(4)) @ _turn(rng.uniform(0, 4), rng.normal(size=3)) @ C
                         for _ in range(paths)]
    return chosen, candidates


def test_turns_about_up_and_the_angle_modulo_them():
    G = turns_about(UP, 4)
    assert G.shape == (4, 3, 3)
    np.testing.assert_allclose(G @ UP, np.tile(UP, (4, 1)), atol=1e-12)  # turns about up keep up
    R = Rotation.from_rotvec([0.3, 1.0, -0.4]).as_matrix()
    half = _turn(180)[:3, :3] @ R
    assert angle_modulo_symmetry(R, half, UP, 1) == pytest.approx(180, abs=1e-6)
    assert angle_modulo_symmetry(R, half, UP, 2) == pytest.approx(0, abs=1e-6)
    assert angle_modulo_symmetry(R, _turn(37)[:3, :3] @ R, UP, 2) == pytest.approx(37, abs=1e-6)
    assert angle_modulo_symmetry(R, _turn(37)[:3, :3] @ R, UP, math.inf) < 0.6  # a 1-degree grid of turns
    tilted = _turn(20, [1.0, 0, 0])[:3, :3] @ R  # a tilt is not forgiven by any turn about up
    assert angle_modulo_symmetry(R, tilted, UP, math.inf) > 15


@pytest.mark.parametrize("turn, order", [
    (lambda rng: np.eye(4), 1),  # paths agree: no ambiguity
    (lambda rng: _turn(180), 2),  # front/back
    (lambda rng: _turn(90 * rng.integers(1, 4)), 4),
    (lambda rng: _turn(rng.uniform(40, 320)), math.inf),  # a body of revolution
    (lambda rng: _turn(180, [1.0, 0.3, 0]), 1),  # upside-down flips are failures, not a symmetry about up
])
def test_the_order_is_read_from_the_path_disagreements(turn, order):
    chosen, candidates = _category(turn, np.random.default_rng(0))
    found = estimate_symmetry(chosen, candidates, UP)
    assert found.order == order, found
    plain = {s: np.median([np.degrees(Rotation.from_matrix(P[:3, :3] @ chosen[s][:3, :3].T).magnitude()) for P in paths])
             for s, paths in candidates.items()}
    modulo = disagreement_modulo_symmetry(chosen, candidates, found)
    for s in chosen:  # forgiving the symmetry never raises a score, and leaves only the noise for a symmetry it found
        assert modulo[s] <= plain[s] + 1e-6
        if order != 1:
            assert modulo[s] < 5
    assert found.describe().startswith("symmetric" if order != 1 else "not symmetric")
