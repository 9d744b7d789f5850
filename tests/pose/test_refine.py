"""Pose refinement: the CPU path's written-out gradient and Adam against autograd and torch.optim."""

import numpy as np
import pytest
import roma
import torch
import torch.nn.functional as F
import trimesh
from scipy.spatial.transform import Rotation

from uns_pose.geometry.rasterizer import _cull, _zbuffer_torch, visible_faces_array
from uns_pose.pose.refine import Adam, _AutogradObjective, _CpuObjective, refine_pose, rotvec_gradient
from uns_pose.pose.render_compare import render_features


def _scene(seed: int):
    """A squashed sphere with random unit features, a feature map rendered from a known pose plus
    noise, and that pose: what a refinement sees after template matching."""
    gen = torch.Generator().manual_seed(seed)
    m = trimesh.creation.icosphere(3)
    verts = torch.tensor(m.vertices, dtype=torch.float32) * torch.tensor([1.0, 0.6, 0.4])
    faces = torch.tensor(m.faces)
    vertex_f = F.normalize(torch.randn(len(verts), 16, generator=gen), dim=1)
    K = torch.tensor([[40.0, 0, 16], [0, 40.0, 16], [0, 0, 1]])
    R_true, t_true = roma.rotvec_to_rotmat(torch.tensor([0.3, -0.5, 0.2])), torch.tensor([0.05, -0.1, 4.0])
    rendered, _ = render_features(verts, faces, vertex_f, R_true, t_true, K, 32)
    F_map = F.normalize(rendered + 0.3 * torch.randn(rendered.shape, generator=gen), dim=0)
    similarity = torch.einsum("cij,vc->vij", F_map, vertex_f).contiguous()
    bg = torch.full((32, 32), 0.1)
    return verts, faces, similarity, vertex_f @ vertex_f.T, bg, R_true, t_true, K


def test_rotvec_gradient_matches_autograd_through_the_exponential_map():
    gen = torch.Generator().manual_seed(0)
    random = torch.randn(2, 3, generator=gen, dtype=torch.float64)
    omegas = [torch.zeros(3, dtype=torch.float64), torch.tensor([1e-9, 0, 0], dtype=torch.float64), random[0],
              2.5 * F.normalize(random[1], dim=0)]
    for omega in omegas:
        grad_E = torch.randn(3, 3, generator=gen, dtype=torch.float64)
        w = omega.clone().requires_grad_()
        (expected,) = torch.autograd.grad((roma.rotvec_to_rotmat(w) * grad_E).sum(), w)
        E = Rotation.from_rotvec(omega.numpy()).as_matrix()
        np.testing.assert_allclose(rotvec_gradient(omega.numpy(), E, grad_E.numpy()), expected.numpy(), atol=1e-7)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_cpu_objective_equals_autograd_through_the_fused_score(seed):
    verts, faces, similarity, gram, bg, R_true, t_true, K = _scene(seed)
    args = (verts, faces, similarity.flatten(1), gram, bg.flatten(), R_true, t_true, K, 32)
    cpu, auto = _CpuObjective(*args), _AutogradObjective(*args)
    gen = torch.Generator().manual_seed(seed)
    for params in [torch.zeros(6), 0.1 * torch.randn(6, generator=gen), 0.3 * torch.randn(6, generator=gen)]:
        g_cpu, c_cpu = cpu(params)
        g_auto, c_auto = auto(params)
        assert c_cpu and c_auto
        assert torch.allclose(g_cpu, g_auto, atol=2e-4, rtol=1e-3), (g_cpu, g_auto)
        assert cpu.final(params)[0] == pytest.approx(auto.final(params)[0], abs=1e-5)


def test_adam_takes_torch_optims_steps():
    gen = torch.Generator().manual_seed(0)
    ours, theirs = torch.zeros(6), torch.zeros(6, requires_grad=True)
    adam, optimizer = Adam(ours, 2e-2), torch.optim.Adam([theirs], lr=2e-2)
    for _ in range(20):
        grad = torch.randn(6, generator=gen)
        grad[3:] = 0
        adam.step(ours, grad)
        theirs.grad = grad.clone()
        optimizer.step()
    assert torch.equal(ours, theirs.detach())


def test_refinement_recovers_a_perturbed_pose_on_either_path():
    verts, faces, similarity, gram, bg, R_true, t_true, K = _scene(0)
    R0 = roma.rotvec_to_rotmat(torch.tensor([0.15, 0.1, -0.1])) @ R_true
    start = t_true * torch.tensor([1.0, 1.0, 1.1])
    scene = (verts, faces, similarity, gram, bg, R0, start, K)
    start_error = float(roma.rotmat_geodesic_distance(R0, R_true)) * 180 / np.pi
    # float32 on the CPU takes the written-out path; float64 the autograd one, with the same numbers
    for tensors in (scene, tuple(x if x is faces else x.double() for x in scene)):
        score, R, t = refine_pose(*tensors, steps=60, lr=2e-2, free_translation=True)
        error = float(roma.rotmat_geodesic_distance(R.double(), R_true.double())) * 180 / np.pi
        assert error < start_error / 3, (start_error, error)
        assert float((t.double() - t_true).norm()) < 0.5 * float((start - t_true).norm())


def test_visible_faces_array_picks_the_torch_winners():
    gen = torch.Generator().manual_seed(3)
    m = trimesh.creation.icosphere(3)
    for _ in range(5):
        R = roma.random_rotmat(generator=gen)
        cam = torch.tensor(m.vertices, dtype=torch.float32) @ R.T + torch.tensor([0.3, -0.2, 3.0])
        screen = torch.cat([(cam @ torch.tensor([[30.0, 0, 16], [0, 30.0, 16], [0, 0, 1]]).T)[:, :2] / cam[:, 2:], cam[:, 2:]], 1)
        faces = torch.tensor(m.faces)
        tri = screen[faces]
        expected = _zbuffer_torch(tri, _cull(tri, 32, 32, 1e-4), 32, 32, 1e-4, 4).numpy()  # visible_faces' torch path
        np.testing.assert_array_equal(visible_faces_array(screen.numpy(), faces.numpy(), (32, 32)), expected)
        assert (expected >= 0).any()
