"""Camera conventions and projections.

Convention (the only one used inside uns_pose): OpenCV / COLMAP. Camera x right, y down, z forward;
``x_cam = R @ x_world + t`` (``camera_from_world``); pixel intrinsics ``K``; the image spans
``[0, W] x [0, H]`` with the centre of pixel ``(i, j)`` at ``(j + 0.5, i + 0.5)`` (COLMAP's and
CO3D's continuous convention).

CO3D stores PyTorch3D cameras: row vectors ``X_cam = X_world @ R + T``, camera +x left, +y up, and
intrinsics in NDC units (``intrinsics_format`` ``ndc_isotropic`` in v2; v1 has no field and means
``ndc_norm_image_bounds``). :func:`ndc_to_opencv` converts once, in the reader.
"""

from __future__ import annotations

import numpy as np

# PyTorch3D camera axes -> OpenCV camera axes (x and y flip).
_P3D_TO_CV = np.diag([-1.0, -1.0, 1.0])


def _ndc_rescale(width: int, height: int, intrinsics_format: str) -> np.ndarray:
    half = np.array([width, height], dtype=np.float64) / 2.0
    if intrinsics_format == "ndc_norm_image_bounds":
        return half
    if intrinsics_format == "ndc_isotropic":
        return np.full(2, half.min())
    raise ValueError(
        f"intrinsics_format {intrinsics_format!r}: expected 'ndc_isotropic' or 'ndc_norm_image_bounds'"
    )


def ndc_to_opencv(
    R: np.ndarray,
    T: np.ndarray,
    focal_length: np.ndarray,
    principal_point: np.ndarray,
    width: int,
    height: int,
    intrinsics_format: str = "ndc_isotropic",
) -> tuple[np.ndarray, np.ndarray]:
    """PyTorch3D NDC camera -> OpenCV ``camera_from_world`` (4x4) and pixel ``K`` (3x3).

    Args:
        R: (3, 3) PyTorch3D rotation (row-vector convention, ``X_cam = X_world @ R + T``).
        T: (3,) PyTorch3D translation.
        focal_length: (2,) NDC focal length (fx, fy).
        principal_point: (2,) NDC principal point (px, py), +x left, +y up.
        width, height: image size in pixels.
        intrinsics_format: ``ndc_isotropic`` (CO3D v2) or ``ndc_norm_image_bounds`` (CO3D v1).
    """
    rescale = _ndc_rescale(width, height, intrinsics_format)
    half = np.array([width, height], dtype=np.float64) / 2.0
    focal_px = np.asarray(focal_length, dtype=np.float64) * rescale
    principal_px = half - np.asarray(principal_point, dtype=np.float64) * rescale
    camera_from_world = np.eye(4)
    camera_from_world[:3, :3] = _P3D_TO_CV @ np.asarray(R, dtype=np.float64).T
    camera_from_world[:3, 3] = _P3D_TO_CV @ np.asarray(T, dtype=np.float64)
    K = np.array([[focal_px[0], 0.0, principal_px[0]], [0.0, focal_px[1], principal_px[1]], [0.0, 0.0, 1.0]])
    return camera_from_world, K


def opencv_to_ndc(
    camera_from_world: np.ndarray, K: np.ndarray, width: int, height: int, intrinsics_format: str = "ndc_isotropic"
) -> dict:
    """Inverse of :func:`ndc_to_opencv`: a CO3D ``viewpoint`` dict (R, T, focal_length,
    principal_point, intrinsics_format). ``camera_from_world`` must be rigid (no scale)."""
    rescale = _ndc_rescale(width, height, intrinsics_format)
    half = np.array([width, height], dtype=np.float64) / 2.0
    R = (_P3D_TO_CV @ camera_from_world[:3, :3]).T
    T = _P3D_TO_CV @ camera_from_world[:3, 3]
    focal = np.array([K[0, 0], K[1, 1]]) / rescale
    principal = (half - np.array([K[0, 2], K[1, 2]])) / rescale
    return {
        "R": R.tolist(),
        "T": T.tolist(),
        "focal_length": focal.tolist(),
        "principal_point": principal.tolist(),
        "intrinsics_format": intrinsics_format,
    }


def project_points(
    points_world: np.ndarray, camera_from_world: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection.

    Args:
        points_world: (N, 3) points, world units.
        camera_from_world: (..., 4, 4) extrinsics.
        K: (..., 3, 3) pixel intrinsics.
    Returns:
        uv: (..., N, 2) pixel coordinates (continuous convention); depth: (..., N) camera z.
    """
    R = camera_from_world[..., :3, :3]
    t = camera_from_world[..., :3, 3]
    cam = np.einsum("...ij,nj->...ni", R, points_world) + t[..., None, :]
    depth = cam[..., 2]
    safe = np.where(np.abs(depth) < 1e-12, 1e-12, depth)
    pix = np.einsum("...ij,...nj->...ni", K, cam / safe[..., None])
    return pix[..., :2], depth


def default_intrinsics(height: int, width: int, fov_degrees: float = 55.0) -> np.ndarray:
    """(3, 3) K for an image without calibration: principal point at the centre, square pixels and
    the given horizontal field of view (55 degrees: a phone camera's main lens, roughly)."""
    f = width / 2 / np.tan(np.deg2rad(fov_degrees) / 2)
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])


def camera_centers(camera_from_world: np.ndarray) -> np.ndarray:
    """(..., 4, 4) extrinsics -> (..., 3) camera centres in world coordinates, ``-R^T t``."""
    R = camera_from_world[..., :3, :3]
    t = camera_from_world[..., :3, 3]
    return -np.einsum("...ji,...j->...i", R, t)


def optical_axes(camera_from_world: np.ndarray) -> np.ndarray:
    """(..., 4, 4) extrinsics -> (..., 3) unit viewing directions (camera +z) in world coordinates."""
    return camera_from_world[..., 2, :3] / np.linalg.norm(camera_from_world[..., 2, :3], axis=-1, keepdims=True)


def ray_convergence_point(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Least-squares point closest to a set of rays (supplementary, "Videos Filtering").

    Minimises ``sum_j |(I - n_j n_j^T)(c - r_j)|^2``; the normal equations are
    ``sum_j (I - n_j n_j^T) c = sum_j (I - n_j n_j^T) r_j``. (The supplementary writes the
    projector as ``n n^T``, which is the distance *along* the ray; the perpendicular projector
    ``I - n n^T`` is what "distance to the rays" means.)

    Args:
        origins: (N, 3) ray origins r_j (camera centres), world units.
        directions: (N, 3) ray directions n_j (need not be unit).
    Returns:
        (3,) the point c.
    """
    n = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    projectors = np.eye(3)[None] - n[:, :, None] * n[:, None, :]
    A = projectors.sum(0)
    b = np.einsum("nij,nj->i", projectors, origins)
    return np.linalg.lstsq(A, b, rcond=None)[0]
