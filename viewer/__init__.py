"""The uns-pose inspector: a viser app that is a thin client of :mod:`uns_pose` (no algorithm
code lives here). It is built on top of the alignment and pose stages."""
