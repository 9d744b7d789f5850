"""Neural meshes: a coarse mesh with a *set* of view features per vertex (paper §3.1).

Each (sub-sampled) frame is cropped around the object (square, ``crop_margin`` x the mask's
bounding box) and resized to ``image_size``; the backbone gives a g x g feature grid. The mesh is
rasterized at that grid with the shared rasterizer; a vertex is visible in a frame if a face
touching it wins the z-buffer at one of its grid cells, and then it receives the bilinearly
sampled feature at its projection.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from uns_pose.data.types import Video
from uns_pose.errors import UnsPoseError
from uns_pose.features.backbone import FeatureExtractor
from uns_pose.geometry.rasterizer import rasterize
from uns_pose.io import atomic_write_bytes


@dataclass(frozen=True)
class NeuralMeshConfig:
    """How view features are gathered onto vertices."""

    max_frames: int = 30
    """Frames used per video (evenly spaced)."""
    max_views_per_vertex: int = 16
    """Keep at most this many views per vertex (evenly spaced over its visible frames)."""
    standardize: bool = True
    """Standardise each feature channel over the video (helps hand-crafted features; harmless for DINOv2)."""


@dataclass(frozen=True)
class NeuralMesh:
    """Mesh + per-vertex view features.

    Attributes:
        sequence: the video.
        vertices: (V, 3) world coordinates; faces: (F, 3).
        features: (V, M, D) float16 view features (zero where ``valid`` is False).
        valid: (V, M) bool; view_ids: (V, M) int32 frame index of each view (-1 if none).
        backbone: name of the feature backbone.
    """

    sequence: str
    vertices: np.ndarray
    faces: np.ndarray
    features: np.ndarray
    valid: np.ndarray
    view_ids: np.ndarray
    backbone: str

    @property
    def seen(self) -> np.ndarray:
        """(V,) bool, vertices with at least one view."""
        return self.valid.any(1)

    def mean_features(self) -> np.ndarray:
        """(V, D) float32 mean over each vertex's valid views (zeros for unseen vertices)."""
        f = self.features.astype(np.float32) * self.valid[..., None]
        return f.sum(1) / np.maximum(self.valid.sum(1, keepdims=True), 1)

    def save(self, path: Path) -> None:
        buf = io.BytesIO()
        np.savez_compressed(buf, sequence=self.sequence, vertices=self.vertices, faces=self.faces, features=self.features,
                            valid=self.valid, view_ids=self.view_ids, backbone=self.backbone)
        atomic_write_bytes(Path(path), buf.getvalue())

    @staticmethod
    def load(path: Path) -> "NeuralMesh":
        with np.load(path, allow_pickle=False) as z:
            return NeuralMesh(str(z["sequence"]), z["vertices"], z["faces"], z["features"], z["valid"], z["view_ids"], str(z["backbone"]))


def pca_colors(features: np.ndarray) -> np.ndarray:
    """(V, 3) uint8 colours from the first three principal components of (V, C) features.

    Fit on the features of several meshes stacked together, so that similar features get similar
    colours across meshes (the feature-PCA view of the inspector and the training recording)."""
    x = features - features.mean(0)
    _, _, Vt = np.linalg.svd(x, full_matrices=False)
    p = x @ Vt[:3].T
    p = (p - p.min(0)) / np.maximum(p.max(0) - p.min(0), 1e-9)
    return (p * 255).astype(np.uint8)


def crop_around_mask(image: np.ndarray, mask: np.ndarray, K: np.ndarray, size: int, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Square crop centred on the mask's bounding box, resized to ``size``.

    Returns the (size, size, 3) crop, its (size, size) mask, and the (3, 3) intrinsics of the crop."""
    ys, xs = np.nonzero(mask >= 0.5)
    if len(xs) == 0:
        h, w = mask.shape
        cx, cy, side = w / 2, h / 2, max(h, w)
    else:
        x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
        cx, cy, side = (x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0) * margin
    s = size / side
    A = np.array([[s, 0, size / 2 - s * cx], [0, s, size / 2 - s * cy]])
    crop = cv2.warpAffine(image, A, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    crop_mask = cv2.warpAffine(mask.astype(np.float32), A, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return crop, crop_mask, np.vstack([A, [0, 0, 1]]) @ K


def visible_vertices(vertices_cam: torch.Tensor, faces: torch.Tensor, K: torch.Tensor, grid: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Vertices visible at a g x g grid and their grid coordinates.

    Args:
        vertices_cam: (V, 3) camera coordinates; faces: (F, 3); K: (3, 3) intrinsics of the grid (pixels = cells).
    Returns:
        visible (V,) bool and uv (V, 2) continuous grid coordinates.
    """
    z = vertices_cam[:, 2:3]
    uv = (vertices_cam @ K.T)[:, :2] / z.clamp(min=1e-6)
    frags = rasterize(torch.cat([uv, z], 1), faces, (grid, grid))
    winners = frags.face_index[frags.mask]
    visible = torch.zeros(len(vertices_cam), dtype=torch.bool)
    visible[faces[winners].reshape(-1)] = True
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < grid) & (uv[:, 1] >= 0) & (uv[:, 1] < grid) & (z[:, 0] > 0)
    return visible & inside, uv


def build_neural_mesh(video: Video, vertices: np.ndarray, faces: np.ndarray, extractor: FeatureExtractor,
                      config: NeuralMeshConfig = NeuralMeshConfig(), *, progress: bool = False) -> NeuralMesh:
    """Project ``video``'s frames' features onto its mesh (vertices (V, 3) world, faces (F, 3))."""
    if len(vertices) < 4:
        raise UnsPoseError(f"sequence {video.sequence}: mesh has {len(vertices)} vertices, expected at least 4")
    size = extractor.config.image_size
    frames = np.unique(np.linspace(0, len(video) - 1, min(config.max_frames, len(video))).round().astype(int))
    verts = torch.tensor(vertices, dtype=torch.float32)
    faces_t = torch.tensor(faces, dtype=torch.long)
    per_vertex: list[list[tuple[int, torch.Tensor]]] = [[] for _ in range(len(vertices))]
    batches = [frames[i : i + extractor.config.batch_size] for i in range(0, len(frames), extractor.config.batch_size)]
    for batch in tqdm(batches, desc=f"features {video.sequence}", unit="batch", disable=not progress, leave=False):
        crops, masks, Ks = zip(*(crop_around_mask(video.image(j), video.mask(j), video.frames[j].K, size, extractor.config.crop_margin) for j in batch))
        feats = extractor(np.stack(crops), np.stack(masks))  # (B, D, g, g)
        grid = feats.shape[-1]
        for b, j in enumerate(batch):
            T = torch.tensor(video.frames[j].camera_from_world, dtype=torch.float32)
            K = torch.tensor(Ks[b], dtype=torch.float32)
            K_grid = torch.diag(torch.tensor([grid / size, grid / size, 1.0])) @ K
            cam = verts @ T[:3, :3].T + T[:3, 3]
            visible, uv = visible_vertices(cam, faces_t, K_grid, grid)
            idx = torch.nonzero(visible).squeeze(1)
            if idx.numel() == 0:
                continue
            # grid_sample coordinates: cell centres at (u + 0.5) -> normalised [-1, 1] with align_corners=False.
            norm = (uv[idx] / grid) * 2 - 1
            sampled = F.grid_sample(feats[b : b + 1], norm[None, None], mode="bilinear", align_corners=False)[0, :, 0].T
            for k, v in enumerate(idx.tolist()):
                per_vertex[v].append((int(j), sampled[k]))
    M, D = config.max_views_per_vertex, extractor.dim
    features = np.zeros((len(vertices), M, D), np.float32)
    valid = np.zeros((len(vertices), M), bool)
    view_ids = np.full((len(vertices), M), -1, np.int32)
    for v, views in enumerate(per_vertex):
        if not views:
            continue
        pick = np.unique(np.linspace(0, len(views) - 1, min(M, len(views))).round().astype(int))
        for m, p in enumerate(pick):
            view_ids[v, m], f = views[p]
            features[v, m] = f.numpy()
            valid[v, m] = True
    if not valid.any():
        raise UnsPoseError(f"sequence {video.sequence}: no mesh vertex is visible in any frame (do the cameras match the mesh?)")
    if config.standardize:
        flat = features[valid]
        mean, std = flat.mean(0), flat.std(0) + 1e-6
        features = np.where(valid[..., None], (features - mean) / std, 0.0)
    if not np.isfinite(features).all():
        raise UnsPoseError(f"sequence {video.sequence}: non-finite (NaN) vertex features")
    return NeuralMesh(video.sequence, np.asarray(vertices, np.float64), np.asarray(faces, np.int64), features.astype(np.float16),
                      valid, view_ids, extractor.name)
