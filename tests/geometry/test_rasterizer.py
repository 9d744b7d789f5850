import math

import numpy as np
import pytest
import torch
import trimesh

from uns_pose.geometry.rasterizer import interpolate, rasterize


def _sphere_screen(radius=1.0, distance=3.0, f=40.0, size=64, subdivisions=3, dtype=torch.float64):
    m = trimesh.creation.icosphere(subdivisions, radius=radius)
    v = torch.tensor(m.vertices, dtype=dtype) + torch.tensor([0, 0, distance], dtype=dtype)
    uv = f * v[:, :2] / v[:, 2:] + size / 2
    return torch.cat([uv, v[:, 2:]], 1), torch.tensor(m.faces)


def test_single_triangle_coverage_and_depth():
    verts = torch.tensor([[2.0, 2.0, 5.0], [12.0, 2.0, 5.0], [2.0, 12.0, 5.0]])
    frags = rasterize(verts, torch.tensor([[0, 1, 2]]), (16, 16))
    # Pixel (i, j) is sampled at (j + .5, i + .5): inside iff x >= 2, y >= 2, x + y <= 14.
    i, j = torch.meshgrid(torch.arange(16), torch.arange(16), indexing="ij")
    x, y = j + 0.5, i + 0.5
    expected = (x >= 2) & (y >= 2) & (x + y <= 14)
    assert torch.equal(frags.mask, expected)
    assert torch.allclose(frags.depth[expected], torch.tensor(5.0))
    assert torch.allclose(frags.bary[expected].sum(-1), torch.tensor(1.0))
    assert torch.isinf(frags.depth[~expected]).all()


def test_zbuffer_keeps_the_nearest_face():
    near = [[0.0, 0.0, 2.0], [16.0, 0.0, 2.0], [0.0, 16.0, 2.0]]
    far = [[0.0, 0.0, 4.0], [16.0, 0.0, 4.0], [0.0, 16.0, 4.0]]
    for order in ([far, near], [near, far]):
        verts = torch.tensor(order[0] + order[1])
        frags = rasterize(verts, torch.tensor([[0, 1, 2], [3, 4, 5]]), (8, 8))
        near_id = 0 if order[0] is near else 1
        assert (frags.face_index[frags.mask] == near_id).all()
        assert torch.allclose(frags.depth[frags.mask], torch.tensor(2.0))


def test_sphere_area_matches_analytic_projection():
    screen, faces = _sphere_screen(size=128, f=80.0, subdivisions=4)
    frags = rasterize(screen, faces, (128, 128))
    # A sphere of radius r at distance d projects to a disc of radius f * r / sqrt(d^2 - r^2).
    expected = math.pi * (80.0 / math.sqrt(8.0)) ** 2 / 128**2
    assert frags.mask.double().mean().item() == pytest.approx(expected, rel=0.02)
    # Visible depth at the centre pixel: the sphere's front point, d - r = 2.
    assert frags.depth[64, 64].item() == pytest.approx(2.0, abs=0.01)


@pytest.mark.parametrize("tile", [1, 8, 16, 64])
def test_every_tile_size_gives_the_same_image(tile):
    screen, faces = _sphere_screen()
    ref = rasterize(screen, faces, (64, 64), tile=4)
    other = rasterize(screen, faces, (64, 64), tile=tile)
    assert torch.equal(ref.face_index, other.face_index)
    assert torch.allclose(ref.bary, other.bary)


def test_interpolate_positions_lie_on_the_sphere():
    m = trimesh.creation.icosphere(3)
    v = torch.tensor(m.vertices, dtype=torch.float64)
    cam = v + torch.tensor([0, 0, 3.0], dtype=torch.float64)
    screen = torch.cat([40 * cam[:, :2] / cam[:, 2:] + 32, cam[:, 2:]], 1)
    frags = rasterize(screen, torch.tensor(m.faces), (64, 64))
    pos = interpolate(frags, torch.tensor(m.faces), v)
    r = pos[frags.mask].norm(dim=-1)
    assert ((r > 0.98) & (r <= 1.0 + 1e-9)).all()  # flat facets lie just inside the unit sphere


def test_gradcheck_depth_and_bary():
    screen, faces = _sphere_screen(size=12, f=8.0, subdivisions=1)
    screen = screen.clone().requires_grad_(True)
    weights = torch.randn(12, 12, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))

    def fn(s):
        frags = rasterize(s, faces, (12, 12))
        return (frags.bary * weights).sum() + frags.depth[frags.mask].sum()

    assert torch.autograd.gradcheck(fn, (screen,), eps=1e-6, atol=1e-5)


def test_faces_behind_the_camera_and_bad_shapes():
    verts = torch.tensor([[0.0, 0.0, -1.0], [10.0, 0.0, -1.0], [0.0, 10.0, -1.0]])
    assert not rasterize(verts, torch.tensor([[0, 1, 2]]), (8, 8)).mask.any()
    with pytest.raises(ValueError, match="vertices_screen"):
        rasterize(torch.zeros(3, 2), torch.tensor([[0, 1, 2]]), (8, 8))
    with pytest.raises(ValueError, match="faces"):
        rasterize(torch.zeros(3, 3), torch.tensor([0, 1, 2]), (8, 8))


def test_empty_mesh_gives_background():
    frags = rasterize(torch.zeros(0, 3), torch.zeros(0, 3, dtype=torch.long), (4, 5))
    assert frags.face_index.shape == (4, 5) and not frags.mask.any()
    assert np.isinf(frags.depth.numpy()).all()


def test_the_cpu_kernel_picks_the_winner_the_torch_ops_pick_at_every_pixel():
    from scipy.spatial.transform import Rotation

    from uns_pose.geometry.rasterizer import _cull, _zbuffer_kernel, _zbuffer_torch

    rng = np.random.default_rng(0)
    differ = pixels = 0
    for trial in range(40):
        height, width = [(32, 32), (48, 64), (17, 29), (96, 96)][trial % 4]
        mesh = trimesh.creation.icosphere(subdivisions=1 + trial % 3)
        rotation = torch.tensor(Rotation.random(random_state=trial).as_matrix(), dtype=torch.float32)
        cam = torch.tensor(mesh.vertices, dtype=torch.float32) @ rotation.T
        cam = cam + torch.tensor([rng.normal() * 0.3, rng.normal() * 0.3, 2.0 + 2.0 * rng.random()], dtype=torch.float32)
        focal = width * (0.5 + rng.random())
        screen = torch.stack([cam[:, 0] / cam[:, 2] * focal + width / 2, cam[:, 1] / cam[:, 2] * focal + height / 2, cam[:, 2]], 1)
        tri = screen[torch.tensor(mesh.faces)]
        ids = _cull(tri, height, width, 1e-4)
        for tile in (4, 8):
            want = _zbuffer_torch(tri, ids, height, width, 1e-4, tile)
            got = torch.from_numpy(_zbuffer_kernel()(tri[..., :2].contiguous().numpy(), tri[..., 2].contiguous().numpy(),
                                                     ids.numpy(), height, width, 1e-4))
            differ += int((got != want).sum())
            pixels += want.numel()
    assert pixels > 100_000 and differ == 0
    assert (want >= 0).any()  # the spheres were in view


def test_the_cpu_kernel_keeps_faces_whose_corners_sit_on_pixel_centres():
    """The kernel tests each face's own pixel box, the torch ops whole tiles: a pixel centre on a
    face's edge or corner, just past its box by rounding, must be tested by both."""
    from uns_pose.geometry.rasterizer import _cull, _zbuffer_kernel, _zbuffer_torch

    # A fan of thin triangles whose corners are pixel centres, nudged by one float32 step either way.
    rng = np.random.default_rng(1)
    corners = rng.integers(0, 20, (300, 3, 2)).astype(np.float32) + np.float32(0.5)
    corners += rng.choice([-1, 0, 1], corners.shape) * np.spacing(corners)
    tri = torch.from_numpy(np.concatenate([corners, rng.uniform(1, 2, (300, 3, 1)).astype(np.float32)], -1))
    ids = _cull(tri, 20, 20, 1e-4)
    want = _zbuffer_torch(tri, ids, 20, 20, 1e-4, 4)
    xy, z = tri[..., :2].contiguous().numpy(), tri[..., 2].contiguous().numpy()
    got = torch.from_numpy(_zbuffer_kernel()(xy, z, ids.numpy(), 20, 20, 1e-4))
    assert len(ids) > 250 and (want >= 0).sum() > 200
    assert torch.equal(got, want)
