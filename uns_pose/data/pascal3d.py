"""Readers for PASCAL3D+ and ObjectNet3D viewpoint annotations (MATLAB ``record`` structs).

Layout: ``ROOT/Annotations/[<subset>/]<name>.mat`` and ``ROOT/Images/[<subset>/]<record.filename>``.
Each object has ``class``, ``bbox`` (x1, y1, x2, y2, pixels) and ``viewpoint`` (``azimuth``,
``elevation``, ``theta`` in degrees, ``distance``, ...). The rotation is
``R = Rz(theta) Rx(-(pi/2 - elevation)) Rz(-azimuth)`` (object/CAD -> camera), in the datasets'
camera frame (x right, y up, looking along -z); :func:`viewpoint_rotation` returns it in OpenCV's
(y down, z forward): ``diag(1, -1, -1) R``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uns_pose.errors import UnsPoseError


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def viewpoint_rotation(azimuth_deg: float, elevation_deg: float, theta_deg: float, *, opencv: bool = True) -> np.ndarray:
    """(3, 3) camera_from_object rotation of a PASCAL3D+ / ObjectNet3D viewpoint (OpenCV camera by default)."""
    a, e, t = np.deg2rad([azimuth_deg, elevation_deg, theta_deg])
    R = _rz(t) @ _rx(-(np.pi / 2 - e)) @ _rz(-a)
    return np.diag([1.0, -1.0, -1.0]) @ R if opencv else R


@dataclass(kw_only=True, frozen=True)
class AnnotatedObject:
    """One annotated object: image, class, box (x1, y1, x2, y2), camera_from_object rotation, flags."""

    image_path: Path
    category: str
    bbox: tuple[float, float, float, float]
    rotation: np.ndarray
    distance: float
    truncated: bool
    occluded: bool
    difficult: bool


def _field(struct, name, default=None):
    return getattr(struct, name, default) if not isinstance(struct, dict) else struct.get(name, default)


def read_annotations(root: Path, categories: list[str] | None = None) -> list[AnnotatedObject]:
    """All objects with a viewpoint under ``root`` (PASCAL3D+ or ObjectNet3D layout)."""
    from scipy.io import loadmat

    root = Path(root)
    ann_dir = root / "Annotations"
    if not ann_dir.is_dir():
        raise UnsPoseError(f"{root}: no Annotations/ folder; expected a PASCAL3D+ or ObjectNet3D root")
    out = []
    for mat in sorted(ann_dir.rglob("*.mat")):
        try:
            record = loadmat(mat, squeeze_me=True, struct_as_record=False)["record"]
        except Exception as exc:
            raise UnsPoseError(f"{mat}: cannot read annotation ({type(exc).__name__}); expected a MATLAB 'record' struct") from None
        objects = np.atleast_1d(_field(record, "objects", []))
        image = root / "Images" / mat.parent.relative_to(ann_dir) / str(_field(record, "filename"))
        for obj in objects:
            vp = _field(obj, "viewpoint")
            cls = str(_field(obj, "class", ""))
            if vp is None or (categories and cls not in categories):
                continue
            try:
                az, el, th = (float(_field(vp, k)) for k in ("azimuth", "elevation", "theta"))
            except (TypeError, ValueError):
                continue  # an object without a usable viewpoint (PASCAL marks some with empty fields)
            bbox = tuple(float(x) for x in np.atleast_1d(_field(obj, "bbox"))[:4])
            out.append(
                AnnotatedObject(
                    image_path=image,
                    category=cls,
                    bbox=bbox,
                    rotation=viewpoint_rotation(az, el, th),
                    distance=float(_field(vp, "distance", 0.0) or 0.0),
                    truncated=bool(_field(obj, "truncated", 0)),
                    occluded=bool(_field(obj, "occluded", 0)),
                    difficult=bool(_field(obj, "difficult", 0)),
                )
            )
    return out
