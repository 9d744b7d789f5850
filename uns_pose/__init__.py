"""uns-pose: category-level 3D pose from object-centric videos without pose labels (Sommer et al., CVPR 2024).

One package per pipeline stage: ``data`` (videos, CO3D layout, filters), ``geometry`` (cameras,
transforms, crops, the rasterizer), ``reconstruct`` (coarse meshes, SfM), ``features`` (backbones,
neural meshes), ``align`` (pairwise and category alignment), ``pose`` (the single-image pose
model), ``eval`` (the only code that reads labels); ``layout`` names every output file and ``cli``
runs the stages."""

import os as _os

# OpenMP's threads sleep when they wait instead of spinning, set before torch loads libgomp. With
# spinning waits two jobs on a 2-core machine (the viewer's page beside its training, a benchmark
# beside a test run) collapsed: a pose training step took 1-6 s beside another against 0.24 s
# alone; with passive waits 0.52 s (each job about half the machine), for about 7 % more alone
# (benchmarks/speed.py --contention, docs/decisions.md). Results do not depend on it: only how
# threads wait.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
