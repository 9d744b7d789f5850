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
    reference_from_source = {s: pairwise[("v0", s)] if s != "v0" else np.eye(4) for s in truth}
    scores = {s: 5.0 + 0.1 * i for i, s in enumerate(truth) if s != "v0"} | {"v1": 40.0}
    return truth, pairwise, reference_from_source, scores


def test_a_flagged_video_takes_the_candidate_the_category_loss_prefers():
    truth, pairwise, reference_from_source, scores = _v1_flipped_and_flagged()
    out, repairs, threshold = repair_alignment(reference_from_source, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3),
                                               config=RepairConfig(adopt=True))
    assert set(repairs) == {"v1"} and threshold < 40
    fixed = repairs["v1"]
    assert fixed.changed and fixed.candidate == "turn 180 about up" and fixed.loss_after < fixed.loss_before
    assert rotation_angle_deg(rotation_of(out["v1"]), rotation_of(truth["v1"])) < 1e-6
    np.testing.assert_allclose(fixed.before, reference_from_source["v1"])
    for s in truth:  # the others are not touched
        if s != "v1":
            np.testing.assert_allclose(out[s], reference_from_source[s])


def test_by_default_the_best_candidate_is_adopted():
    truth, pairwise, reference_from_source, scores = _v1_flipped_and_flagged()
    out, repairs, _ = repair_alignment(reference_from_source, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3))
    assert repairs["v1"].changed and rotation_angle_deg(rotation_of(out["v1"]), rotation_of(truth["v1"])) < 1e-6


def test_without_adopting_the_best_candidate_is_reported_not_adopted():
    truth, pairwise, reference_from_source, scores = _v1_flipped_and_flagged()
    out, repairs, _ = repair_alignment(reference_from_source, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3),
                                       config=RepairConfig(adopt=False))
    suggestion = repairs["v1"]
    assert suggestion.suggested and not suggestion.changed and suggestion.candidate == "turn 180 about up"
    assert rotation_angle_deg(rotation_of(suggestion.after), rotation_of(truth["v1"])) < 1e-6  # the right answer, shown
    np.testing.assert_allclose(out["v1"], reference_from_source["v1"])  # ...but the alignment keeps its own


def test_no_gain_keeps_the_transform():
    truth, pairwise, _ = _category(np.random.default_rng(1))
    reference_from_source = {s: np.linalg.inv(truth["v0"]) @ truth[s] for s in truth}  # every video right
    scores = {s: 5.0 + 0.1 * i for i, s in enumerate(truth) if s != "v0"} | {"v3": 50.0}  # a false alarm
    out, repairs, _ = repair_alignment(reference_from_source, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3),
                                       config=RepairConfig(adopt=True))
    assert not repairs["v3"].suggested and repairs["v3"].candidate == "kept"
    np.testing.assert_allclose(out["v3"], reference_from_source["v3"])


def _v1_flipped_everywhere_unflagged():
    """truth, pairwise and the direct transforms with v1 flipped, and failure scores that flag no one
    (the flip is consistent over v1's pairs, so its paths agree)."""
    truth, pairwise, _ = _category(np.random.default_rng(2))
    reference_from_source = {s: pairwise[("v0", s)] if s != "v0" else np.eye(4) for s in truth}
    scores = {s: 5.0 + 0.1 * i for i, s in enumerate(truth) if s != "v0"}
    return truth, pairwise, reference_from_source, scores


def test_in_a_two_fold_ambiguous_category_a_consistent_flip_is_turned_back():
    truth, pairwise, reference_from_source, scores = _v1_flipped_everywhere_unflagged()
    out, repairs, _ = repair_alignment(reference_from_source, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3), order=2)
    assert set(repairs) == {"v1"}
    turned = repairs["v1"]
    assert turned.reason == "ambiguous turn" and turned.changed and turned.candidate == "turn 180 about up"
    assert turned.loss_after < turned.loss_before
    assert rotation_angle_deg(rotation_of(out["v1"]), rotation_of(truth["v1"])) < 1e-6
    for s in truth:
        if s != "v1":
            np.testing.assert_allclose(out[s], reference_from_source[s])
    again = type(turned).from_json("v1", turned.to_json())
    assert again.reason == "ambiguous turn" and again.changed


def test_the_turn_check_is_only_for_finite_orders_above_one_and_can_only_suggest():
    truth, pairwise, reference_from_source, scores = _v1_flipped_everywhere_unflagged()
    for order in (1, math.inf):  # the paths decide (1); any turn is as good as the paths say (inf)
        out, repairs, _ = repair_alignment(reference_from_source, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3), order=order)
        assert repairs == {} and all(np.allclose(out[s], reference_from_source[s]) for s in truth)
    out, repairs, _ = repair_alignment(reference_from_source, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3), order=2,
                                       config=RepairConfig(ambiguous_turns=False))
    assert repairs == {}
    out, repairs, _ = repair_alignment(reference_from_source, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3), order=2,
                                       config=RepairConfig(adopt=False))
    assert repairs["v1"].suggested and not repairs["v1"].changed
    np.testing.assert_allclose(out["v1"], reference_from_source["v1"])


def test_the_turn_check_leaves_right_videos_and_the_flagged_ones_alone():
    truth, pairwise, _ = _category(np.random.default_rng(3))
    right = {s: np.linalg.inv(truth["v0"]) @ truth[s] for s in truth}
    scores = {s: 5.0 + 0.1 * i for i, s in enumerate(truth) if s != "v0"}
    out, repairs, _ = repair_alignment(right, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3), order=4)
    assert repairs == {} and all(np.allclose(out[s], right[s]) for s in truth)
    truth, pairwise, reference_from_source, scores = _v1_flipped_and_flagged()
    out, repairs, _ = repair_alignment(reference_from_source, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3), order=2)
    assert repairs["v1"].reason == "flagged" and repairs["v1"].changed  # repaired once, not turned again
    assert rotation_angle_deg(rotation_of(out["v1"]), rotation_of(truth["v1"])) < 1e-6


def test_under_any_turn_symmetry_a_repair_changes_the_tilt_and_never_the_turn_about_up():
    from uns_pose.align.symmetry import angle_modulo_symmetry

    truth, _, _ = _category(np.random.default_rng(4))
    pairwise = {(a, b): np.linalg.inv(truth[a]) @ truth[b] for a in truth for b in truth if a != b}
    right = {s: truth[s] for s in truth}
    scores = {s: 5.0 + 0.1 * i for i, s in enumerate(truth) if s != "v0"} | {"v1": 60.0}
    turned = dict(right) | {"v1": _similarity([0.0, 0.0, 1.2], [0.0, 0.0, 0.0]) @ truth["v1"]}  # 69 deg about up
    out, repairs, _ = repair_alignment(turned, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3), order=math.inf)
    assert rotation_angle_deg(rotation_of(out["v1"]), rotation_of(turned["v1"])) < 1.0  # the turn is not the loss's to choose
    tilted = dict(right) | {"v1": _similarity([0.7, 0.0, 0.0], [0.0, 0.0, 0.0]) @ truth["v1"]}  # 40 deg about a horizontal axis
    out, repairs, _ = repair_alignment(tilted, scores, pairwise, "v0", _angle_loss(truth), UP, np.zeros(3), order=math.inf)
    assert repairs["v1"].changed
    assert angle_modulo_symmetry(rotation_of(out["v1"]), rotation_of(truth["v1"]), UP, math.inf) < 1.5


def test_the_turn_checks_screen_goes_through_the_batched_pair_losses_with_the_same_result():
    truth, pairwise, reference_from_source, scores = _v1_flipped_everywhere_unflagged()
    pair_loss = _angle_loss(truth)
    batches = []

    def pair_losses(requests):
        batches.append(len(requests))
        return [pair_loss(*r) for r in requests]

    alone, _, _ = repair_alignment(reference_from_source, scores, pairwise, "v0", pair_loss, UP, np.zeros(3), order=2)
    batched, repairs, _ = repair_alignment(
        reference_from_source, scores, pairwise, "v0", pair_loss, UP, np.zeros(3), order=2, pair_losses=pair_losses
    )
    assert batches and batches[0] == 7 * 7  # every video but the reference, over its 7 aligned partners, in one call
    assert repairs["v1"].changed
    for s in truth:
        np.testing.assert_array_equal(batched[s], alone[s])
