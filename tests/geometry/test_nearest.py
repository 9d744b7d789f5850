import threading

import pytest
import roma
import torch

from uns_pose.geometry.nearest import nearest_by_cdist, nearest_reference_points, nearest_under_similarities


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


def test_the_one_way_kernel_equals_the_first_output_of_both_ways():
    R, t, s, source, reference, *_ = _problem(H=24, Vs=140, Vr=90, seed=3)
    assert torch.equal(nearest_reference_points(R, t, s, source, reference), nearest_under_similarities(R, t, s, source, reference)[0])
    assert nearest_reference_points(R[:0], t[:0], s[:0], source, reference).shape == (0, 140)
