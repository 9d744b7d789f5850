import hashlib
import json

import numpy as np
import pytest

from uns_pose.data.co3d import list_categories, read_category
from uns_pose.data.labels import read_sample_labels
from uns_pose.geometry.cameras import project_points
from uns_pose.geometry.transforms import look_at
from uns_pose.reconstruct.clean import visibility_ratio
from uns_pose.synthetic.generate import SampleConfig, camera_from_world, make_fresh_wild, make_sample, random_similarity


def _digest(root):
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def test_generation_is_deterministic(tmp_path):
    config = dict(categories=("mug",), videos_per_category=1, failing_videos=False, frames_per_video=3, wild_per_category=1,
                  image_sizes=((64, 64),))
    make_sample(SampleConfig(out=tmp_path / "a", **config))
    make_sample(SampleConfig(out=tmp_path / "b", **config))
    a, b = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert a == b and len(a) > 5
    make_sample(SampleConfig(out=tmp_path / "c", seed=1, **config))
    assert _digest(tmp_path / "c") != a


def test_fresh_wild_images_do_not_depend_on_the_categories_beside_them(tmp_path):
    make_fresh_wild(tmp_path / "chair", 1, ["chair"], 1)
    make_fresh_wild(tmp_path / "both", 1, ["chair", "car"], 1)
    alone, both = _digest(tmp_path / "chair" / "wild" / "chair"), _digest(tmp_path / "both" / "wild" / "chair")
    assert alone == both and len(alone) == 1
    make_fresh_wild(tmp_path / "seed2", 2, ["chair"], 1)
    assert _digest(tmp_path / "seed2" / "wild" / "chair") != alone


def test_camera_in_a_similarity_world_projects_the_same():
    rng = np.random.default_rng(0)
    S = random_similarity(rng, 2.0)
    cam = look_at(np.array([3.0, 1.0, 1.0]), np.zeros(3))
    K = np.array([[100.0, 0, 50], [0, 100, 50], [0, 0, 1]])
    pts = rng.normal(size=(20, 3)) * 0.3
    uv_canonical, _ = project_points(pts, cam, K)
    world = pts @ S[:3, :3].T + S[:3, 3]
    T = camera_from_world(cam, S)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
    uv_world, _ = project_points(world, T, K)
    np.testing.assert_allclose(uv_world, uv_canonical, atol=1e-9)


@pytest.mark.parametrize("category", ["car", "chair", "mug"])
def test_sample_data_meets_the_spec(sample_root, category):
    assert {"car", "chair", "mug"} <= set(list_categories(sample_root))
    videos = read_category(sample_root, category)
    assert not videos.errors
    good = [v for v in videos.videos if v.sequence[len(category) + 1:].isdigit()]
    assert len(good) >= 12 and {f"{category}_far", f"{category}_offcenter", f"{category}_narrow"} <= {v.sequence for v in videos.videos}
    labels, wild = read_sample_labels(sample_root / "labels", category)
    assert sum(v.sequence in labels for v in good) >= 10
    assert len(wild) >= 20 and all(w.image_path.is_file() for w in wild)
    scales = []
    for video in good:
        assert len(video) >= 30 and min(video.image_sizes.min(0)) >= 192
        wfc = labels[video.sequence].world_from_canonical
        scales.append(np.cbrt(np.linalg.det(wfc[:3, :3])))
    assert 0.5 <= min(scales) and max(scales) <= 2.0 and max(scales) / min(scales) > 1.3
    # SfM-like clouds: >= 20 % of the points fail the 60 % mask-visibility test (background, outliers).
    video = good[0]
    points, _ = video.point_cloud()
    ratio = visibility_ratio(points, video.camera_from_world, video.K, [video.mask(i) for i in range(len(video))])
    assert (ratio < 0.6).mean() >= 0.2


def test_wild_labels_project_the_object_into_the_image(sample_root):
    _, wild = read_sample_labels(sample_root / "labels", "car")
    off_centre = 0
    for label in wild:
        info = json.loads(label_path(sample_root, label).read_text())
        assert info["visible_fraction"] >= 0.4 and info["image_fraction"] >= 0.004
        uv, depth = project_points(np.zeros((1, 3)), label.camera_from_object, label.K)
        h, w = 2 * label.K[1, 2], 2 * label.K[0, 2]
        assert depth[0] > 0 and -0.1 * w < uv[0, 0] < 1.1 * w and -0.1 * h < uv[0, 1] < 1.1 * h
        off_centre += np.hypot(uv[0, 0] - w / 2, uv[0, 1] - h / 2) > 0.1 * w
    assert off_centre >= len(wild) // 3  # objects are not always centred


def label_path(root, label):
    return root / "labels" / label.category / "wild" / f"{label.image_path.stem}.json"
