import numpy as np
import pytest

from uns_pose.data.co3d import read_category
from uns_pose.data.filters import FilterConfig, filter_video, mask_coverage, mask_span, viewpoint_bins, viewpoint_coverage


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


def test_mask_span_is_the_extent_not_the_pixel_count():
    rod = np.zeros((30, 40))
    rod[14:17, 2:38] = 1  # three pixels thick, most of the width
    assert abs(mask_span(rod) - np.hypot(35, 2) / 50) < 1e-6 and mask_coverage([rod]) < 0.1
    speck = rod.copy()
    speck[0, 0] = 1  # a stray pixel (under 1 % of the foreground) does not stretch the span
    assert mask_span(speck) == mask_span(rod)
    assert mask_span(np.zeros((5, 5))) == 0.0


@pytest.mark.parametrize("size_rule, rule_a", [("span", "object_span"), ("pixels", "mask_coverage")])
def test_each_failing_video_fails_only_its_rule(tiny_sample, size_rule, rule_a):
    expected = {"car_far": rule_a, "car_offcenter": "centred_frames", "car_narrow": "viewpoint_coverage"}
    for video in read_category(tiny_sample, "car").videos:
        result = filter_video(video, [video.mask(i) for i in range(len(video))], FilterConfig(size_rule=size_rule))
        assert {r.name for r in result.unused} == {"object_span", "mask_coverage"} - {rule_a}  # measured, reported, not applied
        failed = [r.name for r in result.rules if not r.passed]
        if video.sequence in expected:
            assert failed == [expected[video.sequence]], (video.sequence, result.reason)
            assert not result.kept and result.reason != "kept"
        else:
            assert result.kept, (video.sequence, result.reason)
        for rule in result.rules:
            assert 0.0 <= rule.value <= 1.0


def test_a_thin_well_framed_object_is_kept_and_a_far_one_rejected(tmp_path):
    from uns_pose.synthetic.generate import SampleConfig, make_video

    config = SampleConfig(frames_per_video=10)
    for kind, kept in (("good", True), ("far", False)):
        video, _ = make_video(tmp_path, "bicycle", f"bicycle_{kind}", kind, np.random.default_rng(3), config)
        masks = [video.mask(i) for i in range(len(video))]
        result = filter_video(video, masks)
        assert result.kept is kept, result.reason
        if kept:  # the paper's pixel rule would have thrown it away: it is thin, not far
            assert mask_coverage(masks) < 0.10 and not filter_video(video, masks, FilterConfig(size_rule="pixels")).kept
        else:
            assert result.reason.startswith("object too far: mean span")
