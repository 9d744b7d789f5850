"""Coarse mesh from a noisy SfM point cloud: downsample -> mask-visibility cleaning -> alpha shape
(grown until one closed manifold) -> quadric decimation to <= max_faces."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import fast_simplification
import numpy as np

from uns_pose.errors import UnsPoseError
from uns_pose.reconstruct.alpha_shape import alpha_shape, compact, is_closed_manifold, particle_size, tetrahedralize
from uns_pose.reconstruct.clean import downsample, visibility_ratio
from uns_pose.reconstruct.config import ReconstructConfig


@dataclass(frozen=True)
class CoarseMesh:
    """A video's coarse mesh in its world frame, with what it took to make it.

    Attributes:
        vertices: (V, 3) world coordinates.
        faces: (F, 3) outward-oriented triangles, F <= max_faces.
        points_clean: (M, 3) the cleaned points the alpha shape was built from.
        points_in / points_sampled / points_kept: cloud size before downsampling, after it, after cleaning.
        alpha: the alpha (world units) that gave a closed manifold; alpha_steps: growth steps taken.
        watertight: closed, consistently oriented, manifold (checked, not assumed).
        timings: seconds per step.
    """

    vertices: np.ndarray
    faces: np.ndarray
    points_clean: np.ndarray
    points_in: int
    points_sampled: int
    points_kept: int
    alpha: float
    alpha_steps: int
    watertight: bool
    timings: dict = field(default_factory=dict)


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to at most ``max_faces`` that keeps the mesh a closed manifold.

    fast-simplification can pinch a vertex or leave a non-manifold edge; a few less aggressive
    settings and slightly different targets are tried, and the first closed manifold is returned.
    """
    if len(faces) <= max_faces:
        return vertices, faces
    fallback = None
    for target in (max_faces, int(max_faces * 0.9), int(max_faces * 0.8), int(max_faces * 0.6)):
        for agg in (7.0, 3.0, 1.0):
            v, f = fast_simplification.simplify(vertices, faces, target_count=target, agg=agg)
            v, f = compact(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64))
            tri = v[f]
            area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
            f = f[area > 0]
            if len(f) <= max_faces and is_closed_manifold(f):
                return compact(v, f)
            if len(f) <= max_faces and fallback is None:
                fallback = (v, f)
    if fallback is None:
        raise UnsPoseError(f"decimation could not reach {max_faces} faces from {len(faces)}")
    return fallback


def clean_points(points_world: np.ndarray, camera_from_world: np.ndarray, K: np.ndarray, masks: list[np.ndarray],
                 config: ReconstructConfig) -> tuple[np.ndarray, np.ndarray]:
    """Downsample and keep points with visibility ratio >= ``min_visibility``.

    Returns the (M, 3) downsampled points and a (M,) bool mask of the kept ones."""
    rng = np.random.default_rng(config.seed)
    sampled = points_world[downsample(points_world, config.max_points, rng)]
    ratio = visibility_ratio(sampled, camera_from_world, K, masks)
    return sampled, ratio >= config.min_visibility


def reconstruct_mesh(points_world: np.ndarray, camera_from_world: np.ndarray, K: np.ndarray, masks: list[np.ndarray],
                     config: ReconstructConfig = ReconstructConfig(), *, name: str = "video") -> CoarseMesh:
    """The whole reconstruction of one video.

    Args:
        points_world: (N, 3) SfM points, world units.
        camera_from_world: (F, 4, 4); K: (F, 3, 3); masks: F arrays (H, W) in [0, 1].
        name: used in error messages (the sequence name).
    """
    timings = {}
    t0 = time.perf_counter()
    finite = np.isfinite(points_world).all(1)
    sampled, keep = clean_points(points_world[finite], camera_from_world, K, masks, config)
    clean = sampled[keep]
    timings["clean"] = time.perf_counter() - t0
    if len(clean) < max(4, config.particle_neighbour + 1):
        raise UnsPoseError(
            f"sequence {name}: {len(clean)} of {len(sampled)} points left after cleaning (visibility >= "
            f"{config.min_visibility:.0%}); expected at least {max(4, config.particle_neighbour + 1)} — do the masks match the cameras?"
        )
    t0 = time.perf_counter()
    alpha = config.alpha_factor * particle_size(clean, config.particle_neighbour)
    tetrahedra = tetrahedralize(clean)
    steps = 0
    while True:
        faces, n_points = alpha_shape(clean, alpha, tetrahedra)
        if len(faces) and n_points >= config.min_component_fraction * len(clean) and is_closed_manifold(faces):
            break
        steps += 1
        if steps > config.max_alpha_steps:
            raise UnsPoseError(
                f"sequence {name}: no closed manifold alpha shape holding {config.min_component_fraction:.0%} of the points"
                f" up to alpha={alpha:.4g}"
            )
        alpha *= config.alpha_growth
    vertices, faces = compact(clean, faces)
    timings["alpha_shape"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    vertices, faces = decimate(vertices, faces, config.max_faces)
    timings["decimate"] = time.perf_counter() - t0
    return CoarseMesh(
        vertices=vertices,
        faces=faces,
        points_clean=clean,
        points_in=len(points_world),
        points_sampled=len(sampled),
        points_kept=int(keep.sum()),
        alpha=float(alpha),
        alpha_steps=steps,
        watertight=bool(is_closed_manifold(faces)),
        timings=timings,
    )
