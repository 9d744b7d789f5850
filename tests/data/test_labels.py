import numpy as np
import pytest

from uns_pose.data.labels import read_image_pose_label, read_sample_labels, read_uns_obj_pose3d_labels, read_zsp_labels
from uns_pose.errors import UnsPoseError


def _is_rotation(R, atol=1e-4):
    return np.allclose(R @ R.T, np.eye(3), atol=atol) and np.isclose(np.linalg.det(R), 1.0, atol=atol)


def test_zsp_labels(shared_data):
    labels = read_zsp_labels(shared_data / "labels" / "zsp_co3dv1" / "class_labels")
    assert len(labels) == 20 and all(len(v) == 10 for v in labels.values())
    for category, seqs in labels.items():
        refs = {label.reference_sequence for label in seqs.values()}
        assert len(refs) == 1
        for label in seqs.values():
            assert label.source == "zsp" and label.category == category
            T = label.sequence_from_reference
            assert np.allclose(T[3], [0, 0, 0, 1])
            scale = np.cbrt(abs(np.linalg.det(T[:3, :3])))
            assert _is_rotation(T[:3, :3] / scale, atol=1e-3)
            if label.sequence == label.reference_sequence:
                assert np.allclose(T, np.eye(4), atol=1e-6)


@pytest.mark.parametrize("version,n_categories,n_sequences", [("co3dv2_label3d", 28, 162), ("co3dv1_label3d", 20, 21)])
def test_uns_obj_pose3d_labels(shared_data, version, n_categories, n_sequences):
    labels = read_uns_obj_pose3d_labels(shared_data / "labels" / "uns_obj_pose3d" / version / "meta_mask" / "meta")
    assert len(labels) == n_categories and sum(len(v) for v in labels.values()) == n_sequences
    for seqs in labels.values():
        for label in seqs.values():
            assert _is_rotation(label.world_from_canonical[:3, :3], atol=1e-3)
            assert label.axis_points is not None and label.axis_points.shape == (3, 2, 3)


def test_sample_labels(tiny_sample):
    sequences, wild = read_sample_labels(tiny_sample / "labels", "car")
    assert set(sequences) == {"car_000", "car_001", "car_far", "car_offcenter", "car_narrow"}
    ref = sequences["car_000"]
    assert np.allclose(ref.sequence_from_reference, np.eye(4), atol=1e-9)
    for label in sequences.values():
        expected = label.world_from_canonical @ np.linalg.inv(ref.world_from_canonical)
        np.testing.assert_allclose(label.sequence_from_reference, expected, atol=1e-9)
        scale = np.cbrt(np.linalg.det(label.world_from_canonical[:3, :3]))
        assert 0.5 <= scale <= 2.0
    assert len(wild) == 2
    for label in wild:
        assert label.image_path.is_file() and _is_rotation(label.camera_from_object[:3, :3], atol=1e-9)


def test_bad_label_files(tmp_path):
    (tmp_path / "x.json").write_text("{")
    with pytest.raises(UnsPoseError, match="malformed JSON"):
        read_image_pose_label(tmp_path / "x.json")
    (tmp_path / "y.json").write_text('{"R": [[1, 0, 0]], "t": [0, 0, 1], "K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "image": "a.jpg"}')
    with pytest.raises(UnsPoseError, match="R: expected a finite 3x3"):
        read_image_pose_label(tmp_path / "y.json")
