"""Every discrete choice of the alignment survives float noise: inputs perturbed by ~1e-12 (or one
float32 ulp where the computation is float32) give the same choices, and exact ties go to the fixed
order, whatever rounds lowest."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uns_pose.align.graph import choose_reference, disagreement, paths, reference_ties, second_round_anchors, transforms_for_reference
from uns_pose.align.ransac import PairSolver
from uns_pose.align.repair import RepairConfig, repair_alignment
from uns_pose.align.symmetry import disagreement_modulo_symmetry, estimate_symmetry
from uns_pose.choice import FLOAT64_RTOL, order_stable
from uns_pose.features.neural_mesh import NeuralMesh
from uns_pose.features.offline import orientation_histogram
from uns_pose.geometry.transforms import rotation_angle_deg, rotation_of

UP = np.array([0.0, 0.0, 1.0])
FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])  # a half turn about up


def _category(seed: int, n: int = 9, noise_deg: float = 2.0):
    """{video: reference_from_video} (v0 the identity) and noisy pairwise transforms, with v3 turned by
    a half turn about up against every other video and v5's pairs with v1, v2 turned: a category with
    a consistent flip, a few inconsistent edges and real, non-tied costs."""
    rng = np.random.default_rng(seed)
    names = [f"v{i}" for i in range(n)]
    truth = {"v0": np.eye(4)}
    for s in names[1:]:
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec([0, 0, rng.uniform(-np.pi, np.pi)]).as_matrix() * rng.uniform(0.5, 2)
        T[:3, 3] = rng.normal(size=3)
        truth[s] = T
    pairwise = {}
    for a in names:
        for b in names:
            if a < b:
                T = np.linalg.inv(truth[a]) @ truth[b]
                if "v3" in (a, b):
                    T = FLIP @ T if a == "v3" else T @ FLIP
                if (a, b) in (("v1", "v5"), ("v2", "v5")):
                    T = T @ FLIP
                wobble = np.eye(4)
                wobble[:3, :3] = Rotation.from_rotvec(rng.normal(scale=math.radians(noise_deg), size=3)).as_matrix()
                pairwise[(a, b)] = T @ wobble
                pairwise[(b, a)] = np.linalg.inv(pairwise[(a, b)])
    return names, truth, pairwise


def _perturbed(pairwise: dict, rng, size: float = 1e-12) -> dict:
    return {k: T + size * rng.normal(size=(4, 4)) * np.abs(T).max() for k, T in pairwise.items()}


def _angle_loss(truth, floor: float = 0.05):
    """A pair loss that knows the right answer: ``floor`` + the angle (degrees / 180) from the true target <- source."""
    def pair_loss(source, target, target_from_source):
        true = np.linalg.inv(truth[target]) @ truth[source]
        return rotation_angle_deg(rotation_of(target_from_source), rotation_of(true)[None]) / 180 + floor

    return pair_loss


def _choices(names, truth, pairwise):
    """Every discrete outcome of the category level: reference, ties, which transform each video
    got (as the index of the nearest of its paths), the failure ranking, the symmetry order, the
    flagged videos and the repair's picks, and the second round's anchors."""
    reference, scores = choose_reference(pairwise, names)
    chosen = transforms_for_reference(pairwise, names, reference)
    failure = disagreement(pairwise, names, reference, chosen)
    others = [s for s in names if s != reference]
    source_paths = {s: paths(pairwise, names, reference, s) for s in others}
    picked = {s: int(np.argmin([np.abs(chosen[s] - P).max() for P in source_paths[s]])) for s in others}
    symmetry = estimate_symmetry({s: chosen[s] for s in others}, source_paths, UP)
    modulo = disagreement_modulo_symmetry({s: chosen[s] for s in others}, source_paths, symmetry)
    ranking = [others[i] for i in order_stable([-failure[s] for s in others], FLOAT64_RTOL, 180.0)]
    truth_r = {s: np.linalg.inv(truth[reference]) @ truth[s] for s in names}
    after, repairs, _ = repair_alignment(chosen, {s: modulo[s] for s in others}, pairwise, reference, _angle_loss(truth_r), UP,
                                         np.zeros(3), symmetry.order, RepairConfig())
    repaired = {s: (r.candidate, r.adopted, r.reason) for s, r in repairs.items()}
    anchors = second_round_anchors(pairwise, names, names[:3])
    return reference, reference_ties(scores), picked, ranking, symmetry.order, repaired, anchors, chosen, after


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_category_choices_survive_a_1e_12_perturbation_of_every_transform(seed):
    names, truth, pairwise = _category(seed)
    base = _choices(names, truth, pairwise)
    rng = np.random.default_rng(100 + seed)
    for _ in range(3):
        again = _choices(names, truth, _perturbed(pairwise, rng))
        assert again[:7] == base[:7]
        for before, after in ((base[7], again[7]), (base[8], again[8])):  # the transforms follow, to the perturbation's size
            assert max(np.abs(before[s] - after[s]).max() for s in names) < 1e-9


def test_exactly_tied_references_go_to_the_first_name_however_they_round():
    # Every pairwise transform exact: all references score 0 up to float noise; the tie is reported
    # and goes to the first name, under any perturbation of the noise.
    names, truth, _ = _category(0, noise_deg=0.0)
    exact = {(a, b): np.linalg.inv(truth[a]) @ truth[b] for a in names for b in names if a != b}
    rng = np.random.default_rng(7)
    for pairwise in [exact] + [_perturbed(exact, rng) for _ in range(3)]:
        reference, scores = choose_reference(pairwise, names)
        assert reference == "v0" and reference_ties(scores) == names


def test_a_repair_reports_before_and_after_from_one_evaluation_and_never_raises_the_loss():
    # The direct transforms from v0: v3 comes out turned by a half turn. v3, v4 and v5 are flagged;
    # v3's repair makes it a trusted partner of the others in the second round, so their sums gain
    # a term between the rounds (each at least ``floor``): before and after must still come from the
    # same evaluation (they did not: a repair read 2.277 -> 2.453 on the sample's car).
    names, truth, pairwise = _category(3)
    chosen = {s: np.eye(4) if s == "v0" else pairwise[("v0", s)] for s in names}
    scores = {s: 1.0 + 0.1 * i for i, s in enumerate(names) if s != "v0"} | {"v3": 90.0, "v4": 80.0, "v5": 70.0}
    for config in (RepairConfig(), RepairConfig(rounds=3)):
        after, repairs, _ = repair_alignment(chosen, scores, pairwise, "v0", _angle_loss(truth, floor=0.5), UP, np.zeros(3), 1, config)
        assert set(repairs) == {"v3", "v4", "v5"} and repairs["v3"].changed
        assert rotation_angle_deg(rotation_of(after["v3"]), rotation_of(truth["v3"])) < 10
        for s, r in repairs.items():
            assert r.loss_after <= r.loss_before, (s, r.loss_before, r.loss_after)
            assert r.loss_after <= (1 - config.min_gain) * r.loss_before if r.changed else r.loss_after == r.loss_before
            np.testing.assert_array_equal(after[s], r.after if r.changed else chosen[s])
            np.testing.assert_array_equal(r.before, chosen[s])


def test_the_orientation_histogram_is_continuous_at_the_bin_edges():
    # Gradients at exactly 0, 45, 90 ... degrees (bin edges, common in rendered images) and one
    # float32 ulp either side: the histogram moves by float noise, not by a whole bin.
    angles = np.radians(np.arange(-180, 180, 45.0))
    gx, gy = np.cos(angles).astype(np.float32), np.sin(angles).astype(np.float32)
    hist = orientation_histogram(gx[None], gy[None])[:, 0]  # (8, n)
    for direction in (np.inf, -np.inf):
        nudged = orientation_histogram(np.nextafter(gx, np.float32(direction))[None], gy[None])[:, 0]
        assert np.abs(nudged - hist).max() < 1e-6
    np.testing.assert_allclose(hist.sum(0), np.hypot(gx, gy), rtol=1e-6)  # each pixel's magnitude is shared out, none lost
    assert np.all(np.sort(hist, 0)[-2] > 0.4)  # on an edge, shared equally between its two bins
    assert np.array_equal(orientation_histogram(np.zeros((2, 2)), np.zeros((2, 2))), np.zeros((8, 2, 2)))


def _nudged(mesh: NeuralMesh, rng) -> NeuralMesh:
    """The mesh with its vertices moved by 1e-12 of its size and its features by one float32 ulp."""
    features = mesh.features.astype(np.float32)
    up = rng.random(features.shape) < 0.5
    features = np.where(up, np.nextafter(features, np.float32(np.inf)), np.nextafter(features, np.float32(-np.inf)))
    vertices = mesh.vertices + 1e-12 * np.abs(mesh.vertices).max() * rng.normal(size=mesh.vertices.shape)
    return NeuralMesh(
        sequence=mesh.sequence,
        vertices=vertices,
        faces=mesh.faces,
        features=np.where(mesh.valid[..., None], features, 0),
        valid=mesh.valid,
        view_ids=mesh.view_ids,
        backbone=mesh.backbone,
    )


def test_a_pair_keeps_its_winning_hypothesis_when_its_inputs_move_by_float_noise(tiny_sample, tmp_path):
    from uns_pose.align.stage import AlignStageConfig, run_align
    from uns_pose.features.backbone import FeatureConfig

    result = run_align(AlignStageConfig(category="car", data=tiny_sample, out=tmp_path, features=FeatureConfig(features="offline")),
                       progress=False)
    source, reference = (result.meshes[s] for s in sorted(result.alignment.reference_from_source))
    base = PairSolver(source, reference).solve()
    rng = np.random.default_rng(0)
    for _ in range(2):
        again = PairSolver(_nudged(source, rng), _nudged(reference, rng)).solve()
        assert again.origin == base.origin
        assert int(np.argmin(np.abs(again.losses - again.loss))) == int(np.argmin(np.abs(base.losses - base.loss)))
        assert again.loss == pytest.approx(base.loss, rel=1e-4)
        np.testing.assert_allclose(again.reference_from_source, base.reference_from_source, atol=1e-4)
