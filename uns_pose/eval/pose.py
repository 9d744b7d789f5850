"""Single-image pose evaluation: rotation error against ground truth, the learned canonical frame
mapped to the ground-truth frame only through the reference video's label (as the paper does).

Protocols: ``ours`` — nothing but the image and its intrinsics; ``paper`` — the ground-truth box
(from the visible-object mask) and translation, as the official code uses them; ``GT box`` (PASCAL3D+
and ObjectNet3D, which have no intrinsics) — the annotated box and a 55-degree default camera.

``predict(image, K, box=None, translation=None) -> (camera_from_learned (4, 4), score)`` is what every
loop here calls, so any estimator (ours, a baseline) is evaluated the same way."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from uns_pose.data.images import read_mask, read_rgb
from uns_pose.data.labels import ImagePoseLabel, SequenceLabel, read_uns_obj_pose3d_label, read_zsp_label
from uns_pose.data.pascal3d import AnnotatedObject
from uns_pose.errors import UnsPoseError
from uns_pose.eval.alignment import AccuracyReport
from uns_pose.geometry.cameras import default_intrinsics
from uns_pose.geometry.crop import mask_box
from uns_pose.geometry.transforms import rotation_angle_deg, rotation_of, similarity_scale

if TYPE_CHECKING:
    from uns_pose.pose.inference import PoseEstimator


def as_predict(estimator):
    """The ``predict`` of the loops here for a :class:`uns_pose.pose.inference.PoseEstimator`."""

    def predict(image, K, **kw):
        p = estimator.estimate(image, K, **kw)
        return p.camera_from_object, p.score

    return predict


def learned_to_true(reference_label: SequenceLabel) -> np.ndarray:
    """(4, 4) world_from_canonical of the reference video: true object frame -> learned canonical frame."""
    return reference_label.world_from_canonical


def rotation_error(camera_from_learned: np.ndarray, label: ImagePoseLabel, learned_from_object: np.ndarray) -> float:
    """Degrees between predicted and true camera_from_object rotations."""
    predicted = rotation_of(camera_from_learned) @ rotation_of(learned_from_object)
    return float(rotation_angle_deg(predicted, rotation_of(label.camera_from_object)))


def paper_protocol_inputs(label: ImagePoseLabel, learned_from_object: np.ndarray, template_center: np.ndarray):
    """Ground-truth box (x0, y0, x1, y1) from the label's visible mask and the template centre's
    position in (rigidly rescaled) camera coordinates."""
    if label.mask_path is None:
        raise UnsPoseError(f"label of {label.image_path}: no mask; the paper protocol needs the ground-truth box")
    box = mask_box(read_mask(label.mask_path))
    if box is None:
        raise UnsPoseError(f"{label.mask_path}: empty mask; the paper protocol needs the ground-truth box")
    box = tuple(int(v) for v in box)
    M = label.camera_from_object @ np.linalg.inv(learned_from_object)  # similarity: camera <- learned, scale 1/s
    translation = similarity_scale(learned_from_object) * (M[:3, :3] @ template_center + M[:3, 3])
    return box, translation


def evaluate_wild(predict, labels: list[ImagePoseLabel], reference_label: SequenceLabel, template_center: np.ndarray,
                  protocol: str = "ours") -> tuple[AccuracyReport, list[float], list[float]]:
    """``predict(image, K, box=None, translation=None) -> (camera_from_learned (4, 4), score)``.

    Returns the accuracy, the errors and the scores, in the order of ``labels``."""
    learned_from_object = learned_to_true(reference_label)
    errors, scores = [], []
    for label in labels:
        image = read_rgb(label.image_path)
        if protocol == "paper":
            box, translation = paper_protocol_inputs(label, learned_from_object, template_center)
            T, score = predict(image, label.K, box=box, translation=translation)
        else:
            T, score = predict(image, label.K)
        errors.append(rotation_error(T, label, learned_from_object))
        scores.append(score)
    return AccuracyReport.from_errors(errors), errors, scores


def failure_auroc(scores, errors, threshold: float = 30.0) -> float:
    """How well a low score flags a failure: the probability that a random failure (error >
    ``threshold`` degrees) scores below a random success (ties count half); 0.5 is chance, nan
    when either group is empty."""
    scores, errors = np.asarray(scores, np.float64), np.asarray(errors, np.float64)
    failed, good = scores[errors > threshold], scores[errors <= threshold]
    if len(failed) == 0 or len(good) == 0:
        return float("nan")
    below = (failed[:, None] < good[None, :]).mean() + 0.5 * (failed[:, None] == good[None, :]).mean()
    return float(below)


def reference_from_label_file(path: Path) -> np.ndarray:
    """(4, 4) ``world_from_canonical`` of the reference video from its label: the paper's hand
    label (``tform_obj.pt``) or a sample-style JSON; it maps the learned frame to the dataset's."""
    path = Path(path)
    label = read_uns_obj_pose3d_label(path) if path.suffix == ".pt" else read_zsp_label(path)
    if label.world_from_canonical is None:
        raise UnsPoseError(f"{path}: no world_from_canonical; cannot map the learned frame to the dataset's")
    return label.world_from_canonical


def evaluate_annotated(predict, objects: list[AnnotatedObject], learned_from_dataset: np.ndarray) -> tuple[AccuracyReport, list[float]]:
    """PASCAL3D+ / ObjectNet3D: rotation error of every annotated object, given its box.

    ``learned_from_dataset`` (4, 4): the reference video's ``world_from_canonical``. Returns the
    accuracy and the errors in the order of ``objects``."""
    W = rotation_of(learned_from_dataset)
    errors = []
    for obj in objects:
        image = read_rgb(obj.image_path)
        T, _ = predict(image, default_intrinsics(*image.shape[:2]), box=obj.bbox)
        errors.append(float(rotation_angle_deg(rotation_of(T) @ W, obj.rotation)))
    return AccuracyReport.from_errors(errors), errors


STEPS = ("detect", "features", "presence", "template_matching", "refine")


def timing_split(estimator: "PoseEstimator", images: list[np.ndarray], Ks: list[np.ndarray], batch: int) -> dict:
    """Seconds per image of each step of :meth:`PoseEstimator.estimate_many` (image in, pose out,
    the network run on ``batch`` images at a time), and end to end."""
    estimator.estimate_many(images[:1], Ks[:1])  # warm-up: first-call allocations are not the method's time
    t0 = time.perf_counter()
    predictions = estimator.estimate_many(images, Ks, batch_size=batch)
    split = {k: float(np.mean([p.timings.get(k, 0.0) for p in predictions])) for k in STEPS}
    return {**split, "end to end": (time.perf_counter() - t0) / len(images)}


def other_category_images(data: Path, category: str) -> list[Path]:
    """The other sample categories' wild images: pictures without an object of ``category``."""
    return sorted(p for folder in (data / "wild").iterdir() if folder.is_dir() and folder.name != category for p in folder.glob("*.jpg"))
