"""uns-pose: category-level 3D pose from object-centric videos without pose labels (Sommer et al., CVPR 2024).

One package per pipeline stage: ``data`` (videos, CO3D layout, filters), ``geometry`` (cameras,
transforms, crops, the rasterizer), ``reconstruct`` (coarse meshes, SfM), ``features`` (backbones,
neural meshes), ``align`` (pairwise and category alignment), ``pose`` (the single-image pose
model), ``eval`` (the only code that reads labels); ``layout`` names every output file and ``cli``
runs the stages."""
