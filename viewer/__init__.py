"""The uns-pose inspector: a viser app that is a thin client of :mod:`uns_pose` (no algorithm
code lives here). ``python -m viewer --category car``; ``viewer.state`` holds the state and the
actions, ``viewer.app`` builds the panels and draws."""
