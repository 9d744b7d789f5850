import math

import numpy as np
from scipy.spatial.transform import Rotation

from uns_pose.align.repair import RepairConfig, flag_threshold, repair_alignment
from uns_pose.geometry.transforms import rotation_angle_deg, rotation_of

UP = np.array([0.0, 0.0, 1.0])


def _similarity(rotvec, translation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.from_rotvec(rotvec).as_matrix(), translation
    return T


def _category(rng, n=8):
    """True reference_from_source per video, and pairwise transforms that are right except every
    pair of ``v1`` (turned by a half turn about up, consistently: the case consistency cannot fix)."""
    truth = {"v0": np.eye(4)} | {f"v{i}": _similarity(rng.normal(size=3), rng.normal(size=3)) for i in range(1, n)}
    flip = np.eye(4)
    flip[:3, :3] = Rotation.from_rotvec([0, 0, math.pi]).as_matrix()
    pairwise = {}
    for a in truth:
        for b in truth:
            if a != b:
                T = np.linalg.inv(truth[a]) @ truth[b]  # a <- b
                if "v1" in (a, b):
                    T = (flip @ T) if b == "v1" else (T @ flip)
                pairwise[(a, b)] = T
    return truth, pairwise, flip


def _angle_loss(truth):
    """A pair loss that knows the right answer: the angle (degrees / 180) from the true target <- source."""
    def pair_loss(source, target, target_from_source):
        true = np.linalg.inv(truth[target]) @ truth[source]
        return rotation_angle_deg(rotation_of(target_from_source), rotation_of(true)[None]) / 180

    return pair_loss


def test_flag_threshold_is_the_categorys_own_outlier_bound():
    assert flag_threshold({"a": 5.0, "b": 6.0, "c": 7.0}) == 6.0 + 3 * 1.4826 * 1.0
    assert flag_threshold({"a": 1.0, "b": 2.0}) == math.inf  # too few to tell an outlier


def _v1_flipped_and_flagged():
    """truth, pairwise, the direct transforms (v1 comes out flipped) and failure scores flagging v1."""
    truth, pairwise, _ = _category(np.random.default_rng(0))
    chosen = {s: pairwise[("v0", s)] if s != "v0" else np.eye(4) for s in truth}
    scores = {s: 5.0 + 0.1 * i for i, s in enumerate(truth) if s != "v0"} | {"v1": 40.0}
    return truth, pairwise, chosen, scores


def test_a_flagged_video_takes_the_candidate_the_category_loss_prefers():
    truth, pairwise, chosen, scores = _v1_flipped_and_flagged()
    out, repairs, threshold = repair_alignment(chosen, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3),
                                               config=RepairConfig(adopt=True))
    assert set(repairs) == {"v1"} and threshold < 40
    fixed = repairs["v1"]
    assert fixed.changed and fixed.candidate == "turn 180 about up" and fixed.loss_after < fixed.loss_before
    assert rotation_angle_deg(rotation_of(out["v1"]), rotation_of(truth["v1"])) < 1e-6
    np.testing.assert_allclose(fixed.before, chosen["v1"])
    for s in truth:  # the others are not touched
        if s != "v1":
            np.testing.assert_allclose(out[s], chosen[s])


def test_by_default_the_best_candidate_is_adopted():
    truth, pairwise, chosen, scores = _v1_flipped_and_flagged()
    out, repairs, _ = repair_alignment(chosen, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3))
    assert repairs["v1"].changed and rotation_angle_deg(rotation_of(out["v1"]), rotation_of(truth["v1"])) < 1e-6


def test_without_adopting_the_best_candidate_is_reported_not_adopted():
    truth, pairwise, chosen, scores = _v1_flipped_and_flagged()
    out, repairs, _ = repair_alignment(chosen, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3),
                                       config=RepairConfig(adopt=False))
    suggestion = repairs["v1"]
    assert suggestion.suggested and not suggestion.changed and suggestion.candidate == "turn 180 about up"
    assert rotation_angle_deg(rotation_of(suggestion.after), rotation_of(truth["v1"])) < 1e-6  # the right answer, shown
    np.testing.assert_allclose(out["v1"], chosen["v1"])  # ...but the alignment keeps its own


def test_no_gain_keeps_the_transform():
    truth, pairwise, _ = _category(np.random.default_rng(1))
    chosen = {s: np.linalg.inv(truth["v0"]) @ truth[s] for s in truth}  # every video right
    scores = {s: 5.0 + 0.1 * i for i, s in enumerate(truth) if s != "v0"} | {"v3": 50.0}  # a false alarm
    out, repairs, _ = repair_alignment(chosen, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3),
                                       config=RepairConfig(adopt=True))
    assert not repairs["v3"].suggested and repairs["v3"].candidate == "kept"
    np.testing.assert_allclose(out["v3"], chosen["v3"])
