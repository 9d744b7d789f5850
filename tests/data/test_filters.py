import numpy as np

from uns_pose.data.co3d import read_category
from uns_pose.data.filters import FilterConfig, filter_video, mask_coverage, viewpoint_bins, viewpoint_coverage


def test_viewpoint_bins_are_38_unit_directions():
    bins = viewpoint_bins()
    assert bins.shape == (38, 3)
    np.testing.assert_allclose(np.linalg.norm(bins, axis=1), 1.0)
    assert len(np.unique(bins.round(6), axis=0)) == 38


def test_viewpoint_coverage_counts_bins():
    bins = viewpoint_bins()
    assert viewpoint_coverage(bins[:6] * 3.0, np.zeros(3)) == 6 / 38
    assert viewpoint_coverage(np.repeat(bins[:1], 5, 0), np.zeros(3)) == 1 / 38


def test_mask_coverage():
    assert mask_coverage([np.ones((4, 4)), np.zeros((4, 4))]) == 0.5
    assert mask_coverage([np.full((2, 2), 0.4)]) == 0.0


def test_each_failing_video_fails_only_its_rule(tiny_sample):
    expected = {"car_far": "mask_coverage", "car_offcenter": "centred_frames", "car_narrow": "viewpoint_coverage"}
    for video in read_category(tiny_sample, "car").videos:
        result = filter_video(video, [video.mask(i) for i in range(len(video))], FilterConfig())
        failed = [r.name for r in result.rules if not r.passed]
        if video.sequence in expected:
            assert failed == [expected[video.sequence]], (video.sequence, result.reason)
            assert not result.kept and result.reason != "kept"
        else:
            assert result.kept, (video.sequence, result.reason)
        for rule in result.rules:
            assert 0.0 <= rule.value <= 1.0
