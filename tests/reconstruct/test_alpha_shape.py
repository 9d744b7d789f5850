import numpy as np
import pytest
import trimesh

from uns_pose.errors import UnsPoseError
from uns_pose.reconstruct.alpha_shape import alpha_shape, compact, is_closed_manifold, particle_size, tetrahedralize
from uns_pose.reconstruct.mesh import decimate, reconstruct_mesh


def test_alpha_shape_of_a_sampled_box_is_a_closed_box():
    box = trimesh.creation.box(extents=[2, 1, 1])
    points = trimesh.sample.sample_surface(box, 4000, seed=0)[0]
    alpha = 10 * particle_size(points)
    vertices, faces = compact(points, alpha_shape(points, alpha)[0])
    assert is_closed_manifold(faces)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(2.0, rel=0.02)  # outward orientation gives a positive volume


def test_small_alpha_splits_and_the_largest_component_is_kept():
    rng = np.random.default_rng(0)
    big = trimesh.sample.sample_surface(trimesh.creation.icosphere(3, radius=1.0), 3000, seed=1)[0]
    small = trimesh.sample.sample_surface(trimesh.creation.icosphere(2, radius=0.2), 300, seed=2)[0] + [5, 0, 0]
    points = np.concatenate([big, small + rng.normal(0, 1e-3, small.shape)])
    faces, n_points = alpha_shape(points, 1.0)
    vertices, faces = compact(points, faces)
    assert vertices[:, 0].max() < 1.5 and n_points >= 2900  # the far blob is dropped
    # At a small alpha the sparse sphere falls apart into slivers and the dense blob is the largest
    # piece; reconstruct_mesh grows alpha until the component holds most points.
    _, n_small = alpha_shape(points, 0.5)
    assert n_small < 0.5 * len(points)


def test_reconstruct_mesh_meshes_the_object_not_a_dense_outlier_blob():
    big = trimesh.sample.sample_surface(trimesh.creation.icosphere(3, radius=1.0), 3000, seed=1)[0]
    small = trimesh.sample.sample_surface(trimesh.creation.icosphere(2, radius=0.2), 300, seed=2)[0] + [6, 0, 0]
    points = np.concatenate([big, small])
    K = np.array([[50.0, 0, 50], [0, 50.0, 50], [0, 0, 1]])
    cam = np.eye(4)
    cam[2, 3] = 20.0
    mesh = reconstruct_mesh(points, cam[None], K[None], [np.ones((100, 100))])
    assert mesh.watertight and len(mesh.faces) <= 500
    assert mesh.vertices[:, 0].max() < 1.5 and mesh.points_kept == len(points)


def test_manifold_checks():
    sphere = trimesh.creation.icosphere(2)
    assert is_closed_manifold(sphere.faces)
    assert not is_closed_manifold(sphere.faces[:-1])  # hole
    flipped = np.array(sphere.faces)
    flipped[0] = flipped[0, [0, 2, 1]]
    assert not is_closed_manifold(flipped)  # inconsistent orientation
    a, b = trimesh.creation.box(), trimesh.creation.box()
    b.apply_translation([1, 1, 1])  # touches a at one corner
    pinched = trimesh.util.concatenate([a, b])
    pinched.merge_vertices()
    assert pinched.is_watertight and not is_closed_manifold(pinched.faces)


def test_decimation_stays_closed_and_under_the_budget():
    sphere = trimesh.creation.icosphere(5)
    vertices, faces = decimate(np.asarray(sphere.vertices), np.asarray(sphere.faces), 500)
    assert len(faces) <= 500 and is_closed_manifold(faces)
    assert np.linalg.norm(vertices, axis=1) == pytest.approx(1.0, abs=0.05)


def test_degenerate_inputs():
    with pytest.raises(UnsPoseError, match="at least 4"):
        tetrahedralize(np.zeros((3, 3)))
    flat = np.c_[np.random.default_rng(0).normal(size=(50, 2)), np.zeros(50)]
    with pytest.raises(UnsPoseError, match="degenerate"):
        tetrahedralize(flat)
