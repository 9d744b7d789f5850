"""Configuration of the reconstruction stage (supplementary, "Mesh Reconstruction from Videos")."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ReconstructConfig:
    """Point-cloud cleaning, alpha shape and decimation."""

    max_points: int = 20_000
    """Random downsample of the SfM point cloud before cleaning."""
    min_visibility: float = 0.60
    """Keep a point if its mean mask value over all frames is at least this (outside a frame = 0)."""
    alpha_factor: float = 10.0
    """Alpha = this x the particle size (mean distance to the k-th nearest neighbour)."""
    particle_neighbour: int = 5
    """k of the particle size."""
    alpha_growth: float = 1.25
    """Alpha is multiplied by this until the shape is a single watertight, manifold component."""
    min_component_fraction: float = 0.5
    """The alpha shape's component must touch at least this share of the cleaned points (else a
    surviving cluster of outliers could be meshed instead of the object); alpha grows until it does."""
    max_alpha_steps: int = 40
    """Give up growing after this many steps (the convex hull is the limit)."""
    max_faces: int = 500
    """Quadric decimation target."""
    seed: int = 0
    """Seed of the random downsample."""
