"""Cameras, projections and the project's one rasterizer (pure torch)."""

from uns_pose.geometry.cameras import (
    camera_centers,
    ndc_to_opencv,
    opencv_to_ndc,
    optical_axes,
    project_points,
    ray_convergence_point,
)
from uns_pose.geometry.rasterizer import Fragments, interpolate, rasterize

__all__ = [
    "Fragments",
    "camera_centers",
    "interpolate",
    "ndc_to_opencv",
    "opencv_to_ndc",
    "optical_axes",
    "project_points",
    "rasterize",
    "ray_convergence_point",
]
