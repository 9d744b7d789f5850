"""The template: the reference video's mesh in the canonical frame (= the reference's world), and
the canonical up direction estimated from the reference video's cameras (handheld cameras stay
roughly upright), which orients the pose grid."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from uns_pose.data.co3d import read_video
from uns_pose.errors import UnsPoseError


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

    def neighbour_mask(self, radius: float) -> np.ndarray:
        """(V, V) True where two different vertices are closer than ``radius`` x diameter."""
        d = np.linalg.norm(self.vertices[:, None] - self.vertices[None], axis=-1)
        mask = d < radius * self.diameter
        np.fill_diagonal(mask, False)
        return mask


def camera_up(camera_from_world: np.ndarray) -> np.ndarray:
    """Mean 'up' (-y camera axis) of a video's cameras (N, 4, 4), in world coordinates, unit."""
    ups = -camera_from_world[:, 1, :3]
    up = ups.mean(0)
    return up / np.linalg.norm(up)


def load_template(data: Path, out: Path, category: str) -> Template:
    """The reference's mesh and up from ``OUT/<category>/alignment/summary.json``."""
    summary_path = Path(out) / category / "alignment" / "summary.json"
    if not summary_path.is_file():
        raise UnsPoseError(f"{summary_path}: no alignment; run python -m uns_pose align --category {category} first")
    reference = json.loads(summary_path.read_text())["reference"]
    mesh = trimesh.load(Path(out) / category / reference / "mesh.ply", process=False)
    video = read_video(Path(data), category, reference)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    up = camera_up(video.camera_from_world)
    from scipy.spatial.distance import pdist

    return Template(vertices, np.asarray(mesh.faces, dtype=np.int64), up, vertices.mean(0), float(pdist(vertices).max()), reference)
