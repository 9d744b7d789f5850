"""Numba kernels of :func:`uns_pose.pose.render_compare.refinement_score`: the fused score's
forward and backward as loops over the pixels. Module-level functions, so that numba's disk cache
holds them across processes (kernels defined inside a function, calling one another, are compiled
again in every new process: 1.1 s on the first pose of a ``predict``). Imported on first use.

Per pixel p on face (a, b, c): screen barycentrics w from the edge functions, perspective-correct
b_k = (w_k / z_k) / sum_j (w_j / z_j) (as the rasterizer's), fg = sum_k b_k S[v_k, p] / sqrt(b^T G b);
the score is the mean of max(fg, bg_p).
"""

import numpy as np
from numba import njit


@njit(cache=True)
def _pixel(vs, faces, f, p, grid, similarity, gram):  # pragma: no cover - compiled
    """Pixel p on face f: (fg, w, q, Q = sum q, b, b^T G b, its clamp, the numerator, the
    face's area, the edge functions e0, e1) — what the backward pass needs again."""
    px, py = np.float32(p % grid) + np.float32(0.5), np.float32(p // grid) + np.float32(0.5)
    ia, ib, ic = faces[f, 0], faces[f, 1], faces[f, 2]
    a0, a1, b0, b1, c0, c1 = vs[ia, 0], vs[ia, 1], vs[ib, 0], vs[ib, 1], vs[ic, 0], vs[ic, 1]
    area = (b0 - a0) * (c1 - a1) - (b1 - a1) * (c0 - a0)
    if abs(area) < np.float32(1e-12):
        area = np.float32(1e-12)
    e0 = (c0 - b0) * (py - b1) - (c1 - b1) * (px - b0)
    e1 = (a0 - c0) * (py - c1) - (a1 - c1) * (px - c0)
    w = np.empty(3, np.float32)
    w[0], w[1] = e0 / area, e1 / area
    w[2] = np.float32(1.0) - w[0] - w[1]
    idx = (ia, ib, ic)
    q = np.empty(3, np.float32)
    for k in range(3):
        q[k] = w[k] / vs[idx[k], 2]
    Q = q[0] + q[1] + q[2]
    b = q / Q
    num = np.float32(0.0)
    n2 = np.float32(0.0)
    for j in range(3):
        num += b[j] * similarity[idx[j], p]
        for k in range(3):
            n2 += b[j] * b[k] * gram[idx[j], idx[k]]
    n2c = max(n2, np.float32(1e-12))
    return num / np.sqrt(n2c), w, q, Q, b, n2, n2c, num, area, e0, e1


@njit(cache=True)
def score_forward(vs, faces, face_index, similarity, gram, background, grid):  # pragma: no cover - compiled
    total = 0.0
    for p in range(face_index.shape[0]):
        f = face_index[p]
        if f < 0:
            total += background[p]
            continue
        fg = _pixel(vs, faces, f, p, grid, similarity, gram)[0]
        total += max(fg, background[p])
    return total / face_index.shape[0]


@njit(cache=True)
def score_backward(vs, faces, face_index, similarity, gram, background, grid, grad_score):  # pragma: no cover - compiled
    grad = np.zeros(vs.shape, np.float32)
    g_val = grad_score / np.float32(face_index.shape[0])
    for p in range(face_index.shape[0]):
        f = face_index[p]
        if f < 0:
            continue
        fg, w, q, Q, b, n2, n2c, num, area, e0, e1 = _pixel(vs, faces, f, p, grid, similarity, gram)
        if fg < background[p]:
            continue  # the clutter wins this pixel: no gradient to the pose
        idx = (faces[f, 0], faces[f, 1], faces[f, 2])
        # fg = num / sqrt(n2c): d fg / d b_k
        root = np.sqrt(n2c)
        g_b = np.empty(3, np.float32)
        for k in range(3):
            gb = np.float32(0.0)
            for j in range(3):
                gb += gram[idx[k], idx[j]] * b[j]
            dn2 = np.float32(2.0) * gb if n2 > np.float32(1e-12) else np.float32(0.0)
            g_b[k] = g_val * (similarity[idx[k], p] / root - num * dn2 / (np.float32(2.0) * n2c * root))
        # b = q / Q
        dot = g_b[0] * b[0] + g_b[1] * b[1] + g_b[2] * b[2]
        g_w = np.empty(3, np.float32)
        for k in range(3):
            g_q = (g_b[k] - dot) / Q
            z = vs[idx[k], 2]
            g_w[k] = g_q / z
            grad[idx[k], 2] += -g_q * w[k] / (z * z)
        # w2 = 1 - w0 - w1; w0 = e0 / area, w1 = e1 / area
        g0, g1 = g_w[0] - g_w[2], g_w[1] - g_w[2]
        ia, ib, ic = idx
        px, py = np.float32(p % grid) + np.float32(0.5), np.float32(p // grid) + np.float32(0.5)
        a0, a1, b0, b1, c0, c1 = vs[ia, 0], vs[ia, 1], vs[ib, 0], vs[ib, 1], vs[ic, 0], vs[ic, 1]
        g_e0, g_e1 = g0 / area, g1 / area
        # e0 = E(b, c, p), e1 = E(c, a, p) with E(s, t, p) = (t0 - s0)(p1 - s1) - (t1 - s1)(p0 - s0)
        grad[ib, 0] += g_e0 * (c1 - py)
        grad[ib, 1] += g_e0 * (px - c0)
        grad[ic, 0] += g_e0 * (py - b1)
        grad[ic, 1] += g_e0 * -(px - b0)
        grad[ic, 0] += g_e1 * (a1 - py)
        grad[ic, 1] += g_e1 * (px - a0)
        grad[ia, 0] += g_e1 * (py - c1)
        grad[ia, 1] += g_e1 * -(px - c0)
        if abs((b0 - a0) * (c1 - a1) - (b1 - a1) * (c0 - a0)) >= np.float32(1e-12):
            # area = E(a, b, c): every w_k = e_k / area also moves with the area
            g_area = -(g0 * e0 + g1 * e1) / (area * area)
            grad[ia, 0] += g_area * (b1 - c1)
            grad[ia, 1] += g_area * (c0 - b0)
            grad[ib, 0] += g_area * (c1 - a1)
            grad[ib, 1] += g_area * -(c0 - a0)
            grad[ic, 0] += g_area * -(b1 - a1)
            grad[ic, 1] += g_area * (b0 - a0)
    return grad
