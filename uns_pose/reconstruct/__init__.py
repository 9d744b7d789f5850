"""Point-cloud cleaning, alpha shapes, decimation and structure from motion."""

from uns_pose.reconstruct.config import ReconstructConfig
from uns_pose.reconstruct.mesh import CoarseMesh, reconstruct_mesh

__all__ = ["CoarseMesh", "ReconstructConfig", "reconstruct_mesh"]
