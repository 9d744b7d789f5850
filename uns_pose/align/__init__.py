"""Unsupervised alignment of neural meshes (paper §3.2) and of whole categories."""

from uns_pose.align.config import AlignConfig
from uns_pose.align.ransac import PairAlignment, PairSolver, align_pair

__all__ = ["AlignConfig", "PairAlignment", "PairSolver", "align_pair"]
