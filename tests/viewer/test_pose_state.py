"""The pose view's state without a browser (mirrors viewer/pose_state.py)."""

import cv2
import numpy as np
import pytest

from uns_pose.errors import UnsPoseError
from viewer.pose_state import add_upload, describe, overlay, predict, true_camera_from_learned


def test_test_images_predict_with_error_from_labels(states):
    _, pose_state = states
    assert pose_state.order == ["car_wild_000.jpg", "car_wild_001.jpg"]
    item = pose_state.images[pose_state.order[0]]
    assert item.label is not None and item.prediction is None  # lazily
    predict(pose_state, item.name)
    assert item.prediction.camera_from_object.shape == (4, 4) and pose_state.selected == item.name
    assert item.error_deg is None or 0 <= item.error_deg <= 180
    assert "score" in describe(item) or "no object found" in describe(item)
    if item.prediction.viewpoint is not None:  # a learned model with its head: the two viewpoints side by side
        assert "viewpoint head puts it at azimuth" in describe(item)
    # Below the model's calibrated appearance threshold the page says there is no object, above it it does not.
    appearance = item.prediction.appearance
    if item.prediction.score > -1:
        assert appearance is not None  # the viewer's model carries its appearance bank
        assert "no car found" in describe(item, appearance + 0.01, "car") and "no car found" not in describe(item, appearance - 0.01, "car")
    # The true overlay is drawn from the label alone; the predicted one only when an object was found.
    truth = true_camera_from_learned(pose_state, item)
    assert truth is not None and not np.array_equal(overlay(pose_state, item), item.image)
    assert not np.array_equal(overlay(pose_state, item), overlay(pose_state, item, show_truth=False))  # the toggle
    first = item.prediction
    assert predict(pose_state, item.name).prediction is first  # cached


def test_upload(states):
    _, pose_state = states
    image = pose_state.images[pose_state.order[1]].image
    ok, png = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    item = add_upload(pose_state, "mine.png", png.tobytes())
    assert item.name == "upload: mine.png" and pose_state.order[-1] == item.name and item.label is None
    np.testing.assert_array_equal(item.image, image)
    predict(pose_state, item.name)
    assert true_camera_from_learned(pose_state, item) is None
    assert "(no label)" in describe(item) or item.prediction.score <= -1
    with pytest.raises(UnsPoseError, match=r"upload 'notes.txt': not a readable image"):
        add_upload(pose_state, "notes.txt", b"hello")
    with pytest.raises(UnsPoseError, match="at least 16 px"):
        add_upload(pose_state, "tiny.png", cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes())
    with pytest.raises(UnsPoseError, match="not in the pose view"):
        predict(pose_state, "nope.jpg")
