"""The pose view's state: test images (a folder, plus uploads), predictions made lazily through
:class:`uns_pose.pose.inference.PoseEstimator`, overlays and cameras for display.

Labels (when the data has them) give the ground-truth overlay and the error; they are read here
for display only, never passed to the estimator."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from uns_pose.data.images import read_rgb
from uns_pose.data.labels import ImagePoseLabel, SequenceLabel, read_image_pose_label
from uns_pose.errors import UnsPoseError
from uns_pose.eval.pose import learned_to_true, rotation_error
from uns_pose.geometry.cameras import default_intrinsics
from uns_pose.pose.checkpoint import PoseCheckpoint
from uns_pose.pose.inference import PoseEstimator, PosePrediction
from uns_pose.pose.overlay import draw_box, draw_pose, draw_silhouette
from uns_pose.pose.presence import holds_object

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")
PREDICTED_COLOR = (40, 230, 40)
TRUE_COLOR = (255, 60, 200)
BOX_COLOR = (255, 210, 0)


@dataclass
class PoseImage:
    """One test image. ``K`` (3, 3) comes from its label, else a 55-degree default; ``error_deg``
    is filled only when a label and the reference video's label exist."""

    name: str
    image: np.ndarray
    K: np.ndarray
    label: ImagePoseLabel | None = None
    prediction: PosePrediction | None = None
    error_deg: float | None = None


@dataclass
class PoseState:
    """The trained model and the images of the pose view (``order``: names as listed in the page)."""

    checkpoint: PoseCheckpoint
    estimator: PoseEstimator
    images: dict = field(default_factory=dict)
    order: list = field(default_factory=list)
    learned_from_object: np.ndarray | None = None
    """(4, 4) the reference video's world_from_canonical: evaluation only (errors, GT overlay)."""
    selected: str | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)


def _labels_by_image(labels_dir: Path | None, category: str) -> dict[Path, ImagePoseLabel]:
    folder = None if labels_dir is None else Path(labels_dir) / category / "wild"
    if folder is None or not folder.is_dir():
        return {}
    labels = [read_image_pose_label(f, category) for f in sorted(folder.glob("*.json"))]
    return {label.image_path.resolve(): label for label in labels}


def load_pose_state(checkpoint: PoseCheckpoint, estimator: PoseEstimator, images_dir: Path | None, labels_dir: Path | None,
                    sequence_labels: dict[str, SequenceLabel]) -> PoseState:
    """The images of ``images_dir`` (if any) with their labels; predictions are made on demand."""
    reference_label = sequence_labels.get(checkpoint.template.reference)
    state = PoseState(checkpoint, estimator, learned_from_object=None if reference_label is None else learned_to_true(reference_label))
    labels = _labels_by_image(labels_dir, checkpoint.category)
    for path in image_files(images_dir):
        image = read_rgb(path)
        label = labels.get(path.resolve())
        K = label.K if label is not None else default_intrinsics(*image.shape[:2])
        _add(state, PoseImage(path.name, image, K, label))
    return state


def image_files(images_dir: Path | None) -> list[Path]:
    """The image files of ``images_dir`` in name order (none when it is None or not a folder)."""
    if images_dir is None or not Path(images_dir).is_dir():
        return []
    return sorted(p for p in Path(images_dir).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def _add(state: PoseState, item: PoseImage) -> PoseImage:
    with state.lock:
        if item.name not in state.images:
            state.order.append(item.name)
        state.images[item.name] = item
        return item


def add_upload(state: PoseState, name: str, content: bytes) -> PoseImage:
    """Decode an uploaded file into a new entry (default intrinsics, no label)."""
    data = np.frombuffer(content, np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise UnsPoseError(f"upload {name!r}: not a readable image; expected a JPEG, PNG, BMP or WebP file")
    if min(bgr.shape[:2]) < 16:
        raise UnsPoseError(f"upload {name!r}: image is {bgr.shape[0]}x{bgr.shape[1]}; expected at least 16 px per side")
    image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    entry = f"upload: {name}"
    return _add(state, PoseImage(entry, image, default_intrinsics(*image.shape[:2])))


def predict(state: PoseState, name: str) -> PoseImage:
    """Estimate the pose of entry ``name`` (once; cached on the entry) and select it."""
    if name not in state.images:
        raise UnsPoseError(f"image {name!r}: not in the pose view ({len(state.images)} images)")
    item = state.images[name]
    with state.lock:
        state.selected = name
        if item.prediction is None:
            item.prediction = state.estimator.estimate(item.image, item.K)
            if item.label is not None and state.learned_from_object is not None and item.prediction.score > -1:
                item.error_deg = rotation_error(item.prediction.camera_from_object, item.label, state.learned_from_object)
        return item


def true_camera_from_learned(state: PoseState, item: PoseImage) -> np.ndarray | None:
    """(4, 4) similarity canonical (learned) frame -> camera from the label, or None."""
    if item.label is None or state.learned_from_object is None:
        return None
    return item.label.camera_from_object @ np.linalg.inv(state.learned_from_object)


def overlay(state: PoseState, item: PoseImage, *, show_truth: bool = True) -> np.ndarray:
    """(H, W, 3) the whole image with the detected box (yellow), the predicted template's outline
    (green) with the object's axes and, with a label and ``show_truth``, the true outline (magenta)."""
    template = state.checkpoint.template
    out = item.image
    truth = true_camera_from_learned(state, item) if show_truth else None
    if truth is not None:
        out = draw_silhouette(out, truth, item.K, template.vertices, template.faces, TRUE_COLOR)
    p = item.prediction
    if p is not None and p.box is not None:
        out = draw_box(out, p.box, BOX_COLOR)
    if p is not None and p.score > -1:
        out = draw_pose(out, p.camera_from_object, item.K, template, PREDICTED_COLOR)
    return out


def describe_in(state: PoseState, item: PoseImage) -> str:
    """:func:`describe` with the model's appearance threshold and category."""
    presence = state.checkpoint.presence
    return describe(item, None if presence is None else presence.threshold, state.checkpoint.category)


def describe(item: PoseImage, appearance_threshold: float | None = None, category: str = "object") -> str:
    """One markdown line: score (and "no <category> found" where the crop looks less like the
    training objects than the model's calibrated ``appearance_threshold``), error (with labels), timings."""
    p = item.prediction
    if p is None:
        return f"**{item.name}**: not predicted yet"
    if p.score <= -1:
        return f"**{item.name}**: no {category} found (the model's features found no object in the image)"
    text = f"**{item.name}**: score {p.score:.3f}"
    if appearance_threshold is not None and p.appearance is not None:
        if not holds_object(p.appearance, appearance_threshold):
            text = (f"**{item.name}**: **no {category} found** — what the model found looks like the training {category} frames "
                    f"{p.appearance:.2f} (cosine similarity), below {appearance_threshold:.2f}, where this model's own calibration "
                    f"puts frames with the {category} removed; the pose shown is its best guess, score {p.score:.3f}")
        else:
            text += f", looks like the training {category} frames {p.appearance:.2f} (at least {appearance_threshold:.2f})"
    if p.match_score is not None:
        text += f" (render-and-compare {p.match_score:.3f})"
    if item.error_deg is not None:
        text += f", GT rotation error {item.error_deg:.1f} deg"
    elif item.label is None:
        text += " (no label)"
    text += f", {sum(p.timings.values()):.2f} s"
    if p.viewpoint is not None:
        v = p.viewpoint
        text += (f"; camera at azimuth {v['azimuth']:.0f}, elevation {v['elevation']:.0f} deg, where the network's viewpoint head "
                 f"puts it at azimuth {v['head_azimuth']:.0f} (its probability {v['head_azimuth_p']:.2f}) and elevation "
                 f"{v['head_elevation']:.0f}")
    return text
