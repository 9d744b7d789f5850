"""Structure-from-motion accuracy against known cameras: relative rotations, which do not depend
on the (arbitrary) world frame either reconstruction is in."""

from __future__ import annotations

import numpy as np

from uns_pose.geometry.transforms import rotation_angle_deg


def relative_rotation_errors(camera_from_world_a: np.ndarray, camera_from_world_b: np.ndarray) -> np.ndarray:
    """Angle (degrees) between the relative rotations ``R_i R_j^T`` of two camera sets, over all
    pairs i < j. Inputs: (N, 4, 4) (or (N, 3, 3)) extrinsics of the same N frames in any two worlds."""
    Ra, Rb = camera_from_world_a[:, :3, :3], camera_from_world_b[:, :3, :3]
    i, j = np.triu_indices(len(Ra), k=1)
    rel_a = Ra[i] @ np.transpose(Ra[j], (0, 2, 1))
    rel_b = Rb[i] @ np.transpose(Rb[j], (0, 2, 1))
    return rotation_angle_deg(rel_a, rel_b)
