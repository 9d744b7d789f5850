"""Reading and writing frames, masks and point clouds with one-line errors."""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
import trimesh

from uns_pose.errors import UnsPoseError
from uns_pose.io import atomic_write_bytes


def _decode(path: Path, flags: int) -> np.ndarray:
    if not path.is_file():
        raise UnsPoseError(f"{path}: file is missing")
    data = np.fromfile(path, dtype=np.uint8)
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise UnsPoseError(f"{path}: cannot decode image (corrupt or not an image file)")
    return image


def _check_size(path: Path, image: np.ndarray, expected_size: tuple[int, int] | None, what: str) -> None:
    if expected_size is not None and tuple(image.shape[:2]) != tuple(expected_size):
        raise UnsPoseError(
            f"{path}: {what} is {image.shape[0]}x{image.shape[1]} (HxW), expected {expected_size[0]}x{expected_size[1]}"
        )


def read_rgb(path: Path, expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB. Grayscale, RGBA and 16-bit files are converted."""
    image = _decode(Path(path), cv2.IMREAD_UNCHANGED)
    if image.dtype == np.uint16:
        image = (image / 257.0).round().astype(np.uint8)
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    else:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    _check_size(Path(path), image, expected_size, "image")
    return image


def read_mask(path: Path, expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) float32 in [0, 1]; CO3D masks are 8-bit grayscale probabilities."""
    mask = _decode(Path(path), cv2.IMREAD_UNCHANGED)
    if mask.ndim == 3:
        mask = mask[..., 0]
    scale = 65535.0 if mask.dtype == np.uint16 else 255.0 if mask.dtype == np.uint8 else 1.0
    mask = mask.astype(np.float32) / scale
    _check_size(Path(path), mask, expected_size, "mask")
    return mask


def write_jpeg(path: Path, rgb: np.ndarray, quality: int = 90) -> None:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    atomic_write_bytes(Path(path), buf.tobytes())


def write_png(path: Path, image: np.ndarray) -> None:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    assert ok
    atomic_write_bytes(Path(path), buf.tobytes())


def read_point_cloud(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float64 points and (N, 3) uint8 colours or None, from a PLY file."""
    path = Path(path)
    if not path.is_file():
        raise UnsPoseError(f"{path}: point cloud file is missing")
    try:
        cloud = trimesh.load(path, process=False)
    except Exception as exc:  # trimesh raises many types for a bad file
        raise UnsPoseError(f"{path}: cannot read point cloud ({type(exc).__name__}: {exc})") from None
    points = np.asarray(getattr(cloud, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise UnsPoseError(f"{path}: expected a PLY with (N, 3) vertices")
    colors = getattr(cloud, "colors", None)
    colors = None if colors is None or len(colors) != len(points) else np.asarray(colors)[:, :3].astype(np.uint8)
    return points, colors


def write_point_cloud(path: Path, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    cloud = trimesh.PointCloud(np.asarray(points, dtype=np.float32), colors=colors)
    buf = io.BytesIO()
    cloud.export(buf, file_type="ply")
    atomic_write_bytes(Path(path), buf.getvalue())
