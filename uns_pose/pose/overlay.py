"""Pose overlays: the template's wireframe drawn over an image in a given pose."""

from __future__ import annotations

import cv2
import numpy as np
import trimesh

from uns_pose.geometry.cameras import project_points
from uns_pose.pose.inference import PosePrediction


def outline_edges(vertices: np.ndarray, faces: np.ndarray, min_angle_deg: float = 1.0) -> np.ndarray:
    """(E, 2) vertex pairs of the mesh's edges that draw its shape: those between faces that meet at
    more than ``min_angle_deg`` and those with one face; the edges inside a flat region (e.g. those
    a subdivision adds) are left out. vertices (V, 3), faces (F, 3)."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    creases = mesh.face_adjacency_edges[mesh.face_adjacency_angles > np.radians(min_angle_deg)]
    borders = mesh.edges_sorted[trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)]
    return np.unique(np.concatenate([np.sort(creases, axis=1), borders]), axis=0)


def draw_wireframe(image: np.ndarray, camera_from_object: np.ndarray, K: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                   color=(0, 255, 0), opacity: float = 1.0) -> np.ndarray:
    """(H, W, 3) uint8 copy of ``image`` with the mesh's :func:`outline_edges` drawn under ``camera_from_object``
    (4, 4, rigid or similarity) and ``K`` (3, 3), blended with ``opacity`` so the object stays
    visible under them; unchanged if any vertex is behind the camera. vertices (V, 3) in the
    object frame, faces (F, 3)."""
    out = image.copy()
    uv, depth = project_points(vertices, camera_from_object, K)
    if (depth <= 0).any():
        return out
    for a, b in outline_edges(vertices, faces):
        cv2.line(out, tuple(int(x) for x in uv[a]), tuple(int(x) for x in uv[b]), color, 1, cv2.LINE_AA)
    return out if opacity >= 1 else cv2.addWeighted(out, opacity, image, 1 - opacity, 0)


def draw_box(image: np.ndarray, box: tuple, color=(255, 210, 0)) -> np.ndarray:
    """(H, W, 3) uint8 copy of ``image`` with the rectangle ``box`` (x0, y0, x1, y1) pixels."""
    out = image.copy()
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    cv2.rectangle(out, (x0, y0), (x1, y1), color, max(1, round(min(image.shape[:2]) / 200)), cv2.LINE_AA)
    return out


def draw_overlay(image: np.ndarray, prediction: PosePrediction, template_vertices: np.ndarray, faces: np.ndarray,
                 color=(0, 255, 0), opacity: float = 0.55) -> np.ndarray:
    """The detected box and the template's wireframe in the predicted pose over the image (RGB
    uint8); the image alone if no object was found."""
    out = image.copy() if prediction.box is None else draw_box(image, prediction.box)
    if prediction.score <= -1:
        return out
    return draw_wireframe(out, prediction.camera_from_object, prediction.K, template_vertices, faces, color, opacity)
