import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uns_pose.data.labels import SequenceLabel
from uns_pose.eval.alignment import (
    AccuracyReport,
    alignment_errors,
    evaluate_category_alignment,
    format_evaluation,
    true_reference_from_source,
)
from uns_pose.synthetic.generate import random_similarity

NAMES = ["a", "b", "c", "d"]


def _labels(seed: int = 0) -> tuple[dict, dict]:
    """ZSP-style labels (x_seq = trans x_a) and the {name: world_from_canonical} behind them."""
    rng = np.random.default_rng(seed)
    worlds = {name: random_similarity(rng, 1.0) for name in NAMES}
    labels = {n: SequenceLabel("toy", n, "sample", "a", worlds[n] @ np.linalg.inv(worlds["a"]), worlds[n]) for n in NAMES}
    return labels, worlds


def test_accuracy_report_counts_thresholds_strictly():
    r = AccuracyReport.from_errors([5.0, 10.0, 14.9, 29.9, 30.0, 100.0])
    assert (r.n, r.acc30, r.acc15, r.acc10) == (6, pytest.approx(400 / 6), pytest.approx(300 / 6), pytest.approx(100 / 6))
    assert r.median == pytest.approx((14.9 + 29.9) / 2)
    assert AccuracyReport.from_errors([]).n == 0 and math.isnan(AccuracyReport.from_errors([]).acc30)


def test_true_transform_and_errors_from_zsp_labels():
    labels, worlds = _labels()
    for r, s in (("a", "c"), ("b", "d"), ("d", "a")):
        np.testing.assert_allclose(true_reference_from_source(labels, r, s), worlds[r] @ np.linalg.inv(worlds[s]), atol=1e-9)
    # Exact transforms into b, but d's turned by 40 degrees (and scaled: scale is not evaluated).
    estimate = {s: worlds["b"] @ np.linalg.inv(worlds[s]) for s in NAMES}
    turn = np.eye(4)
    turn[:3, :3] = 1.7 * Rotation.from_rotvec([0, np.deg2rad(40), 0]).as_matrix()
    estimate["d"] = estimate["d"] @ turn
    errors = alignment_errors(estimate, "b", labels)
    assert set(errors) == {"a", "c", "d"}  # not the reference itself
    assert errors["a"] == pytest.approx(0, abs=1e-5) and errors["d"] == pytest.approx(40, abs=1e-5)


def test_category_evaluation_with_automatic_and_random_references():
    labels, worlds = _labels(1)
    pairwise = {(t, s): worlds[t] @ np.linalg.inv(worlds[s]) for t in NAMES for s in NAMES if t != s}
    ev = evaluate_category_alignment("toy", "c", pairwise, labels, n_random=2, seed=0)
    assert ev.reference == "c" and ev.automatic.n == 3 and ev.automatic.acc10 == 100.0
    assert len(ev.random) == 2 and all(r.acc10 == 100.0 for r in ev.random)
    table = format_evaluation([ev, ev])
    assert "| toy | c (auto) | 3 | 100.0 |" in table and "| mean |" in table
