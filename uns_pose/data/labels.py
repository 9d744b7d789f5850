"""Ground-truth labels, read only by evaluation code.

Three sources, one :class:`SequenceLabel` type:

* ZSP (Goodwin et al. 2022), ``<dir>/<category>/<sequence>.json``: ``{"trans", "seq",
  "reference_seq"}`` with ``x_seq = trans @ x_ref`` (``sequence_from_reference``).
* The paper's hand labels (``uns_obj_pose3d``), ``<dir>/<category>/<sequence>/tform_obj.pt``: raw
  CO3D world -> canonical object frame, rotation only (``canonical_from_world``), and
  ``axis.pt`` (3, 2, 3) picked axis points.
* The sample generator's labels, ``sample_data/labels/<category>/<sequence>.json``: ZSP's fields
  plus ``world_from_canonical`` (4x4 similarity), and in-the-wild image labels
  ``.../wild/<stem>.json`` (``R``, ``t`` object->camera in OpenCV, ``K``, ``image``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uns_pose.errors import UnsPoseError
from uns_pose.io import load_tensors


@dataclass(frozen=True)
class SequenceLabel:
    """Ground-truth frame of one sequence.

    Attributes:
        category, sequence: what is labelled.
        source: ``zsp``, ``uns_obj_pose3d`` or ``sample``.
        reference_sequence: the sequence whose world frame ``sequence_from_reference`` starts from.
        sequence_from_reference: (4, 4) maps the reference's world into this sequence's world, or None.
        world_from_canonical: (4, 4) maps the canonical object frame into this sequence's world, or None.
        axis_points: (3, 2, 3) hand-picked axis end points (uns_obj_pose3d only), or None.
    """

    category: str
    sequence: str
    source: str
    reference_sequence: str | None = None
    sequence_from_reference: np.ndarray | None = None
    world_from_canonical: np.ndarray | None = None
    axis_points: np.ndarray | None = None


@dataclass(frozen=True)
class ImagePoseLabel:
    """Ground-truth pose of one single image.

    Attributes:
        image_path: the image.
        camera_from_object: (4, 4) OpenCV ``x_cam = R x_obj + t`` from the canonical object frame.
        K: (3, 3) pixel intrinsics.
        category: the object category.
        mask_path: the visible-object mask, if the label has one.
    """

    image_path: Path
    camera_from_object: np.ndarray
    K: np.ndarray
    category: str
    mask_path: Path | None = None


def _matrix(value, shape, where: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        m = np.zeros(0)
    if m.shape != shape or not np.isfinite(m).all():
        raise UnsPoseError(f"{where}: expected a finite {shape[0]}x{shape[1]} matrix")
    return m


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UnsPoseError(f"{path}: label file is missing") from None
    except json.JSONDecodeError as exc:
        raise UnsPoseError(f"{path}: malformed JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise UnsPoseError(f"{path}: expected a JSON object")
    return data


def read_zsp_label(path: Path, category: str | None = None) -> SequenceLabel:
    """A ZSP-format json (also the sample generator's sequence labels, which add fields)."""
    path = Path(path)
    data = _read_json(path)
    if "trans" not in data:
        raise UnsPoseError(f"{path}: no 'trans' field; expected a ZSP label")
    wfc = data.get("world_from_canonical")
    return SequenceLabel(
        category=category or path.parent.name,
        sequence=str(data.get("seq", path.stem)),
        source="sample" if wfc is not None else "zsp",
        reference_sequence=data.get("reference_seq"),
        sequence_from_reference=_matrix(data["trans"], (4, 4), f"{path}: trans"),
        world_from_canonical=None if wfc is None else _matrix(wfc, (4, 4), f"{path}: world_from_canonical"),
    )


def read_zsp_labels(directory: Path) -> dict[str, dict[str, SequenceLabel]]:
    """``{category: {sequence: label}}`` from ``<directory>/<category>/<sequence>.json``."""
    directory = Path(directory)
    if not directory.is_dir():
        raise UnsPoseError(f"{directory}: label folder is missing")
    out: dict[str, dict[str, SequenceLabel]] = {}
    for cat_dir in sorted(p for p in directory.iterdir() if p.is_dir()):
        labels = {}
        for f in sorted(cat_dir.glob("*.json")):
            label = read_zsp_label(f, cat_dir.name)
            labels[label.sequence] = label
        if labels:
            out[cat_dir.name] = labels
    return out


def read_uns_obj_pose3d_labels(directory: Path) -> dict[str, dict[str, SequenceLabel]]:
    """The paper's hand labels: ``<directory>/<category>/<sequence>/tform_obj.pt`` (+ ``axis.pt``).

    ``tform_obj`` maps raw CO3D world -> canonical, so ``world_from_canonical`` is its inverse.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise UnsPoseError(f"{directory}: label folder is missing")
    out: dict[str, dict[str, SequenceLabel]] = {}
    for tform_path in sorted(directory.glob("*/*/tform_obj.pt")):
        label = read_uns_obj_pose3d_label(tform_path)
        out.setdefault(label.category, {})[label.sequence] = label
    return out


def read_uns_obj_pose3d_label(tform_path: Path) -> SequenceLabel:
    """One hand label, ``<category>/<sequence>/tform_obj.pt`` (+ ``axis.pt`` beside it)."""

    tform_path = Path(tform_path)
    seq_dir = tform_path.parent
    try:
        tform = load_tensors(tform_path)
    except Exception as exc:
        raise UnsPoseError(f"{tform_path}: cannot load ({type(exc).__name__}); expected a 4x4 tensor") from None
    canonical_from_world = _matrix(np.asarray(tform, dtype=np.float64), (4, 4), str(tform_path))
    axis = None
    if (seq_dir / "axis.pt").is_file():
        axis = np.asarray(load_tensors(seq_dir / "axis.pt"), dtype=np.float64)
    return SequenceLabel(
        category=seq_dir.parent.name,
        sequence=seq_dir.name,
        source="uns_obj_pose3d",
        world_from_canonical=np.linalg.inv(canonical_from_world),
        axis_points=axis,
    )


def read_image_pose_label(path: Path, category: str | None = None) -> ImagePoseLabel:
    """An in-the-wild image label (``R``, ``t`` object->camera, ``K``, ``image`` relative to the json)."""
    path = Path(path)
    data = _read_json(path)
    for key in ("R", "t", "K", "image"):
        if key not in data:
            raise UnsPoseError(f"{path}: missing field {key!r}; expected R, t, K, image")
    camera_from_object = np.eye(4)
    camera_from_object[:3, :3] = _matrix(data["R"], (3, 3), f"{path}: R")
    camera_from_object[:3, 3] = _matrix([data["t"]], (1, 3), f"{path}: t")[0]
    image = Path(data["image"])
    return ImagePoseLabel(
        image_path=image if image.is_absolute() else (path.parent / image).resolve(),
        camera_from_object=camera_from_object,
        K=_matrix(data["K"], (3, 3), f"{path}: K"),
        category=category or data.get("category") or path.parent.parent.name,
        mask_path=(path.parent / data["mask"]) if data.get("mask") else None,
    )


def read_sample_labels(labels_root: Path, category: str) -> tuple[dict[str, SequenceLabel], list[ImagePoseLabel]]:
    """The sample generator's labels of one category: sequence labels and wild-image labels."""
    cat_dir = Path(labels_root) / category
    if not cat_dir.is_dir():
        raise UnsPoseError(f"{cat_dir}: no labels for category {category!r}")
    sequences = {}
    for f in sorted(cat_dir.glob("*.json")):
        label = read_zsp_label(f, category)
        sequences[label.sequence] = label
    wild = [read_image_pose_label(f, category) for f in sorted((cat_dir / "wild").glob("*.json"))]
    return sequences, wild
