"""Render-and-compare scores: rendering the template's features, the similarity shortcut, and the
fused refinement score against the torch ops it replaces."""

import pytest
import roma
import torch
import torch.nn.functional as F
import trimesh

from uns_pose.pose.render_compare import grid_scores, refinement_score, render_features, render_grid, rendered_similarity


def test_render_features_is_differentiable_and_scores_the_true_pose_best():
    m = trimesh.creation.box(extents=[1.0, 0.6, 0.4]).subdivide()
    verts = torch.tensor(m.vertices, dtype=torch.float32)
    faces = torch.tensor(m.faces)
    feats = F.normalize(torch.tensor(m.vertices, dtype=torch.float32) + 0.1, dim=1).repeat(1, 3)
    K = torch.tensor([[20.0, 0, 16], [0, 20.0, 16], [0, 0, 1]])
    R = torch.eye(3, requires_grad=True)
    t = torch.tensor([0.0, 0.0, 3.0], requires_grad=True)
    rendered, cover = render_features(verts, faces, feats, R, t, K, 32)
    assert rendered.shape == (9, 32, 32) and cover.any()
    rendered.sum().backward()
    assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0
    with torch.no_grad():
        target, _ = render_features(verts, faces, feats, torch.eye(3), torch.tensor([0.0, 0.0, 3.0]), K, 32)
        grid = render_grid(verts, faces, feats, torch.stack([torch.eye(3), torch.diag(torch.tensor([-1.0, -1.0, 1.0]))]),
                           torch.tensor([0.0, 0.0, 3.0]), K, 32)
        bg = F.normalize(-torch.ones(1, 9), dim=1)
        flat = target.flatten(1)
        scores = grid_scores(feats @ flat, (bg @ flat).amax(0), grid)
    assert scores[0] > scores[1]


def test_grid_scores_equal_the_dot_product_with_the_rendered_features():
    gen = torch.Generator().manual_seed(0)
    m = trimesh.creation.icosphere(2)
    verts = torch.tensor(m.vertices, dtype=torch.float32) * torch.tensor([1.0, 0.7, 0.5])
    faces = torch.tensor(m.faces)
    vertex_f = F.normalize(torch.randn(len(verts), 16, generator=gen), dim=1)
    F_flat = F.normalize(torch.randn(16, 24 * 24, generator=gen), dim=0)
    bg = torch.rand(24 * 24, generator=gen) * 0.5
    K = torch.tensor([[30.0, 0, 12], [0, 30.0, 12], [0, 0, 1]])
    t = torch.tensor([0.1, -0.1, 4.0])
    rotations = roma.random_rotmat(5, generator=gen)
    grid = render_grid(verts, faces, vertex_f, rotations, t, K, 24)
    expected = []
    for R in rotations:
        rendered, cover = render_features(verts, faces, vertex_f, R, t, K, 24)
        fg = (rendered.flatten(1) * F_flat).sum(0)
        expected.append(torch.where(cover.flatten(), torch.maximum(fg, bg), bg).mean())
        assert cover.any()
    assert torch.equal(grid.coverage, torch.stack([render_features(verts, faces, vertex_f, R, t, K, 24)[1].flatten() for R in rotations]))
    assert torch.allclose(grid_scores(vertex_f @ F_flat, bg, grid), torch.stack(expected), atol=1e-6)


def test_rendered_similarity_equals_rendering_the_features():
    m = trimesh.creation.icosphere(2)
    verts = torch.tensor(m.vertices, dtype=torch.float32)
    faces = torch.tensor(m.faces)
    vertex_f = torch.nn.functional.normalize(torch.randn(len(verts), 16), dim=1)
    F_map = torch.nn.functional.normalize(torch.randn(16, 24, 24), dim=0)
    K = torch.tensor([[30.0, 0, 12], [0, 30.0, 12], [0, 0, 1]])
    omega = torch.tensor([0.3, -0.2, 0.1], requires_grad=True)
    t = torch.tensor([0.1, 0.0, 4.0])
    rendered, cover = render_features(verts, faces, vertex_f, roma.rotvec_to_rotmat(omega), t, K, 24)
    expected = (rendered * F_map).sum(0).flatten()
    fg, fast_cover = rendered_similarity(verts, faces, vertex_f @ F_map.flatten(1), vertex_f @ vertex_f.T, roma.rotvec_to_rotmat(omega),
                                         t, K, 24)
    assert torch.equal(fast_cover, cover.flatten()) and cover.any()
    assert torch.allclose(fg, expected, atol=1e-5)
    g_fast = torch.autograd.grad(fg.sum(), omega)[0]
    g_ref = torch.autograd.grad(expected.sum(), omega)[0]
    assert torch.allclose(g_fast, g_ref, atol=1e-4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_fused_refinement_score_equals_the_torch_ops_with_its_gradient(seed):
    gen = torch.Generator().manual_seed(seed)
    m = trimesh.creation.icosphere(3)
    verts = torch.tensor(m.vertices, dtype=torch.float32) * torch.tensor([1.0, 0.6, 0.4])
    faces = torch.tensor(m.faces)
    vertex_f = F.normalize(torch.randn(len(verts), 16, generator=gen), dim=1)
    F_map = F.normalize(torch.randn(16, 32 * 32, generator=gen), dim=0)
    background = (torch.rand(32 * 32, generator=gen) - 0.5) * 0.4  # the clutter wins some covered pixels
    K = torch.tensor([[30.0, 0, 15], [0, 30.0, 17], [0, 0, 1]])
    omega = (torch.rand(3, generator=gen) - 0.5).requires_grad_()
    t = torch.tensor([0.2, -0.1, 3.0], requires_grad=True)

    similarity, gram = vertex_f @ F_map, vertex_f @ vertex_f.T
    fused, covered = refinement_score(verts, faces, similarity, gram, background, roma.rotvec_to_rotmat(omega), t, K, 32)
    fg, cover = rendered_similarity(verts, faces, similarity, gram, roma.rotvec_to_rotmat(omega), t, K, 32)
    reference = torch.where(cover, torch.maximum(fg, background), background).mean()
    assert covered and (cover & (fg < background)).any() and (cover & (fg > background)).any()
    assert torch.allclose(fused, reference, atol=1e-6)
    fused_grads = torch.autograd.grad(fused, [omega, t])
    for g_fused, g_reference in zip(fused_grads, torch.autograd.grad(reference, [omega, t])):
        assert torch.allclose(g_fused, g_reference, rtol=1e-3, atol=1e-6)
    assert all(g.abs().sum() > 0 for g in fused_grads)

def test_a_template_out_of_view_is_not_covered():
    m = trimesh.creation.icosphere(1)
    verts = torch.tensor(m.vertices, dtype=torch.float32) + torch.tensor([0.0, 0.0, 5.0])
    K = torch.tensor([[30.0, 0, 200.0], [0, 30.0, 200.0], [0, 0, 1]])  # principal point far outside the 16 x 16 map
    vertex_f = F.normalize(torch.randn(len(verts), 8), dim=1)
    background = torch.full((256,), 0.25)
    score, covered = refinement_score(verts, torch.tensor(m.faces), vertex_f @ torch.zeros(8, 256), vertex_f @ vertex_f.T, background,
                                      torch.eye(3), torch.zeros(3), K, 16)
    assert not covered and score.item() == pytest.approx(0.25)
