"""The project's geometry, one module per topic (import names from them):

- ``cameras``: the PyTorch3D NDC <-> OpenCV conversion, projection, camera centres and axes, default intrinsics;
- ``transforms``: look-at cameras, similarities (scale, rotation, rigid part), points to screen,
  feature-grid intrinsics, camera up, diameter, rotation angles, the octahedral group;
- ``crop``: square crops around an object with the crop's intrinsics;
- ``rasterizer``: the one triangle rasterizer (pure torch, differentiable barycentrics).
"""

from uns_pose.geometry import cameras, crop, rasterizer, transforms

__all__ = ["cameras", "crop", "rasterizer", "transforms"]
