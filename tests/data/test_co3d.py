import gzip
import json
import shutil

import numpy as np
import pytest

from uns_pose.data.co3d import list_categories, read_category, read_video, write_annotations
from uns_pose.errors import UnsPoseError


@pytest.fixture()
def car_copy(tiny_sample, tmp_path):
    shutil.copytree(tiny_sample / "car", tmp_path / "car")
    return tmp_path


def _records(root, category="car"):
    return json.loads(gzip.decompress((root / category / "frame_annotations.jgz").read_bytes()))


def _write_records(root, records, category="car"):
    (root / category / "frame_annotations.jgz").write_bytes(gzip.compress(json.dumps(records).encode()))


def test_read_sample_category(tiny_sample):
    result = read_category(tiny_sample, "car")
    assert not result.errors
    names = [v.sequence for v in result.videos]
    assert names == sorted(names) and "car_000" in names and "car_far" in names
    video = result.videos[0]
    assert len(video) == 8 and video.meta["annotation_format"] == "v2"
    assert [f.frame_number for f in video.frames] == sorted(f.frame_number for f in video.frames)
    image, mask = video.image(0), video.mask(0)
    assert image.shape == (96, 128, 3) and image.dtype == np.uint8
    assert mask.shape == (96, 128) and 0 < mask.mean() < 1
    points, colors = video.point_cloud()
    assert points.shape[1] == 3 and colors.shape == points.shape


def test_write_read_round_trip(car_copy):
    video = read_video(car_copy, "car", "car_000")
    write_annotations(car_copy, "car", [video], merge=True)
    again = read_video(car_copy, "car", "car_000")
    np.testing.assert_allclose(again.camera_from_world, video.camera_from_world, atol=1e-9)
    np.testing.assert_allclose(again.K, video.K, atol=1e-9)
    # merge keeps the other sequences
    assert {v.sequence for v in read_category(car_copy, "car").videos} >= {"car_000", "car_001", "car_far"}


def test_v1_records_without_intrinsics_format(car_copy):
    records = _records(car_copy)
    W = H = None
    for r in records:
        H, W = r["image"]["size"]
        vp = r["viewpoint"]
        # Re-express the isotropic NDC intrinsics in v1's per-axis image-bounds NDC.
        s = min(W, H) / 2
        vp["focal_length"] = [vp["focal_length"][0] * s / (W / 2), vp["focal_length"][1] * s / (H / 2)]
        vp["principal_point"] = [vp["principal_point"][0] * s / (W / 2), vp["principal_point"][1] * s / (H / 2)]
        del vp["intrinsics_format"]
    before = read_video(car_copy, "car", "car_000")
    _write_records(car_copy, records)
    after = read_video(car_copy, "car", "car_000")
    assert after.meta["annotation_format"] == "v1"
    np.testing.assert_allclose(after.K, before.K, atol=1e-9)


def test_unknown_category_lists_known(tiny_sample):
    with pytest.raises(UnsPoseError, match=r"unknown category 'bike'.*known categories: car"):
        read_category(tiny_sample, "bike")
    assert list_categories(tiny_sample) == ["car"]


@pytest.mark.parametrize("content,match", [(b"", "not a gzip|empty"), (gzip.compress(b""), "empty"),
                                           (gzip.compress(b"[{"), "malformed JSON"), (gzip.compress(b'{"a": 1}'), "JSON list")])
def test_bad_annotation_file(car_copy, content, match):
    path = car_copy / "car" / "frame_annotations.jgz"
    path.write_bytes(content)
    with pytest.raises(UnsPoseError, match=match) as info:
        read_category(car_copy, "car")
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_short_sequence_and_nan_camera_are_per_sequence_errors(car_copy):
    records = _records(car_copy)
    records = [r for r in records if not (r["sequence_name"] == "car_001" and r["frame_number"] > 2)]
    for r in records:
        if r["sequence_name"] == "car_000" and r["frame_number"] == 3:
            r["viewpoint"]["R"][0][0] = float("nan")
    (car_copy / "car" / "frame_annotations.jgz").write_bytes(gzip.compress(json.dumps(records).replace("NaN", "NaN").encode()))
    result = read_category(car_copy, "car")
    assert "expected at least 3" in result.errors["car_001"] and "2 annotated frame(s)" in result.errors["car_001"]
    assert "non-finite camera" in result.errors["car_000"] and "frame 3" in result.errors["car_000"]
    assert {v.sequence for v in result.videos} == {"car_far", "car_narrow", "car_offcenter"}


def test_missing_and_corrupt_frame_and_wrong_mask_size(car_copy):
    video = read_video(car_copy, "car", "car_000")
    video.frames[0].image_path.unlink()
    with pytest.raises(UnsPoseError, match="file is missing"):
        video.image(0)
    video.frames[1].image_path.write_bytes(b"not a jpeg")
    with pytest.raises(UnsPoseError, match="cannot decode"):
        video.image(1)
    import cv2

    cv2.imwrite(str(video.frames[2].mask_path), np.zeros((10, 10), np.uint8))
    with pytest.raises(UnsPoseError, match=r"mask is 10x10 \(HxW\), expected 96x128"):
        video.mask(2)
