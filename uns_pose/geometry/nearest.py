"""Exact nearest neighbours between two small point sets under many similarities at once — the
inner loop of hypothesis scoring (``align.ransac``).

For H hypotheses and Vs x Vr points the work is H Vs Vr distances (1024 x 240 x 250 = 61 M for a
500-face pair). ``torch.cdist`` + ``min`` materialises that matrix (245 MB in float32) and spends
its time writing and re-reading it; the numba kernel here keeps one row of distances in cache and
takes both minima in the same pass (3.5-3.9x faster on one core: car 86 vs 302 ms, mug 52 vs
189 ms, ``benchmarks/alignment.py``). Ties go to the lowest index, as ``torch.min`` does.
"""

from __future__ import annotations

import threading

import numpy as np
import torch

# numba's default ("workqueue") threading layer must not be entered from two Python threads at
# once; the viewer scores in the background while the page re-scores, so launches are serialised.
_LAUNCH = threading.Lock()
_KERNEL = None


def _moved_point(M, h, source, i):  # pragma: no cover - compiled
    """s R x + t of source point i under similarity h (M: (H, 3, 4)); compiled by :func:`_compiled`."""
    p0, p1, p2 = source[i, 0], source[i, 1], source[i, 2]
    return (M[h, 0, 0] * p0 + M[h, 0, 1] * p1 + M[h, 0, 2] * p2 + M[h, 0, 3],
            M[h, 1, 0] * p0 + M[h, 1, 1] * p1 + M[h, 1, 2] * p2 + M[h, 1, 3],
            M[h, 2, 0] * p0 + M[h, 2, 1] * p1 + M[h, 2, 2] * p2 + M[h, 2, 3])


def _nearest_of(x0, x1, x2, r0, r1, r2, d):  # pragma: no cover - compiled
    """(index, squared distance) of the reference point nearest to x (the lowest index among ties);
    d (Vr,) receives every squared distance, for the caller's other direction. Compiled by :func:`_compiled`."""
    for j in range(r0.shape[0]):  # vectorised: no branch
        e0, e1, e2 = x0 - r0[j], x1 - r1[j], x2 - r2[j]
        d[j] = e0 * e0 + e1 * e1 + e2 * e2
    best, arg = np.inf, 0
    for j in range(r0.shape[0]):
        if d[j] < best:
            best, arg = d[j], j
    return arg, best


def _compiled():
    """The numba kernels (both ways with matches; one way), compiled on first use (about 2 s, then cached on disk beside this file)."""
    global _KERNEL
    if _KERNEL is None:
        from numba import njit, prange

        # The shared steps are module globals, not closures: numba caches a kernel that calls
        # global functions, but recompiles one that calls closure variables (4 s in every process).
        global moved_point, nearest_of
        moved_point = njit(inline="always", fastmath=True, cache=True)(_moved_point)
        nearest_of = njit(inline="always", fastmath=True, cache=True)(_nearest_of)

        @njit(parallel=True, fastmath=True, cache=True)
        def nearest_both(M, source, r0, r1, r2, match_source, match_reference):  # pragma: no cover - compiled
            H, Vs, Vr = M.shape[0], source.shape[0], r0.shape[0]
            nn_s = np.empty((H, Vs), np.int64)
            d_s = np.empty((H, Vs), np.float32)
            nn_r = np.empty((H, Vr), np.int64)
            d_r = np.empty((H, Vr), np.float32)
            m_s = np.empty((H, Vs), np.float32)
            m_r = np.empty((H, Vr), np.float32)
            for h in prange(H):
                best_r = np.full(Vr, np.inf, np.float32)
                arg_r = np.zeros(Vr, np.int64)
                d = np.empty(Vr, np.float32)
                moved = np.empty((Vs, 3), np.float32)
                for i in range(Vs):
                    x0, x1, x2 = moved_point(M, h, source, i)
                    moved[i, 0], moved[i, 1], moved[i, 2] = x0, x1, x2
                    k = match_source[i]
                    m_s[h, i] = np.sqrt((x0 - r0[k]) ** 2 + (x1 - r1[k]) ** 2 + (x2 - r2[k]) ** 2)
                    arg, best = nearest_of(x0, x1, x2, r0, r1, r2, d)
                    nn_s[h, i], d_s[h, i] = arg, np.sqrt(best)
                    for j in range(Vr):
                        if d[j] < best_r[j]:
                            best_r[j], arg_r[j] = d[j], i
                for j in range(Vr):
                    nn_r[h, j], d_r[h, j] = arg_r[j], np.sqrt(best_r[j])
                    k = match_reference[j]
                    m_r[h, j] = np.sqrt((moved[k, 0] - r0[j]) ** 2 + (moved[k, 1] - r1[j]) ** 2 + (moved[k, 2] - r2[j]) ** 2)
            return nn_s, d_s, nn_r, d_r, m_s, m_r

        @njit(parallel=True, fastmath=True, cache=True)
        def nearest_one_way(M, source, r0, r1, r2):  # pragma: no cover - compiled
            H, Vs, Vr = M.shape[0], source.shape[0], r0.shape[0]
            nn_s = np.empty((H, Vs), np.int64)
            for h in prange(H):
                d = np.empty(Vr, np.float32)
                for i in range(Vs):
                    x0, x1, x2 = moved_point(M, h, source, i)
                    nn_s[h, i] = nearest_of(x0, x1, x2, r0, r1, r2, d)[0]
            return nn_s

        _KERNEL = nearest_both, nearest_one_way
    return _KERNEL


def _launch(kernel, *arrays):
    """Run a numba kernel on as many threads as torch may use (1 inside a Ray task of one CPU),
    never more than numba has, one launch at a time."""
    from numba import get_num_threads, set_num_threads

    with _LAUNCH:
        previous = get_num_threads()
        set_num_threads(max(1, min(torch.get_num_threads(), previous)))
        try:
            return kernel(*arrays)
        finally:
            set_num_threads(previous)


def _similarities(rotation: torch.Tensor, translation: torch.Tensor, scale: torch.Tensor) -> np.ndarray:
    """(H, 3, 4) float32 [s R | t]."""
    return torch.cat([scale[:, None, None] * rotation, translation[:, :, None]], 2).to(torch.float32).contiguous().numpy()


def _columns(points: torch.Tensor) -> list[np.ndarray]:
    """(V, 3) -> three contiguous float32 (V,) columns (the kernels' inner loop runs along them)."""
    p = points.to(torch.float32).numpy()
    return [np.ascontiguousarray(p[:, k]) for k in range(3)]


def nearest_reference_points(rotation: torch.Tensor, translation: torch.Tensor, scale: torch.Tensor, source: torch.Tensor,
                             reference: torch.Tensor) -> torch.Tensor:
    """(H, Vs) int64: the nearest reference point of each ``s R source + t`` — the first output of
    :func:`nearest_under_similarities` alone (what ICP needs; about half its work)."""
    if rotation.device.type != "cpu" or len(rotation) == 0:
        return nearest_under_similarities(rotation, translation, scale, source, reference)[0]
    out = _launch(_compiled()[1], _similarities(rotation, translation, scale), source.to(torch.float32).contiguous().numpy(),
                  *_columns(reference))
    return torch.from_numpy(out)


def nearest_under_similarities(
    rotation: torch.Tensor, translation: torch.Tensor, scale: torch.Tensor, source: torch.Tensor, reference: torch.Tensor,
    match_source: torch.Tensor | None = None, match_reference: torch.Tensor | None = None,
) -> tuple[torch.Tensor, ...]:
    """Nearest neighbours between ``s R source + t`` and ``reference`` for every hypothesis, and
    the distances of given matches.

    Args:
        rotation (H, 3, 3), translation (H, 3), scale (H,): the similarities x -> s R x + t.
        source (Vs, 3), reference (Vr, 3): the points (any length unit; distances come out in it).
        match_source (Vs,), match_reference (Vr,): int64 indices into reference / source (e.g.
            appearance matches; default: 0).
    Returns:
        nn_source (H, Vs) int64: the nearest reference point of each moved source point;
        dist_source (H, Vs) float32: its distance;
        nn_reference (H, Vr) int64: the nearest moved source point of each reference point;
        dist_reference (H, Vr) float32: its distance;
        match_dist_source (H, Vs): |s R source_i + t - reference[match_source[i]]|;
        match_dist_reference (H, Vr): |s R source[match_reference[j]] + t - reference_j|.
    """
    H, Vs, Vr = len(rotation), len(source), len(reference)
    match_source = torch.zeros(Vs, dtype=torch.long) if match_source is None else match_source.long()
    match_reference = torch.zeros(Vr, dtype=torch.long) if match_reference is None else match_reference.long()
    if H == 0:
        return tuple(torch.zeros(0, n, dtype=dtype) for n, dtype in ((Vs, torch.long), (Vs, torch.float32), (Vr, torch.long),
                                                                       (Vr, torch.float32), (Vs, torch.float32), (Vr, torch.float32)))
    if rotation.device.type != "cpu":
        return nearest_by_cdist(rotation, translation, scale, source, reference, match_source, match_reference)
    out = _launch(_compiled()[0], _similarities(rotation, translation, scale), source.to(torch.float32).contiguous().numpy(),
                  *_columns(reference), match_source.contiguous().numpy(), match_reference.contiguous().numpy())
    return tuple(torch.from_numpy(a) for a in out)


def nearest_by_cdist(
    rotation: torch.Tensor, translation: torch.Tensor, scale: torch.Tensor, source: torch.Tensor, reference: torch.Tensor,
    match_source: torch.Tensor, match_reference: torch.Tensor, chunk: int = 64,
) -> tuple[torch.Tensor, ...]:
    """:func:`nearest_under_similarities` by ``torch.cdist`` on any device (GPUs, where the
    distance matrix is cheap), ``chunk`` hypotheses at a time; the same shapes in and out."""
    parts = []
    for k in range(0, len(rotation), chunk):
        sl = slice(k, k + chunk)
        moved = scale[sl, None, None] * torch.einsum("hij,pj->hpi", rotation[sl], source) + translation[sl, None, :]
        d = torch.cdist(moved, reference.expand(moved.shape[0], -1, -1))  # (h, Vs, Vr)
        d_s, nn_s = d.min(2)
        d_r, nn_r = d.min(1)
        m_s = (moved - reference[match_source][None]).norm(dim=-1)
        m_r = (moved[:, match_reference] - reference[None]).norm(dim=-1)
        parts.append((nn_s, d_s, nn_r, d_r, m_s, m_r))
    return tuple(torch.cat(p) for p in zip(*parts))
