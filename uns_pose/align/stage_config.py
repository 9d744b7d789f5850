"""The ``align`` stage's configuration: what ``align``, ``train`` and the viewer accept (one
dataclass, the CLI generated from it), apart from the stage so the modules it drives import it
without importing the stage."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import tyro

from uns_pose.align.config import AlignConfig
from uns_pose.align.repair import RepairConfig
from uns_pose.align.symmetry import SymmetryConfig
from uns_pose.features.backbone import FeatureConfig
from uns_pose.features.neural_mesh import NeuralMeshConfig
from uns_pose.reconstruct.prepare import PrepareConfig


@dataclass(frozen=True)
class AlignStageConfig(PrepareConfig):
    """Align every kept video of a category into one canonical frame."""

    features: tyro.conf.OmitArgPrefixes[FeatureConfig] = field(default_factory=FeatureConfig)
    neural: NeuralMeshConfig = field(default_factory=NeuralMeshConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    auto_variant: bool = True
    """Choose the loss variant: (alpha, tau) among a few candidates by cycle consistency, or uniform
    weights (tau = inf) with the offline descriptors, too weak for the cyclic weighting
    (docs/decisions.md). Off: --align.alpha/tau as given."""
    reference: str | None = None
    """Force this reference (default: automatic, or overrides.json)."""
    consensus: bool = True
    """Each video's transform is the consensus of its direct alignment and the paths through the
    other videos, then synchronised over every aligned pair (robust to a flipped pairwise
    alignment); off: the direct alignment only."""
    symmetry: SymmetryConfig = field(default_factory=SymmetryConfig)
    """How the category's ambiguity about up is read from the path disagreements."""
    repair: RepairConfig = field(default_factory=RepairConfig)
    """Which videos the failure score flags, and when another candidate replaces their transform."""
    pairs: Literal["auto", "all", "anchors"] = "auto"
    """Which pairs to align: ``all`` N (N - 1) / 2, ``anchors`` each video to ``--anchors`` anchor videos
    only (N K), ``auto`` all up to ``--all-pairs-up-to`` videos, anchors above."""
    anchors: int = 8
    """K, the number of anchors: the videos with the widest viewpoint coverage (filter rule c)."""
    anchor_rounds: int = 2
    """With anchors, 2: the videos most consistent through the first round's anchors join them
    (at most N K more pairs) before the transforms are synchronised; 1: the coverage anchors only."""
    all_pairs_up_to: int = 80
    """``auto`` aligns all pairs up to this many videos (80: 3160 pairs, minutes on a 2-core CPU), anchors above."""

    def prepare_config(self) -> PrepareConfig:
        return PrepareConfig(**{k: getattr(self, k) for k in PrepareConfig.__dataclass_fields__})
