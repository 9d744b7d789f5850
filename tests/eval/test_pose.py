import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uns_pose.data.images import write_jpeg, write_png
from uns_pose.data.labels import ImagePoseLabel, SequenceLabel
from uns_pose.data.pascal3d import AnnotatedObject
from uns_pose.eval.pose import evaluate_annotated, evaluate_wild, failure_auroc, learned_to_true, paper_protocol_inputs, rotation_error
from uns_pose.geometry.transforms import look_at, transform_points

K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])


def _reference_label(seed: int = 0) -> SequenceLabel:
    """The reference video's label: world_from_canonical maps the true object frame into its world
    (= the learned canonical frame), here a similarity with scale 1.8."""
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = 1.8 * Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return SequenceLabel("toy", "ref", "sample", "ref", np.eye(4), T)


def _image_label(tmp_path, name: str, eye) -> ImagePoseLabel:
    """A 120 x 160 image of an object at the origin seen from ``eye``, with a visible-object mask."""
    write_jpeg(tmp_path / f"{name}.jpg", np.zeros((120, 160, 3), np.uint8), 90)
    mask = np.zeros((120, 160), np.uint8)
    mask[40:80, 60:100] = 255
    write_png(tmp_path / f"{name}_mask.png", mask)
    return ImagePoseLabel(tmp_path / f"{name}.jpg", look_at(np.asarray(eye, float), np.zeros(3)), K, "toy", tmp_path / f"{name}_mask.png")


def test_a_prediction_in_the_learned_frame_is_scored_through_the_reference_label(tmp_path):
    reference = _reference_label()
    learned_from_object = learned_to_true(reference)
    label = _image_label(tmp_path, "x", [3.0, 1.0, 1.0])
    exact = label.camera_from_object @ np.linalg.inv(learned_from_object)  # camera <- learned (a similarity)
    assert rotation_error(exact, label, learned_from_object) == pytest.approx(0, abs=1e-5)
    turned = Rotation.from_rotvec([np.deg2rad(25), 0, 0]).as_matrix()
    off = exact.copy()
    off[:3, :3] = turned @ exact[:3, :3]
    assert rotation_error(off, label, learned_from_object) == pytest.approx(25, abs=1e-5)


def test_paper_protocol_gives_the_mask_box_and_the_template_centre_in_the_camera(tmp_path):
    reference = _reference_label(1)
    learned_from_object = learned_to_true(reference)
    label = _image_label(tmp_path, "x", [0.0, -4.0, 2.0])
    center_learned = np.array([0.3, -0.2, 0.1])
    box, translation = paper_protocol_inputs(label, learned_from_object, center_learned)
    assert tuple(int(v) for v in box) == (60, 40, 100, 80)
    # The rigid camera that sees the learned frame: its translation is the centre in that camera, in learned units.
    center_object = transform_points(np.linalg.inv(learned_from_object), center_learned[None])[0]
    center_camera = transform_points(label.camera_from_object, center_object[None])[0]
    np.testing.assert_allclose(translation, 1.8 * center_camera, atol=1e-9)


def test_evaluation_loops_call_predict_with_the_protocol_inputs(tmp_path):
    reference = _reference_label(2)
    learned_from_object = learned_to_true(reference)
    labels = [_image_label(tmp_path, f"im{i}", eye) for i, eye in enumerate([[3, 1, 1.0], [-2, 2, 1.0], [0, -3, 2.0]])]
    truth = [label.camera_from_object @ np.linalg.inv(learned_from_object) for label in labels]  # in the loops' order
    calls = []

    def predict(image, K_in, **kw):
        calls.append(kw)
        return truth[(len(calls) - 1) % len(truth)], 0.5

    report, errors, scores = evaluate_wild(predict, labels, reference, np.zeros(3), protocol="ours")
    assert report.acc10 == 100.0 and scores == [0.5] * 3 and calls[0] == {}
    calls.clear()
    evaluate_wild(predict, labels, reference, np.zeros(3), protocol="paper")
    assert set(calls[0]) == {"box", "translation"}

    # PASCAL3D+-style objects: a rotation per box; the learned frame maps through the reference label.
    objects = [
        AnnotatedObject(
            image_path=label.image_path,
            category="toy",
            bbox=(10, 10, 50, 50),
            rotation=label.camera_from_object[:3, :3],
            distance=4.0,
            truncated=False,
            occluded=False,
            difficult=False,
        )
        for label in labels
    ]
    calls.clear()
    report, errors = evaluate_annotated(predict, objects, learned_from_object)
    assert report.n == 3 and max(errors) < 1e-4 and calls[0] == {"box": (10, 10, 50, 50)}


def test_failure_auroc_ranks_low_scores_as_failures():
    errors = [5, 10, 50, 170, 20]
    assert failure_auroc([0.9, 0.8, 0.1, 0.2, 0.7], errors) == 1.0  # every failure below every success
    assert failure_auroc([0.1, 0.2, 0.9, 0.8, 0.3], errors) == 0.0
    assert failure_auroc([0.5] * 5, errors) == 0.5
    assert np.isnan(failure_auroc([0.5, 0.6], [5, 10]))
