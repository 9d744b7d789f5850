"""Framing the pose view: the template, the cameras and their labels in view, left of the panel."""

import math

import numpy as np

from viewer.pose_view import PANEL_SHARE, framing_distance


def _project(eye, center, up, points, fov, aspect):
    """(N,) u, v in [0, 1] of points seen from ``eye`` looking at ``center`` (0, 0: top left), and z."""
    forward = (center - eye) / np.linalg.norm(center - eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rel = points - eye
    z = rel @ forward
    tan_v = math.tan(fov / 2)
    return 0.5 + 0.5 * (rel @ right) / (z * aspect * tan_v), 0.5 + 0.5 * (rel @ down) / (z * tan_v), z


def test_every_point_lands_inside_the_view_left_of_the_panel_and_no_farther_back_than_needed():
    rng = np.random.default_rng(0)
    up = np.array([0.0, 0.0, 1.0])
    for _ in range(50):
        center = rng.normal(size=3)
        points = center + rng.normal(size=(6, 3)) * rng.uniform(0.1, 5.0)  # e.g. a camera far behind the template
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        fov, aspect = math.radians(rng.uniform(40, 90)), rng.uniform(0.6, 2.0)
        distance = framing_distance(center, direction, up, points, fov, aspect)
        u, v, z = _project(center + distance * direction, center, up, points, fov, aspect)
        assert np.all(z > 0) and np.all((u >= 0) & (u <= 1 - PANEL_SHARE) & (v >= 0) & (v <= 1))
        # one ladder step nearer, some point leaves the allowed part of the view
        u, v, z = _project(center + distance / 1.05 * direction, center, up, points, fov, aspect)
        if distance > 1.2 * np.max(np.linalg.norm(points - center, axis=1)) * 1.001:
            inside = (z > 0) & (u >= 0.05) & (u <= 0.95 - PANEL_SHARE) & (v >= 0.05) & (v <= 0.95)
            assert not inside.all()
