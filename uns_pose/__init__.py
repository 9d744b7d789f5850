"""uns-pose: category-level 3D pose from object-centric videos without pose labels (Sommer et al., CVPR 2024).

One package per pipeline stage: ``data`` (videos, CO3D layout, filters), ``geometry`` (cameras,
transforms, crops, the rasterizer), ``reconstruct`` (coarse meshes, SfM), ``features`` (backbones,
neural meshes), ``align`` (pairwise and category alignment), ``pose`` (the single-image pose
model), ``eval`` (the only code that reads labels); ``layout`` names every output file and ``cli``
runs the stages."""

import os as _os

# OpenMP's threads sleep when they wait instead of spinning, before torch loads libgomp. With the
# default spin, two jobs on a 2-core machine (the viewer's page and its training, a benchmark beside
# a test run) collapsed: a pose training step took 5.9 s beside another against 0.27 s alone; with
# passive waits 0.46-0.50 s (each job about half the machine), and alone the same 0.26-0.28 s
# (benchmarks/speed.py --contention). Results do not depend on it: only how threads wait.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
