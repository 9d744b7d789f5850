"""Cameras, transforms, crops and the project's one rasterizer (pure torch)."""

from uns_pose.geometry.cameras import (
    camera_centers,
    default_intrinsics,
    ndc_to_opencv,
    opencv_to_ndc,
    optical_axes,
    project_points,
    ray_convergence_point,
)
from uns_pose.geometry.crop import box_mask, crop_around_mask
from uns_pose.geometry.rasterizer import Fragments, interpolate, rasterize
from uns_pose.geometry.transforms import (
    camera_up,
    diameter,
    grid_intrinsics,
    image_axes,
    look_at,
    octahedral_rotations,
    rigid_part,
    rotation_angle_deg,
    rotation_of,
    similarity_scale,
    to_screen,
    transform_points,
)

__all__ = [
    "Fragments",
    "box_mask",
    "camera_centers",
    "camera_up",
    "crop_around_mask",
    "default_intrinsics",
    "diameter",
    "grid_intrinsics",
    "image_axes",
    "interpolate",
    "look_at",
    "ndc_to_opencv",
    "octahedral_rotations",
    "opencv_to_ndc",
    "optical_axes",
    "project_points",
    "rasterize",
    "ray_convergence_point",
    "rigid_part",
    "rotation_angle_deg",
    "rotation_of",
    "similarity_scale",
    "to_screen",
    "transform_points",
]
