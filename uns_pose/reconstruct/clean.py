"""Point-cloud cleaning by mask visibility: p(v) = 1/N sum_j delta_j(pi_j(v)) (supplementary)."""

from __future__ import annotations

import numpy as np

from uns_pose.geometry.cameras import project_points


def downsample(points: np.ndarray, max_points: int, rng: np.random.Generator) -> np.ndarray:
    """Indices (M,) of a random subset of at most ``max_points`` of ``points`` (N, 3), sorted."""
    if len(points) <= max_points:
        return np.arange(len(points))
    return np.sort(rng.choice(len(points), size=max_points, replace=False))


def visibility_ratio(points_world: np.ndarray, camera_from_world: np.ndarray, K: np.ndarray, masks: list[np.ndarray]) -> np.ndarray:
    """Mean mask value at each point's projection over all frames.

    Args:
        points_world: (N, 3) world points.
        camera_from_world: (F, 4, 4) extrinsics; K: (F, 3, 3) intrinsics.
        masks: F arrays (H, W) in [0, 1]. A projection outside the frame, or behind the camera,
            counts as 0.
    Returns:
        (N,) ratios in [0, 1].
    """
    total = np.zeros(len(points_world))
    for j, mask in enumerate(masks):
        uv, depth = project_points(points_world, camera_from_world[j], K[j])
        h, w = mask.shape
        col = np.floor(uv[:, 0]).astype(np.int64)
        row = np.floor(uv[:, 1]).astype(np.int64)
        inside = (depth > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        total[inside] += mask[row[inside], col[inside]]
    return total / max(len(masks), 1)
