import threading

import pytest
import roma
import torch

from uns_pose.geometry.nearest import nearest_by_cdist, nearest_under_similarities, similarity_icp


def _problem(H=37, Vs=53, Vr=61, seed=0):
    gen = torch.Generator().manual_seed(seed)
    R = roma.rotvec_to_rotmat(torch.randn(H, 3, generator=gen))
    t = torch.randn(H, 3, generator=gen) * 0.3
    s = torch.rand(H, generator=gen) + 0.5
    source, reference = torch.randn(Vs, 3, generator=gen), torch.randn(Vr, 3, generator=gen)
    match_s, match_r = torch.randint(0, Vr, (Vs,), generator=gen), torch.randint(0, Vs, (Vr,), generator=gen)
    return R, t, s, source, reference, match_s, match_r


def test_kernel_equals_cdist_reference():
    args = _problem()
    got = nearest_under_similarities(*args)
    want = nearest_by_cdist(*args, chunk=8)
    for name, g, w in zip(("nn_source", "dist_source", "nn_reference", "dist_reference", "match_source", "match_reference"), got, want):
        assert g.shape == w.shape, name
        if g.dtype == torch.long:
            assert torch.equal(g, w), name  # random points: no ties
        else:
            assert torch.allclose(g, w, atol=1e-5), name


def test_distances_are_in_the_points_unit_under_scale():
    R, t, s, source, reference, *_ = _problem(H=1)
    nn_s, d_s, nn_r, d_r, *_ = nearest_under_similarities(R, t, s, source, reference)
    moved = s[0] * source @ R[0].T + t[0]
    assert torch.allclose(d_s[0], (moved - reference[nn_s[0]]).norm(dim=1), atol=1e-5)
    assert torch.allclose(d_r[0], (moved[nn_r[0]] - reference).norm(dim=1), atol=1e-5)
    assert torch.allclose(d_s[0], torch.cdist(moved, reference).min(1).values, atol=1e-5)


def test_no_hypotheses():
    R, t, s, source, reference, *_ = _problem()
    out = nearest_under_similarities(R[:0], t[:0], s[:0], source, reference)
    assert [tuple(o.shape) for o in out] == [(0, 53), (0, 53), (0, 61), (0, 61), (0, 53), (0, 61)]


@pytest.mark.parametrize("threads", [1, 2])
def test_threads_give_the_same_answer(threads):
    args = _problem(seed=3)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        got = nearest_under_similarities(*args)
    finally:
        torch.set_num_threads(before)
    for g, w in zip(got, nearest_under_similarities(*args)):
        assert torch.equal(g, w)


def test_calls_from_several_python_threads():
    """The viewer scores in a background thread while the page re-scores: both must finish and agree."""
    args = _problem(H=200, seed=4)
    want = nearest_under_similarities(*args)
    results, errors = [], []

    def work():
        try:
            for _ in range(5):
                results.append(nearest_under_similarities(*args))
        except Exception as error:  # surfaced below
            errors.append(error)

    workers = [threading.Thread(target=work) for _ in range(3)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert not errors and len(results) == 15
    assert all(torch.equal(r[0], want[0]) and torch.equal(r[2], want[2]) for r in results)


def _icp_by_roma(R, t, s, source, reference, steps):
    """The definition the kernel must follow: nearest reference points, then roma's Umeyama."""
    for _ in range(steps):
        match = nearest_under_similarities(R, t, s, source, reference)[0]
        R, t, s = roma.rigid_points_registration(source.expand(len(R), -1, -1), reference[match], compute_scaling=True)
    return R, t, s


def test_icp_kernel_follows_nearest_points_and_umeyama():
    gen = torch.Generator().manual_seed(5)
    source = torch.randn(120, 3, generator=gen) * torch.tensor([1.0, 0.6, 0.3])
    R_true = roma.rotvec_to_rotmat(torch.tensor([0.3, -0.2, 0.5]))
    reference = 1.7 * source[:100] @ R_true.T + torch.tensor([0.2, -0.1, 0.4])  # a part: not a trivial 1-1 match
    starts = roma.rotvec_to_rotmat(torch.randn(6, 3, generator=gen) * 0.15) @ R_true
    t0, s0 = torch.zeros(6, 3), torch.full((6,), 1.2)
    for steps in (1, 3, 12):
        got = similarity_icp(starts, t0, s0, source, reference, steps)
        want = _icp_by_roma(starts, t0, s0, source, reference, steps)
        for g, w in zip(got, want):
            assert g.dtype == torch.float32 and g.shape == w.shape
            assert torch.allclose(g, w, atol=2e-4), (steps, (g - w).abs().max())


def test_icp_recovers_a_similarity_and_keeps_starts_without_steps():
    R, t, s, source, _, *_ = _problem(H=4, Vs=200, seed=6)
    reference = 0.8 * source @ R[0].T + t[0]
    start = roma.rotvec_to_rotmat(torch.tensor([[0.2, 0.0, 0.1]])) @ R[:1]
    R1, t1, s1 = similarity_icp(start, t[:1] + 0.05, s[:1] * 0 + 1.0, source, reference, 30)
    assert roma.rotmat_geodesic_distance(R1[0], R[0]) < 1e-3 and abs(float(s1[0]) - 0.8) < 1e-3
    assert torch.allclose(t1[0], t[0], atol=1e-3)
    kept = similarity_icp(R, t, s, source, reference, 0)
    assert all(torch.equal(a, b) for a, b in zip(kept, (R, t, s)))
