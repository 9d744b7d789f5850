"""Reader and writer for the CO3D layout as downloaded (v1 and v2 field variants).

Layout::

    <root>/<category>/frame_annotations.jgz     gzipped JSON list, one record per frame
    <root>/<category>/sequence_annotations.jgz  gzipped JSON list, one record per sequence
    <root>/<category>/<sequence>/images/frameNNNNNN.jpg
    <root>/<category>/<sequence>/masks/frameNNNNNN.png
    <root>/<category>/<sequence>/pointcloud.ply

Frame paths in the annotations are relative to ``<root>``. Cameras are converted from PyTorch3D
NDC to OpenCV pixels here, once (see :mod:`uns_pose.geometry.cameras`).
"""

from __future__ import annotations

import gzip
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uns_pose.data.types import Frame, Video
from uns_pose.errors import UnsPoseError
from uns_pose.geometry.cameras import ndc_to_opencv, opencv_to_ndc
from uns_pose.io import atomic_write_json

MIN_FRAMES = 3


@dataclass(frozen=True)
class CategoryVideos:
    """The readable videos of one category and, per sequence, why the others were not readable."""

    category: str
    videos: tuple[Video, ...]
    errors: dict[str, str] = field(default_factory=dict)


def list_categories(root: Path) -> list[str]:
    """Folders of ``root`` that hold a ``frame_annotations.jgz``, sorted."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / "frame_annotations.jgz").is_file())


def check_category(root: Path, category: str) -> None:
    """UnsPoseError naming the known categories unless ``root`` holds ``category`` (a cheap check
    that reads no annotation: the viewer makes it before it serves its page)."""
    known = list_categories(root)
    if category not in known:
        listing = ", ".join(known) if known else "none (no <category>/frame_annotations.jgz found)"
        raise UnsPoseError(f"unknown category {category!r} under {root}; known categories: {listing}")


def _load_jgz(path: Path, *, required: bool) -> list[dict]:
    if not path.is_file():
        if required:
            raise UnsPoseError(f"{path}: annotation file is missing")
        return []
    try:
        raw = gzip.decompress(path.read_bytes())
    except (OSError, EOFError) as exc:
        raise UnsPoseError(f"{path}: not a gzip file ({exc}); expected gzipped JSON") from None
    if not raw.strip():
        raise UnsPoseError(f"{path}: annotation file is empty; expected a JSON list of records")
    try:
        records = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise UnsPoseError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno}); expected a JSON list") from None
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise UnsPoseError(f"{path}: expected a JSON list of objects, got {type(records).__name__}")
    return records


def _resolve(root: Path, category: str, relative: str) -> Path:
    path = root / relative
    if not path.exists() and (root / category / relative).exists():
        return root / category / relative
    return path


def _parse_frame(root: Path, category: str, record: dict, jgz: Path) -> Frame:
    seq = record.get("sequence_name", "?")
    try:
        height, width = (int(x) for x in record["image"]["size"])
        vp = record["viewpoint"]
        fmt = vp.get("intrinsics_format", "ndc_norm_image_bounds")  # v1 has no field
        camera_from_world, K = ndc_to_opencv(
            np.asarray(vp["R"], dtype=np.float64),
            np.asarray(vp["T"], dtype=np.float64),
            np.asarray(vp["focal_length"], dtype=np.float64),
            np.asarray(vp["principal_point"], dtype=np.float64),
            width,
            height,
            fmt,
        )
        image_path = _resolve(root, category, record["image"]["path"])
        mask = record.get("mask") or {}
        mask_path = _resolve(root, category, mask["path"]) if mask.get("path") else None
        frame_number = int(record["frame_number"])
    except (KeyError, TypeError, ValueError) as exc:
        raise UnsPoseError(f"{jgz}: sequence {seq}: malformed frame record ({type(exc).__name__}: {exc})") from None
    if not (np.isfinite(camera_from_world).all() and np.isfinite(K).all()):
        raise UnsPoseError(f"sequence {seq}: frame {frame_number} has a non-finite camera (NaN or inf in viewpoint)")
    return Frame(frame_number, image_path, mask_path, camera_from_world, K, (height, width))


def read_category(root: Path, category: str, *, sequences: list[str] | None = None) -> CategoryVideos:
    """Read every sequence of ``category`` under a CO3D-layout ``root``.

    A sequence that cannot be used (fewer than 3 frames, a non-finite camera, a malformed record)
    is reported in ``errors`` and the others are still returned. A missing, empty or malformed
    annotation file, or an unknown category, raises :class:`UnsPoseError`.
    """
    root = Path(root)
    check_category(root, category)
    jgz = root / category / "frame_annotations.jgz"
    frame_records = _load_jgz(jgz, required=True)
    seq_records = {r.get("sequence_name"): r for r in _load_jgz(root / category / "sequence_annotations.jgz", required=False)}

    by_sequence: dict[str, list[dict]] = {}
    for record in frame_records:
        name = record.get("sequence_name")
        if not isinstance(name, str):
            raise UnsPoseError(f"{jgz}: a frame record has no 'sequence_name'")
        by_sequence.setdefault(name, []).append(record)
    if sequences is not None:
        missing = sorted(set(sequences) - set(by_sequence))
        if missing:
            raise UnsPoseError(f"category {category}: unknown sequence(s) {', '.join(missing)}")
        by_sequence = {s: by_sequence[s] for s in sequences}

    videos, errors = [], {}
    for name in sorted(by_sequence):
        try:
            frames = sorted((_parse_frame(root, category, r, jgz) for r in by_sequence[name]), key=lambda f: f.frame_number)
            if len(frames) < MIN_FRAMES:
                raise UnsPoseError(f"sequence {name}: {len(frames)} annotated frame(s), expected at least {MIN_FRAMES}")
            seq_record = seq_records.get(name, {})
            pc_rel = (seq_record.get("point_cloud") or {}).get("path") or f"{category}/{name}/pointcloud.ply"
            pc_path = _resolve(root, category, pc_rel)
            meta = {
                "annotation_format": "v2" if "intrinsics_format" in by_sequence[name][0].get("viewpoint", {}) else "v1",
                "root": str(root),
            }
            videos.append(Video(category, name, tuple(frames), pc_path if pc_path.exists() else None, meta))
        except UnsPoseError as exc:
            errors[name] = str(exc)
    return CategoryVideos(category, tuple(videos), errors)


def read_video(root: Path, category: str, sequence: str) -> Video:
    """One sequence; raises :class:`UnsPoseError` if it is not usable."""
    result = read_category(root, category, sequences=[sequence])
    if sequence in result.errors:
        raise UnsPoseError(result.errors[sequence])
    return result.videos[0]


def frame_record(root: Path, category: str, sequence: str, frame: Frame, mask_mass: float | None = None) -> dict:
    """The CO3D v2 ``frame_annotations`` record of one frame (paths made relative to ``root``)."""
    height, width = frame.image_size
    rel = lambda p: Path(p).resolve().relative_to(Path(root).resolve()).as_posix()  # noqa: E731
    return {
        "sequence_name": sequence,
        "frame_number": int(frame.frame_number),
        "frame_timestamp": float(frame.frame_number) / 30.0,
        "image": {"path": rel(frame.image_path), "size": [int(height), int(width)]},
        "depth": None,
        "mask": None if frame.mask_path is None else {"path": rel(frame.mask_path), "mass": mask_mass},
        "viewpoint": opencv_to_ndc(frame.camera_from_world, frame.K, width, height, "ndc_isotropic"),
        "meta": {"frame_type": "train_known"},
    }


def write_annotations(root: Path, category: str, videos: list[Video], *, merge: bool = True) -> None:
    """Write (or, with ``merge``, update) ``frame_annotations.jgz`` and ``sequence_annotations.jgz``.

    The frames' image, mask and point-cloud files must already be under ``root/category``. With
    ``merge`` the records of other sequences already in the files are kept; those of the given
    sequences are replaced. Written atomically.
    """
    root = Path(root)
    cat_dir = root / category
    names = {v.sequence for v in videos}
    frames_out, seqs_out = [], []
    if merge and (cat_dir / "frame_annotations.jgz").is_file():
        frames_out = [r for r in _load_jgz(cat_dir / "frame_annotations.jgz", required=True) if r.get("sequence_name") not in names]
        seqs_out = [r for r in _load_jgz(cat_dir / "sequence_annotations.jgz", required=False) if r.get("sequence_name") not in names]
    for video in videos:
        masses = video.meta.get("mask_mass", {})
        for frame in video.frames:
            frames_out.append(frame_record(root, category, video.sequence, frame, masses.get(frame.frame_number)))
        pc = None
        if video.point_cloud_path is not None:
            relative = Path(video.point_cloud_path).resolve().relative_to(root.resolve()).as_posix()
            pc = {"path": relative, "quality_score": None, "n_points": video.meta.get("n_points")}
        seqs_out.append(
            {
                "sequence_name": video.sequence,
                "category": category,
                "video": {"path": None, "length": len(video.frames)},
                "point_cloud": pc,
                "meta": {k: v for k, v in video.meta.items() if k not in ("mask_mass", "root")},
                "viewpoint_quality_score": None,
            }
        )
    frames_out.sort(key=lambda r: (r["sequence_name"], r["frame_number"]))
    seqs_out.sort(key=lambda r: r["sequence_name"])
    atomic_write_json(cat_dir / "sequence_annotations.jgz", seqs_out, gzipped=True)
    atomic_write_json(cat_dir / "frame_annotations.jgz", frames_out, gzipped=True)
