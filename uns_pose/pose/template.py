"""The template: the reference video's mesh in the canonical frame (= the reference's world), and
the canonical up direction estimated from the reference video's cameras (handheld cameras stay
roughly upright), which orients the pose grid."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uns_pose.data.co3d import read_video
from uns_pose.errors import UnsPoseError
from uns_pose.geometry.transforms import camera_up, diameter
from uns_pose.io import read_mesh
from uns_pose.layout import CategoryLayout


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


def load_template(data: Path, layout: CategoryLayout) -> Template:
    """The reference's mesh (world frame of the reference = canonical frame) and up, from the
    alignment summary in ``layout``."""
    summary_path = layout.alignment_summary
    if not summary_path.is_file():
        raise UnsPoseError(f"{summary_path}: no alignment; run python -m uns_pose align --category {layout.category} first")
    reference = json.loads(summary_path.read_text())["reference"]
    vertices, faces = read_mesh(layout.mesh(reference))
    up = camera_up(read_video(Path(data), layout.category, reference).camera_from_world)
    return Template(vertices, faces, up, vertices.mean(0), diameter(vertices), reference)
