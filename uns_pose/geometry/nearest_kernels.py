"""Numba kernels of :mod:`uns_pose.geometry.nearest`, imported on first use (module-level
functions, so that numba's disk cache holds them across processes).

Both nearest-neighbour directions are *sweeps*: one query point against every point of the other
set, updating a running (squared distance, index) minimum per point of that set elementwise. An
argmin along the inner loop does not vectorise (the compiler keeps it scalar), and an in-place
conditional update compiles to masked stores, which this CPU (AMD EPYC, AVX2) executes slowly;
reading one buffer and writing the other, swapped each query, makes both a plain select
(18 against 45 ms for 1024 hypotheses x 240 x 250 points, one thread). The distances are the
same expressions as before, so the outputs are bit for bit the same.
"""

import numpy as np
from numba import njit, prange


@njit(inline="always", fastmath=True, cache=True)
def _sweep(p0, p1, p2, q0, q1, q2, best_in, arg_in, best_out, arg_out, index):  # pragma: no cover - compiled
    """For every point k of q: best_out[k] = min(best_in[k], |p - q_k|^2), arg_out[k] = index
    where p is strictly closer, else arg_in[k] (so ties keep the earliest query)."""
    for k in range(q0.shape[0]):
        e0, e1, e2 = p0 - q0[k], p1 - q1[k], p2 - q2[k]
        d = e0 * e0 + e1 * e1 + e2 * e2
        b = best_in[k]
        a = arg_in[k]
        closer = d < b
        best_out[k] = d if closer else b
        arg_out[k] = index if closer else a


@njit(inline="always", fastmath=True, cache=True)
def _nearest_of_each(p0, p1, p2, q0, q1, q2):  # pragma: no cover - compiled
    """(squared distance, index) of the nearest p point to every q point: (Nq,) float32, (Nq,) int32."""
    n = q0.shape[0]
    best = np.empty((2, n), np.float32)
    arg = np.empty((2, n), np.int32)
    best[0, :] = np.inf
    arg[0, :] = 0
    for i in range(p0.shape[0]):
        _sweep(p0[i], p1[i], p2[i], q0, q1, q2, best[i % 2], arg[i % 2], best[1 - i % 2], arg[1 - i % 2], np.int32(i))
    last = p0.shape[0] % 2
    return best[last], arg[last]


@njit(inline="always", fastmath=True, cache=True)
def _moved(M, h, source):  # pragma: no cover - compiled
    """s R x + t of every source point under similarity h (M: (H, 3, 4)), as three (Vs,) columns."""
    Vs = source.shape[0]
    x0, x1, x2 = np.empty(Vs, np.float32), np.empty(Vs, np.float32), np.empty(Vs, np.float32)
    for i in range(Vs):
        p0, p1, p2 = source[i, 0], source[i, 1], source[i, 2]
        x0[i] = M[h, 0, 0] * p0 + M[h, 0, 1] * p1 + M[h, 0, 2] * p2 + M[h, 0, 3]
        x1[i] = M[h, 1, 0] * p0 + M[h, 1, 1] * p1 + M[h, 1, 2] * p2 + M[h, 1, 3]
        x2[i] = M[h, 2, 0] * p0 + M[h, 2, 1] * p1 + M[h, 2, 2] * p2 + M[h, 2, 3]
    return x0, x1, x2


@njit(parallel=True, fastmath=True, cache=True)
def nearest_both(M, source, r0, r1, r2, match_source, match_reference):  # pragma: no cover - compiled
    """Both directions and the match distances for every similarity; see
    :func:`uns_pose.geometry.nearest.nearest_under_similarities`."""
    H, Vs, Vr = M.shape[0], source.shape[0], r0.shape[0]
    nn_s = np.empty((H, Vs), np.int64)
    d_s = np.empty((H, Vs), np.float32)
    nn_r = np.empty((H, Vr), np.int64)
    d_r = np.empty((H, Vr), np.float32)
    m_s = np.empty((H, Vs), np.float32)
    m_r = np.empty((H, Vr), np.float32)
    for h in prange(H):
        x0, x1, x2 = _moved(M, h, source)
        best_r, arg_r = _nearest_of_each(x0, x1, x2, r0, r1, r2)
        best_s, arg_s = _nearest_of_each(r0, r1, r2, x0, x1, x2)
        for i in range(Vs):
            nn_s[h, i], d_s[h, i] = arg_s[i], np.sqrt(best_s[i])
            k = match_source[i]
            m_s[h, i] = np.sqrt((x0[i] - r0[k]) ** 2 + (x1[i] - r1[k]) ** 2 + (x2[i] - r2[k]) ** 2)
        for j in range(Vr):
            nn_r[h, j], d_r[h, j] = arg_r[j], np.sqrt(best_r[j])
            k = match_reference[j]
            m_r[h, j] = np.sqrt((x0[k] - r0[j]) ** 2 + (x1[k] - r1[j]) ** 2 + (x2[k] - r2[j]) ** 2)
    return nn_s, d_s, nn_r, d_r, m_s, m_r


@njit(fastmath=True, cache=True)
def _umeyama(source, mean_source, var_source, r0, r1, r2, match):  # pragma: no cover - compiled
    """R (3, 3), t (3,), s minimising sum |s R x_i + t - r_match[i]|^2 in float64 (Umeyama 1991:
    the SVD of the cross-covariance, the reflection removed). source (Vs, 3) float64 with its
    mean (3,) and mean squared distance to it."""
    n = source.shape[0]
    my = np.zeros(3)
    for i in range(n):
        k = match[i]
        my[0] += r0[k]
        my[1] += r1[k]
        my[2] += r2[k]
    my /= n
    cov = np.zeros((3, 3))
    for i in range(n):
        k = match[i]
        y0, y1, y2 = r0[k] - my[0], r1[k] - my[1], r2[k] - my[2]
        for b in range(3):
            xb = source[i, b] - mean_source[b]
            cov[0, b] += y0 * xb
            cov[1, b] += y1 * xb
            cov[2, b] += y2 * xb
    cov /= n
    U, D, Vt = np.linalg.svd(cov)
    flip = np.linalg.det(U) * np.linalg.det(Vt) < 0
    if flip:
        U[:, 2] = -U[:, 2]
        D[2] = -D[2]
    R = U @ Vt
    scale = (D[0] + D[1] + D[2]) / var_source
    return R, my - scale * (R @ mean_source), scale


@njit(parallel=True, fastmath=True, cache=True)
def similarity_icp(M, source, r0, r1, r2, steps):  # pragma: no cover - compiled
    """``steps`` rounds of nearest reference points + Umeyama from every start similarity
    M (S, 3, 4) float32 [s R | t]; returns R (S, 3, 3), t (S, 3), s (S,) float64 (the start
    itself where ``steps`` is 0 is the caller's)."""
    S = M.shape[0]
    current = M.copy()
    rotation, translation, scale = np.empty((S, 3, 3)), np.empty((S, 3)), np.empty(S)
    source64 = source.astype(np.float64)
    mean = np.zeros(3)
    for a in range(3):
        mean[a] = source64[:, a].mean()
    var = 0.0
    for i in range(source.shape[0]):
        for a in range(3):
            var += (source64[i, a] - mean[a]) ** 2
    var /= source.shape[0]
    for h in prange(S):
        for _ in range(steps):
            x0, x1, x2 = _moved(current, h, source)
            match = _nearest_of_each(r0, r1, r2, x0, x1, x2)[1]
            R, t, s = _umeyama(source64, mean, var, r0, r1, r2, match)
            rotation[h], translation[h], scale[h] = R, t, s
            current[h, :, :3] = (s * R).astype(np.float32)
            current[h, :, 3] = t.astype(np.float32)
    return rotation, translation, scale
