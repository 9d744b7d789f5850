import math

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from uns_pose.align import AlignConfig, PairSolver, align_pair
from uns_pose.align.distances import pair_terms, validity, vertex_feature_distances
from uns_pose.errors import UnsPoseError
from uns_pose.features.neural_mesh import NeuralMesh


def _mesh(name="a", seed=0, views=3, dim=8):
    rng = np.random.default_rng(seed)
    m = trimesh.creation.box(extents=[2.0, 1.0, 0.6]).subdivide().subdivide()
    V = len(m.vertices)
    base = rng.normal(size=(V, 1, dim))
    feats = base + 0.01 * rng.normal(size=(V, views, dim))
    return NeuralMesh(sequence=name, vertices=np.asarray(m.vertices, float), faces=np.asarray(m.faces), features=feats.astype(np.float16),
                      valid=np.ones((V, views), bool), view_ids=np.tile(np.arange(views, dtype=np.int32), (V, 1)), backbone="test")


def _transformed_copy(mesh, seed=1):
    rng = np.random.default_rng(seed)
    S = np.eye(4)
    S[:3, :3] = 1.7 * Rotation.random(random_state=seed).as_matrix()
    S[:3, 3] = rng.normal(size=3) * 3
    perm = rng.permutation(len(mesh.vertices))
    inv = np.argsort(perm)
    verts = (mesh.vertices @ S[:3, :3].T + S[:3, 3])[perm]
    return NeuralMesh(
        sequence="b",
        vertices=verts,
        faces=inv[mesh.faces],
        features=mesh.features[perm],
        valid=mesh.valid[perm],
        view_ids=mesh.view_ids[perm],
        backbone="test",
    ), S


def test_identical_meshes_have_zero_cyclic_distance():
    mesh = _mesh()
    terms = pair_terms(mesh, mesh)
    assert torch.equal(terms.psi_source, torch.arange(len(mesh.vertices)))
    assert torch.all(terms.cyclic_source == 0) and torch.all(terms.cyclic_reference == 0)


@pytest.mark.parametrize("refine", [False, True])
def test_rotated_scaled_permuted_copy_is_recovered(refine):
    mesh = _mesh()
    copy, reference_from_source = _transformed_copy(mesh)
    result = align_pair(mesh, copy, AlignConfig(num_hypotheses=50, refine=refine))
    np.testing.assert_allclose(result.reference_from_source, reference_from_source, atol=1e-4)
    assert result.loss < 1e-4
    assert result.correspondences.shape[1] == 2 and len(result.correspondence_weights) == len(result.correspondences)


def test_mean_min_and_min_min_by_hand():
    a = torch.tensor([[[0.0], [10.0]]])  # one vertex, two views: features 0 and 10
    b = torch.tensor([[[1.0], [2.0]]])
    valid = torch.ones(1, 2, dtype=torch.bool)
    assert vertex_feature_distances(a, valid, b, valid, "min_min").item() == pytest.approx(1.0)
    # a->b: mean(min(1, 2), min(9, 8)) = 4.5; b->a: mean(1, 2) = 1.5; mean-min = 3.
    assert vertex_feature_distances(a, valid, b, valid, "mean_min").item() == pytest.approx(3.0)
    unseen = torch.zeros(1, 2, dtype=torch.bool)
    assert math.isinf(vertex_feature_distances(a, unseen, b, valid).item())


def test_validity_and_uniform_limit():
    rho = validity(torch.tensor([0.1]), torch.tensor([0.3]), 0.5)
    assert rho.item() == pytest.approx(-(0.4) / (2 * 0.5 * 2))
    assert validity(torch.tensor([0.1]), torch.tensor([0.3]), float("inf")).item() == 0.0


def test_rescoring_for_alpha_and_tau_reuses_the_hypotheses():
    mesh = _mesh()
    copy, _ = _transformed_copy(mesh)
    solver = PairSolver(mesh, copy, AlignConfig(num_hypotheses=100))
    hyps = solver.hypotheses
    a, b = solver.solve(alpha=0.0), solver.solve(alpha=1.0, tau=float("inf"))
    assert solver.hypotheses is hyps and len(a.losses) == len(b.losses) == len(hyps.rotation)
    assert not np.allclose(a.losses, b.losses)


def test_bad_pairs():
    mesh = _mesh()
    tiny = NeuralMesh(
        sequence="tiny",
        vertices=mesh.vertices[:3],
        faces=np.zeros((0, 3), int),
        features=mesh.features[:3],
        valid=mesh.valid[:3],
        view_ids=mesh.view_ids[:3],
        backbone="test",
    )
    with pytest.raises(UnsPoseError, match="at least 4"):
        pair_terms(tiny, mesh)
    unseen = NeuralMesh(
        sequence="unseen",
        vertices=mesh.vertices,
        faces=mesh.faces,
        features=mesh.features,
        valid=np.zeros_like(mesh.valid),
        view_ids=mesh.view_ids,
        backbone="test",
    )
    with pytest.raises(UnsPoseError, match="no vertex was seen"):
        pair_terms(unseen, mesh)
    bad = mesh.features.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(UnsPoseError, match="NaN"):
        pair_terms(
            NeuralMesh(
                sequence="nan",
                vertices=mesh.vertices,
                faces=mesh.faces,
                features=bad,
                valid=mesh.valid,
                view_ids=mesh.view_ids,
                backbone="test",
            ),
            mesh,
        )


def _naive_feature_distances(fa, va, fb, vb, mode):
    out = torch.full((len(fa), len(fb)), float("inf"))
    for i in range(len(fa)):
        for j in range(len(fb)):
            A, B = fa[i][va[i]].float(), fb[j][vb[j]].float()
            if len(A) and len(B):
                d = torch.cdist(A, B)
                out[i, j] = d.min() if mode == "min_min" else 0.5 * (d.min(1).values.mean() + d.min(0).values.mean())
    return out


@pytest.mark.parametrize("mode", ["mean_min", "min_min"])
def test_feature_distances_ignore_views_without_features(mode):
    gen = torch.Generator().manual_seed(0)
    fa, fb = torch.randn(9, 5, 6, generator=gen), torch.randn(7, 4, 6, generator=gen)
    va, vb = torch.rand(9, 5, generator=gen) > 0.4, torch.rand(7, 4, generator=gen) > 0.4
    va[0], vb[1] = False, False  # vertices never seen
    got = vertex_feature_distances(fa, va, fb, vb, mode)
    want = _naive_feature_distances(fa, va, fb, vb, mode)
    assert torch.equal(torch.isinf(got), torch.isinf(want))
    assert torch.allclose(got[torch.isfinite(want)], want[torch.isfinite(want)], atol=1e-5)


@pytest.mark.parametrize("mode", ["mean_min", "min_min"])
def test_feature_distances_in_blocks_are_bit_for_bit_those_of_one_cdist(mode):
    gen = torch.Generator().manual_seed(1)
    fa, fb = torch.randn(40, 16, 8, generator=gen), torch.randn(300, 16, 8, generator=gen)  # 7 blocks of 6 a-vertices
    va, vb = torch.rand(40, 16, generator=gen) > 0.3, torch.rand(300, 16, generator=gen) > 0.3
    d = torch.cdist(torch.where(va[..., None], fa, 1e4).reshape(-1, 8),
                    torch.where(vb[..., None], fb, -1e4).transpose(0, 1).reshape(-1, 8)).view(40, 16, 16, 300)
    if mode == "min_min":
        want = d.amin(dim=(1, 2))
    else:
        mean_a = torch.where(va[:, :, None], d.amin(2), 0.0).sum(1) / va.sum(1).clamp(min=1)[:, None]
        mean_b = torch.where(vb.T[None], d.amin(1), 0.0).sum(1) / vb.sum(1).clamp(min=1)[None, :]
        want = 0.5 * (mean_a + mean_b)
    assert torch.equal(vertex_feature_distances(fa, va, fb, vb, mode), want)


@pytest.mark.parametrize("tau", [0.001, 0.01, 0.1, math.inf])
def test_factorised_rescore_equals_the_softmax_over_all_correspondences(tau):
    from uns_pose.align.ransac import correspondence_logits, score_hypotheses, weighted_loss

    # unrelated features: cyclic distances spread over the mesh, so tau = 0.001 takes the stabilised path
    solver = PairSolver(_mesh("a", seed=1), _mesh("b", seed=2), AlignConfig(num_hypotheses=64))
    terms, hyps = solver.terms, solver.hypotheses
    spread = torch.cat([terms.cyclic_source, terms.cyclic_reference])
    spread = spread[torch.isfinite(spread)]
    assert float(spread.max() - spread.min()) / (4 * 0.001) > 40
    for alpha in (0.0, 0.2, 1.0):
        logits = correspondence_logits(terms, hyps.nn_source, hyps.nn_reference, tau)
        want = weighted_loss(terms, logits, torch.cat([hyps.dist_source, hyps.dist_reference], 1),
                             torch.cat([hyps.app_source, hyps.app_reference], 1), alpha)
        assert torch.allclose(score_hypotheses(terms, hyps, alpha, tau), want, rtol=1e-5, atol=1e-7)
