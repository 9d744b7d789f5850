import numpy as np
import pytest
import torch
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from uns_pose.geometry.cameras import project_points
from uns_pose.geometry.transforms import (
    camera_up,
    diameter,
    grid_intrinsics,
    image_axes,
    look_at,
    octahedral_rotations,
    rigid_part,
    rotation_angle_deg,
    rotation_of,
    similarity_scale,
    to_screen,
    transform_points,
)

K = np.array([[120.0, 0, 64], [0, 110.0, 48], [0, 0, 1]])


def _similarity(rng, scale):
    T = np.eye(4)
    T[:3, :3] = scale * Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


def test_convention_look_at_centres_the_target_with_up_up_the_image():
    eye, target, up = np.array([3.0, -2.0, 1.5]), np.array([0.2, 0.1, -0.3]), np.array([0, 0, 1.0])
    T = look_at(eye, target, up)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    uv, depth = project_points(target[None], T, K)
    np.testing.assert_allclose(uv[0], K[:2, 2], atol=1e-9)  # the target lands on the principal point
    assert depth[0] == pytest.approx(np.linalg.norm(target - eye))
    above, _ = project_points((target + 0.1 * up)[None], T, K)
    assert above[0, 1] < K[1, 2]  # up in the world is up in the image (smaller v)
    np.testing.assert_allclose(np.linalg.inv(T)[:3, 3], eye, atol=1e-12)  # the camera sits at the eye


def test_look_at_roll_turns_the_image_and_parallel_up_falls_back():
    eye = np.array([0.0, -4.0, 0.0])
    R0, R1 = look_at(eye, np.zeros(3))[:3, :3], look_at(eye, np.zeros(3), roll=np.deg2rad(30))[:3, :3]
    assert rotation_angle_deg(R0, R1) == pytest.approx(30.0, abs=1e-6)
    np.testing.assert_allclose(R0[2], R1[2], atol=1e-12)  # the optical axis stays
    straight_down = look_at(np.array([0, 0, 5.0]), np.zeros(3))  # up parallel to the view: still a rotation
    np.testing.assert_allclose(straight_down[:3, :3] @ straight_down[:3, :3].T, np.eye(3), atol=1e-12)
    axes = image_axes(np.array([0, 1.0, 0]))
    np.testing.assert_allclose(axes, look_at(np.zeros(3), np.array([0, 1.0, 0]))[:3, :3], atol=1e-12)


def test_similarity_scale_rotation_and_rigid_part_over_a_batch():
    rng = np.random.default_rng(0)
    scales = np.array([0.5, 1.0, 3.0])
    T = np.stack([_similarity(rng, s) for s in scales])
    np.testing.assert_allclose(similarity_scale(T), scales, rtol=1e-12)
    R = rotation_of(T)
    np.testing.assert_allclose(R @ np.transpose(R, (0, 2, 1)), np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(rotation_of(T[:, :3, :3]), R)  # (..., 3, 3) works too
    pose = rigid_part(T[2])
    np.testing.assert_allclose(pose[:3, :3], R[2], atol=1e-12)
    np.testing.assert_allclose(pose[:3, 3], T[2, :3, 3])
    x = rng.normal(size=(5, 3))
    np.testing.assert_allclose(transform_points(T[2], x), (T[2] @ np.c_[x, np.ones(5)].T).T[:, :3], atol=1e-12)


def test_rotation_angle_matches_the_protocol_formula():
    rng = np.random.default_rng(1)
    A = Rotation.random(50, random_state=rng).as_matrix()
    B = Rotation.random(50, random_state=rng).as_matrix()
    naive = np.degrees(np.arccos(np.clip((np.einsum("nji,nji->n", A, B) - 1) / 2, -1, 1)))
    np.testing.assert_allclose(rotation_angle_deg(A, B), naive, atol=1e-6)
    np.testing.assert_allclose(rotation_angle_deg(A[:, None], A[None, :]).diagonal(), 0, atol=1e-6)  # broadcast
    flip = Rotation.from_rotvec([0, 0, np.pi]).as_matrix()
    assert rotation_angle_deg(np.eye(3), flip) == pytest.approx(180.0, abs=1e-4)


def test_octahedral_group_has_24_proper_axis_permutations_and_is_closed():
    G = octahedral_rotations()
    assert G.shape == (24, 3, 3)
    np.testing.assert_allclose(np.linalg.det(G), 1.0)
    assert set(np.unique(G)) <= {-1.0, 0.0, 1.0} and (np.abs(G).sum(1) == 1).all()
    keys = {g.astype(int).tobytes() for g in G}
    assert len(keys) == 24
    assert all((a @ b).astype(int).tobytes() in keys for a in G for b in G)


def test_camera_up_of_an_upright_orbit():
    cams = np.stack([look_at(4 * np.array([np.cos(a), np.sin(a), 0.5]), np.zeros(3)) for a in np.linspace(0, 6, 12)])
    up = camera_up(cams)
    assert np.linalg.norm(up) == pytest.approx(1.0)
    assert up[2] > 0.9  # the cameras look slightly down at the origin; their image-up averages to +z


def test_diameter_is_the_farthest_pair_for_small_and_large_sets():
    rng = np.random.default_rng(2)
    small = rng.normal(size=(300, 3))
    assert diameter(small) == pytest.approx(pdist(small).max())
    large = rng.normal(size=(5000, 3)) * [3.0, 1.0, 0.5]
    assert diameter(large) == pytest.approx(pdist(large).max())  # through the hull, same value
    assert diameter(small[:1]) == 0.0
    flat = np.c_[rng.normal(size=(3000, 2)), np.zeros(3000)]  # no 3D hull: falls back to all pairs
    assert diameter(flat) == pytest.approx(pdist(flat).max())


def test_to_screen_matches_the_numpy_projection_and_has_gradients():
    rng = np.random.default_rng(3)
    points = rng.normal(size=(20, 3)) + [0, 0, 5.0]
    uv, depth = project_points(points, np.eye(4), K)
    x = torch.tensor(points, requires_grad=True)
    screen = to_screen(x, torch.tensor(K))
    np.testing.assert_allclose(screen[:, :2].detach().numpy(), uv, atol=1e-9)
    np.testing.assert_allclose(screen[:, 2].detach().numpy(), depth)
    screen.sum().backward()
    assert torch.isfinite(x.grad).all()


def test_grid_intrinsics_maps_image_pixels_to_grid_cells():
    # A point at the image centre lands on the grid centre; the image's corner on the grid's corner.
    K_image = np.array([[200.0, 0, 112], [0, 200.0, 112], [0, 0, 1]])
    K_grid = grid_intrinsics(K_image, 224, 16)
    np.testing.assert_allclose(K_grid[:2, 2], [8, 8])
    np.testing.assert_allclose(K_grid[0, 0], 200 * 16 / 224)
    np.testing.assert_allclose(grid_intrinsics(torch.tensor(K_image, dtype=torch.float32), 224, 16).numpy(), K_grid, rtol=1e-6)
