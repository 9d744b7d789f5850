"""Rigid and similarity transforms, cameras built from a viewing direction, projections to pixels,
intrinsics of a resampled image, and the small geometric facts every stage shares.

Conventions (the project's, see :mod:`uns_pose.geometry.cameras`): transforms are (4, 4) matrices
acting on column vectors and are named by what they map (``camera_from_world`` maps world points
into the camera), so products chain right to left. A *similarity* ``s R x + t`` stores ``s R`` in
its upper-left block; its scale is ``cbrt(det)``. Cameras are OpenCV: x right, y down, z forward.
Rotation angles use :func:`roma.rotmat_geodesic_distance`; the rotation groups come from scipy.
"""

from __future__ import annotations

import numpy as np
import roma
import torch
from scipy.spatial import ConvexHull
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

__all__ = [
    "camera_up",
    "diameter",
    "grid_intrinsics",
    "image_axes",
    "look_at",
    "octahedral_rotations",
    "rigid_part",
    "rotation_angle_deg",
    "rotation_of",
    "similarity_scale",
    "to_screen",
    "transform_points",
]


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0]), roll: float = 0.0) -> np.ndarray:
    """(4, 4) rigid ``camera_from_world`` of a camera at ``eye`` looking at ``target``.

    Args:
        eye, target: (3,) world points; up: (3,) world direction that points up the image (camera
            -y), need not be unit; roll: radians about the optical axis (positive turns the image
            counter-clockwise as seen by the camera).
    If ``up`` is parallel to the viewing direction the world x axis is used to fix the image axes.
    """
    z = np.asarray(target, np.float64) - np.asarray(eye, np.float64)
    R = image_axes(z / np.linalg.norm(z), up)
    c, s = np.cos(roll), np.sin(roll)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ R
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ eye
    return T


def image_axes(forward: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """(3, 3) rows = the camera's x (image right), y (image down) and z (``forward``, unit) axes in
    world coordinates for a camera looking along ``forward`` with ``up`` (3,) up the image."""
    x = np.cross(forward, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(forward, np.array([1.0, 0, 0]))
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(forward, x), forward])


def similarity_scale(T: np.ndarray) -> np.ndarray:
    """Scale ``s`` of similarities (..., 4, 4) or (..., 3, 3) ``s R`` -> (...): the root mean square
    of the columns' norms, signed by the determinant (``cbrt(det)`` for an exact similarity).

    Computed from products, sums and a square root, which IEEE 754 rounds exactly on every SIMD
    path: numpy's ``cbrt`` differs between its AVX-512 and AVX2 kernels in the last bit, and every
    rotation angle behind the alignment's choices went through it."""
    M = np.asarray(T, np.float64)[..., :3, :3]
    return np.sign(np.linalg.det(M)) * np.sqrt((M * M).sum((-2, -1)) / 3.0)


def rotation_of(T: np.ndarray) -> np.ndarray:
    """Rotation ``R`` of similarities (..., 4, 4) or (..., 3, 3) ``s R`` -> (..., 3, 3), scale removed."""
    M = np.asarray(T)[..., :3, :3]
    return M / similarity_scale(M)[..., None, None]


def rigid_part(similarity: np.ndarray) -> np.ndarray:
    """(4, 4) the rotation and translation of a (4, 4) similarity: the scale leaves the rotation
    block, the translation stays (so a camera's pose keeps its position in the scaled frame)."""
    pose = np.eye(4)
    pose[:3, :3] = rotation_of(similarity)
    pose[:3, 3] = similarity[:3, 3]
    return pose


def transform_points(a_from_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Points (N, 3) in frame b -> (N, 3) in frame a under a (4, 4) rigid or similarity transform."""
    return points_b @ a_from_b[:3, :3].T + a_from_b[:3, 3]


def rotation_angle_deg(R_a, R_b) -> np.ndarray:
    """Angle (degrees) of ``R_a^T R_b`` for rotations (..., 3, 3), broadcast; numpy in, numpy out.

    The geodesic distance of :func:`roma.rotmat_geodesic_distance`, equal to the protocol's
    ``arccos(clip((tr(R_a^T R_b) - 1) / 2, -1, 1))`` and better conditioned near 0."""
    a = torch.as_tensor(np.asarray(R_a, np.float64))
    b = torch.as_tensor(np.asarray(R_b, np.float64))
    return np.degrees(roma.rotmat_geodesic_distance(a, b).numpy())


def octahedral_rotations() -> np.ndarray:
    """(24, 3, 3) the proper rotations that permute and flip the coordinate axes (exact integers)."""
    return np.round(Rotation.create_group("O").as_matrix())


def camera_up(camera_from_world: np.ndarray) -> np.ndarray:
    """(3,) unit world direction of the mean image-up (camera -y) of cameras (N, 4, 4): handheld
    cameras stay roughly upright, so this estimates the scene's up."""
    up = -np.asarray(camera_from_world)[:, 1, :3].mean(0)
    return up / max(float(np.linalg.norm(up)), 1e-12)


def diameter(points: np.ndarray) -> float:
    """Largest distance between two of ``points`` (N, 3) (0 for fewer than 2). Large sets are
    reduced to their convex hull first, which holds every farthest pair."""
    points = np.asarray(points, np.float64)
    if len(points) < 2:
        return 0.0
    if len(points) > 2000:
        try:
            points = points[ConvexHull(points).vertices]
        except Exception:  # flat or degenerate sets: the hull is undefined, pdist still is
            pass
    return float(pdist(points).max())


def to_screen(points_camera: torch.Tensor, K: torch.Tensor, min_depth: float = 1e-6) -> torch.Tensor:
    """Camera points (N, 3) -> (N, 3) ``(u, v, z)``: pixels under intrinsics K (3, 3) and the
    camera depth, the input of :func:`uns_pose.geometry.rasterizer.rasterize`. Differentiable."""
    z = points_camera[:, 2:3]
    uv = (points_camera @ K.T)[:, :2] / z.clamp(min=min_depth)
    return torch.cat([uv, z], 1)


def grid_intrinsics(K, image_size: int, grid: int):
    """Intrinsics (3, 3) of an ``image_size`` px square image resampled to a ``grid`` x ``grid``
    feature map (a cell is a pixel): ``diag(g/S, g/S, 1) @ K``. Torch or numpy, like ``K``."""
    scale = grid / image_size
    if isinstance(K, torch.Tensor):
        return torch.diag(torch.tensor([scale, scale, 1.0], dtype=K.dtype, device=K.device)) @ K
    return np.diag([scale, scale, 1.0]) @ K
