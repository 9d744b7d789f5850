"""Pose overlays: the template's wireframe drawn over an image in a given pose."""

from __future__ import annotations

import cv2
import numpy as np

from uns_pose.geometry.cameras import project_points
from uns_pose.pose.inference import PosePrediction


def draw_wireframe(image: np.ndarray, camera_from_object: np.ndarray, K: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                   color=(0, 255, 0), opacity: float = 1.0) -> np.ndarray:
    """(H, W, 3) uint8 copy of ``image`` with the mesh's edges drawn under ``camera_from_object``
    (4, 4, rigid or similarity) and ``K`` (3, 3), blended with ``opacity`` so the object stays
    visible under them; unchanged if any vertex is behind the camera. vertices (V, 3) in the
    object frame, faces (F, 3)."""
    out = image.copy()
    uv, depth = project_points(vertices, camera_from_object, K)
    if (depth <= 0).any():
        return out
    edges = np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1), axis=0)
    for a, b in edges:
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
