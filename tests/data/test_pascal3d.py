import numpy as np
import pytest
from scipy.io import savemat

from uns_pose.data.pascal3d import read_annotations, viewpoint_rotation
from uns_pose.errors import UnsPoseError


def _record(filename, objects):
    return {"record": {"filename": filename, "objects": np.array(objects, dtype=object) if len(objects) > 1 else objects[0]}}


def _obj(cls, az, el, th, bbox=(10, 20, 110, 90)):
    return {"class": cls, "bbox": np.array(bbox, float), "truncated": 0, "occluded": 1, "difficult": 0,
            "viewpoint": {"azimuth": az, "elevation": el, "theta": th, "distance": 5.0}}


def test_rotation_convention():
    # The formula itself (datasets' camera: y up, looking along -z): a = e = theta = 0 gives Rx(-90 deg).
    np.testing.assert_allclose(viewpoint_rotation(0, 0, 0, opencv=False), [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-12)
    # In OpenCV: at elevation 0 the object's up (+z) is the image's up (-y) and its +y points away
    # from the camera (+z); at elevation 90 the camera looks straight down: up points at the camera.
    R = viewpoint_rotation(0, 0, 0)
    np.testing.assert_allclose(R @ [0, 0, 1], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(viewpoint_rotation(0, 90, 0) @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    # theta rolls the image: camera z (optical axis) is unchanged.
    R0, R1 = viewpoint_rotation(30, 20, 0), viewpoint_rotation(30, 20, 40)
    np.testing.assert_allclose(R1.T @ [0, 0, 1], R0.T @ [0, 0, 1], atol=1e-12)
    for args in ((10, 20, 30), (200, -10, 5)):
        R = viewpoint_rotation(*args)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize("layout", ["pascal3d", "objectnet3d"])
def test_read_fixture(tmp_path, layout):
    sub = "car_imagenet" if layout == "pascal3d" else ""
    ann = tmp_path / "Annotations" / sub
    ann.mkdir(parents=True)
    savemat(ann / "n001.mat", _record("n001.JPEG", [_obj("car", 30.0, 15.0, -5.0), _obj("chair", 100.0, 5.0, 0.0)]))
    savemat(ann / "n002.mat", _record("n002.JPEG", [_obj("car", 250.0, 40.0, 10.0, (0, 0, 50, 60))]))
    objects = read_annotations(tmp_path)
    assert len(objects) == 3
    cars = read_annotations(tmp_path, ["car"])
    assert len(cars) == 2 and cars[0].image_path == tmp_path / "Images" / sub / "n001.JPEG"
    np.testing.assert_allclose(cars[0].rotation, viewpoint_rotation(30, 15, -5))
    assert cars[0].bbox == (10, 20, 110, 90) and cars[0].occluded and not cars[0].truncated
    assert cars[1].distance == 5.0


def test_missing_root(tmp_path):
    with pytest.raises(UnsPoseError, match="no Annotations"):
        read_annotations(tmp_path)
    (tmp_path / "Annotations").mkdir()
    (tmp_path / "Annotations" / "bad.mat").write_bytes(b"nope")
    with pytest.raises(UnsPoseError, match="cannot read annotation"):
        read_annotations(tmp_path)
