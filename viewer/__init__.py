"""The uns-pose inspector: a viser app that is a thin client of :mod:`uns_pose` (no algorithm
code lives here). ``python -m viewer --category car``.

``viewer.state`` / ``viewer.pose_state`` hold the state and the actions (testable without a
browser), ``viewer.alignment_view`` / ``viewer.pose_view`` build the panels and draw,
``viewer.app`` puts them on one page with a single worker thread, ``viewer.export`` writes the
rerun recording, meshes and JSON, ``viewer.browser`` drives the page in headless Chromium."""
