"""The pose template: the reference mesh, subdivided so that the pose model has vertices everywhere."""

import numpy as np
import pytest
import trimesh

from uns_pose.geometry.transforms import diameter
from uns_pose.pose.template import subdivide
from uns_pose.reconstruct.alpha_shape import is_closed_manifold


def _long_thin_box() -> trimesh.Trimesh:
    """12 faces whose longest edges are most of the diameter, like a decimated alignment mesh."""
    return trimesh.creation.box(extents=(2.0, 0.3, 0.2))


def test_subdivision_bounds_every_edge_and_keeps_the_surface():
    mesh = _long_thin_box()
    max_edge = 0.06 * diameter(mesh.vertices)
    v, f = subdivide(np.asarray(mesh.vertices), np.asarray(mesh.faces), max_edge)
    edges = np.linalg.norm(v[f] - v[np.roll(f, 1, axis=1)], axis=-1)
    assert edges.max() <= max_edge + 1e-9
    assert len(v) > 10 * len(mesh.vertices)
    # every new vertex lies on the box's surface, and the old ones are kept
    half = np.array([1.0, 0.15, 0.1])
    assert np.abs(np.abs(v / half).max(1) - 1).max() < 1e-9
    assert {tuple(p) for p in np.round(mesh.vertices, 9)} <= {tuple(p) for p in np.round(v, 9)}
    assert is_closed_manifold(f)
    assert trimesh.Trimesh(v, f, process=False).volume == pytest.approx(mesh.volume)


def test_a_mesh_finer_than_asked_is_left_alone_and_a_bad_edge_is_refused():
    mesh = _long_thin_box()
    v, f = subdivide(np.asarray(mesh.vertices), np.asarray(mesh.faces), 10.0)
    assert np.array_equal(v, mesh.vertices) and np.array_equal(f, mesh.faces)
    with pytest.raises(ValueError, match="max_edge"):
        subdivide(np.asarray(mesh.vertices), np.asarray(mesh.faces), 0.0)
