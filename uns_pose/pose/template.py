"""The template: the reference video's mesh in the canonical frame (= the reference's world), and
the canonical up direction estimated from the reference video's cameras (handheld cameras stay
roughly upright), which orients the pose grid."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh.remesh

from uns_pose.data.co3d import read_video
from uns_pose.errors import UnsPoseError
from uns_pose.geometry.transforms import camera_up, diameter
from uns_pose.io import read_mesh
from uns_pose.layout import CategoryLayout


def horizontal_axes(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes (3,), (3,) spanning the plane normal to ``up`` (3,): azimuth 0 and 90 degrees."""
    up = up / np.linalg.norm(up)
    x = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    x /= np.linalg.norm(x)
    return x, np.cross(up, x)


def frame_axes(up: np.ndarray) -> np.ndarray:
    """(3, 3) unit rows forward, left, up: :func:`horizontal_axes` (azimuth 0 and 90) and ``up`` (3,), right-handed."""
    forward, left = horizontal_axes(up)
    return np.stack([forward, left, up / np.linalg.norm(up)])


def viewpoint_angles(offsets: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(N, 2) radians, where cameras stand: azimuth in [-pi, pi) about ``up`` (3,) from
    :func:`horizontal_axes`' first axis, and elevation in [-pi/2, pi/2] above the horizontal plane,
    of camera centres ``offsets`` (N, 3) taken relative to the object's centre."""
    x, y = horizontal_axes(up)
    height = offsets @ (up / np.linalg.norm(up))
    return np.stack([np.arctan2(offsets @ y, offsets @ x), np.arctan2(height, np.hypot(offsets @ x, offsets @ y))], 1)


@dataclass(frozen=True)
class Template:
    """Attributes: vertices (V, 3) and faces (F, 3) in the canonical frame; up (3,) unit;
    center (3,) and diameter of the vertices; reference: its sequence."""

    vertices: np.ndarray
    faces: np.ndarray
    up: np.ndarray
    center: np.ndarray
    diameter: float
    reference: str

    def camera_viewpoints(self, camera_from_canonical: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where each camera (N, 4, 4) similarity canonical -> camera stands around the template's
        centre: (N,) azimuths in [-pi, pi) about ``up`` from :func:`horizontal_axes`' first axis, and
        (N,) elevations in [-pi/2, pi/2] above the horizontal plane, radians."""
        A, t = camera_from_canonical[:, :3, :3], camera_from_canonical[:, :3, 3]
        angles = viewpoint_angles(-np.linalg.solve(A, t[..., None])[..., 0] - self.center, self.up)
        return angles[:, 0], angles[:, 1]

    @property
    def axes(self) -> np.ndarray:
        """(3, 3) unit rows: forward (azimuth 0, :func:`horizontal_axes`' first axis), left (azimuth
        90) and up — the frame the overlays draw and the viewpoints are measured in."""
        return frame_axes(self.up)

    def neighbour_mask(self, radius: float) -> np.ndarray:
        """(V, V) True where two different vertices are closer than ``radius`` x diameter."""
        d = np.linalg.norm(self.vertices[:, None] - self.vertices[None], axis=-1)
        mask = d < radius * self.diameter
        np.fill_diagonal(mask, False)
        return mask


MIN_TEMPLATE_EDGE = 0.02
"""The finest template edge allowed, as a fraction of the diameter: each halving of the edge
quadruples the faces (0.1 gives 1200-1800 on the sample, 0.02 would give tens of thousands)."""


def subdivide(vertices: np.ndarray, faces: np.ndarray, max_edge: float) -> tuple[np.ndarray, np.ndarray]:
    """The same surface, its faces split in four (trimesh) until no edge is longer than ``max_edge``
    (the vertices' units): vertices (V, 3), faces (F, 3) -> (V', 3), (F', 3), V' >= V."""
    if max_edge <= 0:
        raise ValueError(f"max_edge: expected > 0, got {max_edge}")
    v, f = trimesh.remesh.subdivide_to_size(vertices, faces, max_edge)
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


def load_template(data: Path, layout: CategoryLayout, max_edge: float | None = None) -> Template:
    """The reference's mesh (world frame of the reference = canonical frame) and up, from the
    alignment summary in ``layout``; with ``max_edge``, subdivided until no edge is longer than
    that fraction of the mesh's diameter (:func:`subdivide`)."""
    if max_edge is not None and not MIN_TEMPLATE_EDGE <= max_edge <= 1:
        raise UnsPoseError(f"template edge {max_edge}: expected a fraction of the diameter in [{MIN_TEMPLATE_EDGE}, 1], or None")
    summary_path = layout.alignment_summary
    if not summary_path.is_file():
        raise UnsPoseError(f"{summary_path}: no alignment; run python -m uns_pose align --category {layout.category} first")
    reference = json.loads(summary_path.read_text())["reference"]
    vertices, faces = read_mesh(layout.mesh(reference))
    if max_edge is not None:
        vertices, faces = subdivide(vertices, faces, max_edge * diameter(vertices))
    up = camera_up(read_video(Path(data), layout.category, reference).camera_from_world)
    return Template(vertices, faces, up, vertices.mean(0), diameter(vertices), reference)
