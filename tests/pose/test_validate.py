import numpy as np
import pytest

from uns_pose.align.category import CategoryAlignment
from uns_pose.pose.augment import ContextFrames
from uns_pose.pose.validate import absence_threshold, check_heldout, heldout_sequence, split_frames


def _alignment(scores: dict) -> CategoryAlignment:
    return CategoryAlignment(
        reference="r",
        reference_from_source={s: np.eye(4) for s in scores},
        failure_score=scores,
        loss={s: 0.0 for s in scores},
        reference_scores={},
        alpha=0.2,
        tau=float("inf"),
    )


def test_the_most_consistent_non_reference_video_is_held_out():
    assert heldout_sequence(_alignment({"r": 0.0, "a": 9.0, "b": 2.0, "c": 2.0})) == "b"  # ties by name
    assert heldout_sequence(_alignment({"r": 0.0, "a": 1.0})) is None  # two videos: both are needed


def test_split_and_errors_against_the_alignment_cameras():
    n = 6
    cams = np.stack([np.eye(4)] * n)
    frames = ContextFrames(np.zeros((n, 8, 8, 3), np.uint8), np.zeros((n, 8, 8), np.uint8), np.stack([np.eye(3)] * n), cams,
                           np.zeros((n, 4)), ["a", "a", "b", "b", "c", "c"])
    train, held = split_frames(frames, "b")
    assert train.sequences == ["a", "a", "c", "c"] and held.sequences == ["b", "b"] and len(held) == 2
    assert split_frames(frames, None) == (frames, None)

    class Turned:  # an estimator that is always 90 degrees off about z
        def estimate_many(self, images, Ks):
            from types import SimpleNamespace

            T = np.eye(4)
            T[:2, :2] = [[0, -1], [1, 0]]
            return [SimpleNamespace(camera_from_object=T) for _ in images]

    np.testing.assert_allclose(check_heldout(Turned(), held).errors, [90.0, 90.0], atol=1e-6)


def test_the_absence_threshold_sits_where_the_two_errors_sum_least():
    present, absent = np.array([0.8, 0.9, 0.85]), np.array([0.5, 0.6])
    t = absence_threshold(present, absent)  # no error either way: just above the highest empty image
    assert 0.6 < t < 0.6 + 1e-12 and (present >= t).all() and (absent < t).all()
    # Overlap: one object scores below an empty image; missing it (1/3) costs less than calling that image an object (1/2).
    t = absence_threshold(np.array([0.55, 0.8, 0.9]), np.array([0.5, 0.6]))
    assert t == pytest.approx(0.6) and t > 0.6
    # Nothing separates them: every threshold costs the same, the lowest (call everything an object) wins.
    assert absence_threshold(np.array([0.5]), np.array([0.5])) < 0.5
