"""Pose overlays: the template drawn over an image in a given pose, as its silhouette's outline
and the object's axes (forward, left, up), which read at a glance where a dense wireframe hides
the object; the wireframe of its shape edges remains for close inspection."""

from __future__ import annotations

import cv2
import numpy as np
import trimesh

from uns_pose.geometry.cameras import project_points
from uns_pose.pose.inference import PosePrediction
from uns_pose.pose.template import Template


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


AXIS_COLORS = ((230, 40, 40), (40, 200, 40), (50, 110, 255))
"""RGB of the template's forward, left and up axes (:attr:`uns_pose.pose.template.Template.axes`)."""


def draw_silhouette(image: np.ndarray, camera_from_object: np.ndarray, K: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                    color=(0, 255, 0)) -> np.ndarray:
    """(H, W, 3) uint8 copy of ``image`` with the outline of the mesh's silhouette under
    ``camera_from_object`` (4, 4) and ``K`` (3, 3); unchanged if any vertex is behind the camera.
    vertices (V, 3) object frame, faces (F, 3)."""
    out = image.copy()
    uv, depth = project_points(vertices, camera_from_object, K)
    if (depth <= 0).any():
        return out
    h, w = image.shape[:2]
    pad = np.array([w, h])  # the silhouette may leave the image: drawn on a larger canvas, then cropped
    mask = np.zeros((3 * h, 3 * w), np.uint8)
    triangles = np.round(uv[faces] + pad).astype(np.int32)  # (F, 3, 2)
    cv2.fillPoly(mask, list(triangles), 255)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    canvas = np.zeros((3 * h, 3 * w, 3), np.uint8)
    canvas[h : 2 * h, w : 2 * w] = out
    cv2.drawContours(canvas, contours, -1, color, max(1, round(min(h, w) / 250)), cv2.LINE_AA)
    return canvas[h : 2 * h, w : 2 * w].copy()


def draw_axes(image: np.ndarray, camera_from_object: np.ndarray, K: np.ndarray, center: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 copy of ``image`` with three arrows from ``center`` (3,) along the rows of
    ``axes`` (3, 3; forward red, left green, up blue; object units); unchanged if behind the camera."""
    out = image.copy()
    ends = np.asarray(center, float)[None] + np.vstack([np.zeros(3), axes])
    uv, depth = project_points(ends, camera_from_object, K)
    if (depth <= 0).any():
        return out
    thickness = max(1, round(min(image.shape[:2]) / 150))
    for axis in np.argsort(-depth[1:]):  # the farthest first, so the nearest axis is drawn on top
        cv2.arrowedLine(out, tuple(int(x) for x in uv[0]), tuple(int(x) for x in uv[axis + 1]), AXIS_COLORS[axis], thickness,
                        cv2.LINE_AA, tipLength=0.15)
    return out


def draw_pose(image: np.ndarray, camera_from_object: np.ndarray, K: np.ndarray, template: Template, color=(0, 255, 0)) -> np.ndarray:
    """:func:`draw_silhouette` and :func:`draw_axes` (the template's forward, left and up from its
    centre, half its diameter long): where the object is and which way it faces."""
    out = draw_silhouette(image, camera_from_object, K, template.vertices, template.faces, color)
    return draw_axes(out, camera_from_object, K, template.center, 0.5 * template.diameter * template.axes)


def draw_box(image: np.ndarray, box: tuple, color=(255, 210, 0)) -> np.ndarray:
    """(H, W, 3) uint8 copy of ``image`` with the rectangle ``box`` (x0, y0, x1, y1) pixels, clipped
    to the image (a box that runs off the edge is drawn along it)."""
    out = image.copy()
    h, w = image.shape[:2]
    x0, x1 = (int(np.clip(round(v), 0, w - 1)) for v in (box[0], box[2]))
    y0, y1 = (int(np.clip(round(v), 0, h - 1)) for v in (box[1], box[3]))
    cv2.rectangle(out, (x0, y0), (x1, y1), color, max(1, round(min(image.shape[:2]) / 200)), cv2.LINE_AA)
    return out


def draw_overlay(image: np.ndarray, prediction: PosePrediction, template: Template, color=(0, 255, 0)) -> np.ndarray:
    """The detected box and the template in the predicted pose (:func:`draw_pose`) over the image
    (RGB uint8); the image alone if no object was found."""
    out = image.copy() if prediction.box is None else draw_box(image, prediction.box)
    if prediction.score <= -1:
        return out
    return draw_pose(out, prediction.camera_from_object, prediction.K, template, color)
