"""Typed containers for videos and frames (CO3D field names kept where they exist)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uns_pose.errors import UnsPoseError


def evenly_spaced(total: int, count: int) -> np.ndarray:
    """(min(count, total),) sorted distinct int64 indices spread evenly over ``range(total)``,
    first and last included (the frames a stage uses of a video, the views kept of a vertex)."""
    if total <= 0 or count <= 0:
        return np.zeros(0, np.int64)
    return np.unique(np.linspace(0, total - 1, min(count, total)).round().astype(np.int64))


@dataclass(frozen=True)
class Frame:
    """One frame of a video; images are read lazily through :class:`Video`.

    Attributes:
        frame_number: CO3D ``frame_number``.
        image_path: absolute path of the RGB image.
        mask_path: absolute path of the foreground mask, or None.
        camera_from_world: (4, 4) OpenCV extrinsics (``x_cam = R x_world + t``), world units.
        K: (3, 3) pixel intrinsics.
        image_size: (H, W) in pixels, as annotated.
    """

    frame_number: int
    image_path: Path
    mask_path: Path | None
    camera_from_world: np.ndarray
    K: np.ndarray
    image_size: tuple[int, int]


@dataclass(frozen=True)
class Video:
    """An object-centric video in the internal convention.

    Attributes:
        category: CO3D category name.
        sequence: CO3D ``sequence_name``.
        frames: the annotated frames, sorted by frame number.
        point_cloud_path: the sequence's ``pointcloud.ply`` (world coordinates), or None.
        meta: free-form metadata (annotation format version, source, ...).
    """

    category: str
    sequence: str
    frames: tuple[Frame, ...]
    point_cloud_path: Path | None = None
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def camera_from_world(self) -> np.ndarray:
        """(N, 4, 4) extrinsics of all frames."""
        return np.stack([f.camera_from_world for f in self.frames])

    @property
    def K(self) -> np.ndarray:
        """(N, 3, 3) intrinsics of all frames."""
        return np.stack([f.K for f in self.frames])

    @property
    def image_sizes(self) -> np.ndarray:
        """(N, 2) (H, W) per frame."""
        return np.array([f.image_size for f in self.frames], dtype=np.int64)

    def evenly_spaced_frames(self, count: int) -> np.ndarray:
        """Indices of ``count`` frames spread evenly over the video (all of them if it is shorter)."""
        return evenly_spaced(len(self.frames), count)

    def image(self, index: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of frame ``index``."""
        from uns_pose.data.images import read_rgb

        frame = self.frames[index]
        return read_rgb(frame.image_path, expected_size=frame.image_size)

    def mask(self, index: int) -> np.ndarray:
        """(H, W) float32 foreground probability in [0, 1] of frame ``index``."""
        from uns_pose.data.images import read_mask

        frame = self.frames[index]
        if frame.mask_path is None:
            raise UnsPoseError(f"sequence {self.sequence}: frame {frame.frame_number} has no mask; masks are required")
        return read_mask(frame.mask_path, expected_size=frame.image_size)

    def point_cloud(self) -> tuple[np.ndarray, np.ndarray | None]:
        """(N, 3) float64 world points and (N, 3) uint8 colours (or None)."""
        from uns_pose.data.images import read_point_cloud

        if self.point_cloud_path is None:
            raise UnsPoseError(f"sequence {self.sequence}: no point cloud (expected {self.sequence}/pointcloud.ply)")
        return read_point_cloud(self.point_cloud_path)
