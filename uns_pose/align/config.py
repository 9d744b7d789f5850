"""Configuration of the pairwise and category alignment (paper §3.2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class AlignConfig:
    """Pairwise alignment source -> reference."""

    alpha: float = 0.2
    """Weight of the appearance term: L = (1 - alpha) D*geo + alpha D*app."""
    tau: float = 0.01
    """Temperature of the cyclic weights w = softmax(-(d_i + d_j) / (2 tau (D_s + D_r))): small = few,
    cycle-consistent correspondences; ``inf`` = uniform weights (``inf`` on the command line and in
    JSON). The official code's tau = 100 is its sharpness 1 / tau (docs/conventions.md)."""
    vertex_distance: Literal["mean_min", "min_min"] = "mean_min"
    """Distance between two vertices' view-feature sets: ``mean_min`` (symmetric mean of nearest
    view distances, the official default) or ``min_min`` (the ablation)."""
    num_hypotheses: int = 1000
    """RANSAC hypotheses of ``sample_size`` appearance correspondences each."""
    sample_size: int = 4
    """Correspondences per hypothesis (Umeyama with scale)."""
    geometric_hypotheses: Literal["octahedral", "flips", "none"] = "octahedral"
    """Principal-axes seeds added to the RANSAC pool, ICP-polished: ``octahedral`` (all 24 axis
    permutations and flips: robust to axis-order changes and near-symmetric shapes), ``flips``
    (the 4 sign flips of matched axes) or ``none``."""
    refine: bool = False
    """Polish the best hypothesis by gradient steps on the similarity through the weighted loss."""
    refine_steps: int = 20
    refine_lr: float = 2e-2
    seed: int = 0
    """Seed of the RANSAC samples."""
