"""Neural meshes: a coarse mesh with a *set* of view features per vertex (paper §3.1).

Each (sub-sampled) frame is cropped around the object (square, ``crop_margin`` x the mask's
bounding box) and resized to ``image_size``; the backbone gives a g x g feature grid. The mesh is
rasterized at that grid with the shared rasterizer; a vertex is visible in a frame if a face
touching it wins the z-buffer at one of its grid cells, and then it receives the bilinearly
sampled feature at its projection.
"""

from __future__ import annotations

import io
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from uns_pose.data.types import Video, evenly_spaced
from uns_pose.errors import UnsPoseError
from uns_pose.features.backbone import FeatureExtractor
from uns_pose.geometry.crop import crop_around_mask
from uns_pose.geometry.rasterizer import rasterize
from uns_pose.geometry.transforms import grid_intrinsics, to_screen
from uns_pose.io import atomic_write_bytes, read_cache


@dataclass(frozen=True)
class NeuralMeshConfig:
    """How view features are gathered onto vertices."""

    max_frames: int = 30
    """Frames used per video (evenly spaced)."""
    max_views_per_vertex: int = 16
    """Keep at most this many views per vertex (evenly spaced over its visible frames)."""
    standardize: bool = True
    """Standardise each feature channel over the video (helps hand-crafted features; harmless for DINOv2)."""


@dataclass(kw_only=True, frozen=True)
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
    colors: np.ndarray | None = None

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
        colors = {} if self.colors is None else {"colors": self.colors}
        np.savez_compressed(buf, sequence=self.sequence, vertices=self.vertices, faces=self.faces, features=self.features,
                            valid=self.valid, view_ids=self.view_ids, backbone=self.backbone, **colors)
        atomic_write_bytes(Path(path), buf.getvalue())

    @staticmethod
    def load(path: Path) -> "NeuralMesh":
        with np.load(path, allow_pickle=False) as z:
            mesh = NeuralMesh(
                sequence=str(z["sequence"]),
                vertices=z["vertices"],
                faces=z["faces"],
                features=z["features"],
                valid=z["valid"],
                view_ids=z["view_ids"],
                backbone=str(z["backbone"]),
                colors=z["colors"] if "colors" in z.files else None,
            )
        V = len(mesh.vertices)
        if mesh.vertices.shape != (V, 3) or mesh.faces.ndim != 2 or mesh.faces.shape[1] != 3 or len(mesh.features) != V \
                or len(mesh.valid) != V or (len(mesh.faces) and (mesh.faces.min() < 0 or mesh.faces.max() >= V)):
            raise UnsPoseError(f"{path}: inconsistent neural mesh arrays (vertices {mesh.vertices.shape}, faces {mesh.faces.shape}, "
                               f"features {mesh.features.shape}, valid {mesh.valid.shape})")
        return mesh


class NeuralMeshFiles(Mapping):
    """{sequence: NeuralMesh} read from the per-video cache files on access, at most ``capacity``
    held at once (least recently used dropped first), so a category's features are never all in
    the driver's memory: a 900-video category with DINOv2-S features would hold about 3 GB.
    Iterating gives the sequences, in the order of ``paths``."""

    def __init__(self, paths: Mapping[str, Path], capacity: int = 64):
        if capacity < 1:
            raise ValueError(f"capacity {capacity}: expected at least 1")
        self.paths = dict(paths)
        self.capacity = capacity
        self._held: OrderedDict[str, NeuralMesh] = OrderedDict()
        self.reads = 0
        """Files read so far (a measure of the cache's hit rate)."""

    def __getitem__(self, sequence: str) -> NeuralMesh:
        if sequence in self._held:
            self._held.move_to_end(sequence)
            return self._held[sequence]
        path = self.paths[sequence]  # KeyError for a sequence outside the store, as a dict
        mesh = read_cache(path, NeuralMesh.load)
        if mesh is None:
            raise UnsPoseError(f"{path}: the neural mesh of {sequence} is no longer readable; run align again to rebuild it")
        self.reads += 1
        self._held[sequence] = mesh
        while len(self._held) > self.capacity:
            self._held.popitem(last=False)
        return mesh

    def __iter__(self):
        return iter(self.paths)

    def __len__(self) -> int:
        return len(self.paths)

    def __contains__(self, sequence) -> bool:  # without reading the file, as the Mapping default would
        return sequence in self.paths


def visible_vertices(vertices_cam: torch.Tensor, faces: torch.Tensor, K: torch.Tensor, grid: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Vertices visible at a g x g grid and their grid coordinates.

    Args:
        vertices_cam: (V, 3) camera coordinates; faces: (F, 3); K: (3, 3) intrinsics of the grid (pixels = cells).
    Returns:
        visible (V,) bool and uv (V, 2) continuous grid coordinates.
    """
    screen = to_screen(vertices_cam, K)
    uv, z = screen[:, :2], screen[:, 2]
    frags = rasterize(screen, faces, (grid, grid))
    winners = frags.face_index[frags.mask]
    visible = torch.zeros(len(vertices_cam), dtype=torch.bool, device=vertices_cam.device)
    visible[faces[winners].reshape(-1)] = True
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < grid) & (uv[:, 1] >= 0) & (uv[:, 1] < grid) & (z > 0)
    return visible & inside, uv


def sample_grid(feature_map: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear features (P, C) of a (C, G, G) map at continuous grid coordinates uv (P, 2), cell
    centres at (u + 0.5, v + 0.5) (``grid_sample`` with ``align_corners=False``)."""
    G = feature_map.shape[-1]
    norm = (uv / G) * 2 - 1
    return F.grid_sample(feature_map[None], norm[None, None], mode="bilinear", align_corners=False)[0, :, 0].T


def gather_views(video: Video, vertices: np.ndarray, faces: np.ndarray, extractor: FeatureExtractor, frames: np.ndarray,
                 *, progress: bool = False) -> tuple[list[list[tuple[int, torch.Tensor]]], np.ndarray]:
    """Per vertex, the (frame index, (D,) feature) of every frame in ``frames`` that sees it, and
    the (V, 3) uint8 mean RGB of the crops at its projections (grey, 128, where no frame sees it).

    Each frame is cropped around its mask, the backbone gives a g x g grid, and a vertex visible
    at that grid receives the bilinearly sampled feature (and crop colour) at its projection."""
    size = extractor.config.image_size
    verts = torch.tensor(vertices, dtype=torch.float32)
    faces_t = torch.tensor(faces, dtype=torch.long)
    per_vertex: list[list[tuple[int, torch.Tensor]]] = [[] for _ in range(len(vertices))]
    rgb_sum, seen = torch.zeros(len(vertices), 3, dtype=torch.float64), torch.zeros(len(vertices), dtype=torch.float64)
    batches = [frames[i : i + extractor.batch_size] for i in range(0, len(frames), extractor.batch_size)]
    for batch in tqdm(batches, desc=f"features {video.sequence}", unit="batch", disable=not progress, leave=False):
        crops, masks, Ks = zip(*(crop_around_mask(video.image(j), video.mask(j), video.frames[j].K, size, extractor.config.crop_margin)
                                 for j in batch))
        feats = extractor(np.stack(crops), np.stack(masks))  # (B, D, g, g)
        grid = feats.shape[-1]
        for b, j in enumerate(batch):
            T = torch.tensor(video.frames[j].camera_from_world, dtype=torch.float32)
            K_grid = grid_intrinsics(torch.tensor(Ks[b], dtype=torch.float32), size, grid)
            visible, uv = visible_vertices(verts @ T[:3, :3].T + T[:3, 3], faces_t, K_grid, grid)
            idx = torch.nonzero(visible).squeeze(1)
            if idx.numel() == 0:
                continue
            sampled = sample_grid(feats[b], uv[idx])
            for k, v in enumerate(idx.tolist()):
                per_vertex[v].append((int(j), sampled[k]))
            crop = torch.from_numpy(np.ascontiguousarray(crops[b])).permute(2, 0, 1).float()  # (3, S, S), same cell convention
            rgb_sum[idx] += sample_grid(crop, uv[idx] * (crop.shape[-1] / grid)).double()
            seen[idx] += 1
    colors = torch.where(seen[:, None] > 0, rgb_sum / seen.clamp(min=1)[:, None], 128.0)
    return per_vertex, colors.round().clamp(0, 255).to(torch.uint8).numpy()


def keep_views(per_vertex: list[list[tuple[int, torch.Tensor]]], max_views: int, dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """At most ``max_views`` views per vertex, evenly spaced over its visible frames, packed.

    Returns features (V, M, D) float32 (zeros where not valid), valid (V, M) bool, view_ids (V, M) int32 (-1: none)."""
    features = np.zeros((len(per_vertex), max_views, dim), np.float32)
    valid = np.zeros((len(per_vertex), max_views), bool)
    view_ids = np.full((len(per_vertex), max_views), -1, np.int32)
    for v, views in enumerate(per_vertex):
        for m, p in enumerate(evenly_spaced(len(views), max_views)):
            view_ids[v, m], f = views[p]
            features[v, m] = f.numpy()
            valid[v, m] = True
    return features, valid, view_ids


def standardize_views(features: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Each channel of the valid views (V, M, D) to zero mean and unit variance over the video."""
    flat = features[valid]
    mean, std = flat.mean(0), flat.std(0) + 1e-6
    return np.where(valid[..., None], (features - mean) / std, 0.0)


def build_neural_mesh(video: Video, vertices: np.ndarray, faces: np.ndarray, extractor: FeatureExtractor,
                      config: NeuralMeshConfig = NeuralMeshConfig(), *, progress: bool = False) -> NeuralMesh:
    """Project ``video``'s frames' features onto its mesh (vertices (V, 3) world, faces (F, 3))."""
    if len(vertices) < 4:
        raise UnsPoseError(f"sequence {video.sequence}: mesh has {len(vertices)} vertices, expected at least 4")
    per_vertex, colors = gather_views(video, vertices, faces, extractor, video.evenly_spaced_frames(config.max_frames), progress=progress)
    features, valid, view_ids = keep_views(per_vertex, config.max_views_per_vertex, extractor.dim)
    if not valid.any():
        raise UnsPoseError(f"sequence {video.sequence}: no mesh vertex is visible in any frame (do the cameras match the mesh?)")
    if config.standardize:
        features = standardize_views(features, valid)
    if not np.isfinite(features).all():
        raise UnsPoseError(f"sequence {video.sequence}: non-finite (NaN) vertex features")
    return NeuralMesh(
        sequence=video.sequence,
        vertices=np.asarray(vertices, np.float64),
        faces=np.asarray(faces, np.int64),
        features=features.astype(np.float16),
        valid=valid,
        view_ids=view_ids,
        backbone=extractor.name,
        colors=colors,
    )
