"""Render-and-compare scores: the template's vertex features, rendered at a pose, against a
feature map — for the pose grid (rendered once) and for refinement (one pose per step, with
gradient).

The refinement's score has a fused CPU kernel: the per-pixel work of one step (perspective-correct
barycentrics of the winning face, the normalised feature mix, the comparison with the clutter) is
a few hundred pixels, where ~100 small torch ops and their backward cost more than the arithmetic.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from uns_pose.geometry.rasterizer import interpolate, rasterize, visible_faces
from uns_pose.geometry.transforms import to_screen


def render_features(template_vertices: torch.Tensor, faces: torch.Tensor, vertex_features: torch.Tensor, R: torch.Tensor,
                    t: torch.Tensor, K: torch.Tensor, grid: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Template features rendered at one pose: (C, G, G) unit features and (G, G) coverage.

    template_vertices (V, 3) canonical (centred); R (3, 3), t (3,): camera_from_canonical; K at grid px.
    Differentiable in R, t and the vertex features (through the winning face's barycentrics)."""
    frags = rasterize(to_screen(template_vertices @ R.T + t, K), faces, (grid, grid))
    feats = F.normalize(interpolate(frags, faces, vertex_features), dim=-1)
    return feats.permute(2, 0, 1), frags.mask


def rendered_similarity(template_vertices: torch.Tensor, faces: torch.Tensor, similarity: torch.Tensor, gram: torch.Tensor,
                        R: torch.Tensor, t: torch.Tensor, K: torch.Tensor, grid: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per pixel, <F, rendered unit feature> and coverage, without rendering the features.

    The rendered feature is normalize(sum_k b_k f_k) over the winning face's vertices, so its dot
    product with the pixel's feature F is sum_k b_k <F, f_k> / sqrt(sum_jk b_j b_k <f_j, f_k>): it
    needs only ``similarity`` (V, P) = <f_v, F_p> and ``gram`` (V, V) = <f_v, f_w>, computed once per
    image, instead of C-dimensional sums at every step. Equal to :func:`render_features` followed by
    the dot product; differentiable in R, t. Returns (P,) similarities (0 off the template) and (P,) bool."""
    return screen_similarity(to_screen(template_vertices @ R.T + t, K), faces, similarity, gram, grid)


def screen_similarity(vertices_screen: torch.Tensor, faces: torch.Tensor, similarity: torch.Tensor, gram: torch.Tensor,
                      grid: int) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`rendered_similarity` of the template already in screen space, vertices_screen (V, 3)
    ``(u, v, z)`` on the ``grid`` x ``grid`` map; differentiable in it."""
    frags = rasterize(vertices_screen, faces, (grid, grid))
    cover = frags.mask.reshape(-1)
    hit = torch.nonzero(cover).squeeze(1)
    corners = faces[frags.face_index.reshape(-1)[hit]]  # (H, 3)
    b = frags.bary.reshape(-1, 3)[hit]
    num = (b * similarity[corners, hit[:, None]]).sum(1)
    norm2 = torch.einsum("hj,hjk,hk->h", b, gram[corners[:, :, None], corners[:, None, :]], b)
    return num.new_zeros(cover.shape[0]).index_put((hit,), num / norm2.clamp_min(1e-12).sqrt()), cover


def pose_scores(F_map: torch.Tensor, rendered: torch.Tensor, coverage: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """(N,) scores: F_map (C, G, G); rendered (N, C, G, G); coverage (N, G, G); background (Nb, C)."""
    flat = F_map.reshape(F_map.shape[0], -1)  # (C, P)
    return score_against(flat, (background @ flat).amax(0), pixel_major(rendered), coverage.flatten(1))


def pixel_major(rendered: torch.Tensor) -> torch.Tensor:
    """(N, C, G, G) rendered features -> (G G, N, C), the layout :func:`score_against` takes."""
    return rendered.flatten(2).permute(2, 0, 1).contiguous()


def score_against(F_flat: torch.Tensor, bg: torch.Tensor, rendered: torch.Tensor, coverage: torch.Tensor) -> torch.Tensor:
    """The render-and-compare score: mean over pixels of max(<F, rendered>, <F, background>), the
    background alone where the template is absent. F_flat (C, P), bg (P,), rendered (P, N, C)
    pixel-major (one matrix-vector product per pixel: 6x faster than multiplying (N, C, P) by the
    features and summing over C, which also builds a 75 MB product for the 144-pose grid),
    coverage (N, P) -> (N,)."""
    fg = torch.bmm(rendered, F_flat.T[:, :, None])[..., 0].T  # (N, P)
    return torch.where(coverage, torch.maximum(fg, bg), bg).mean(-1)


def refinement_score(template_vertices: torch.Tensor, faces: torch.Tensor, similarity: torch.Tensor, gram: torch.Tensor,
                     background: torch.Tensor, R: torch.Tensor, t: torch.Tensor, K: torch.Tensor, grid: int) -> tuple[torch.Tensor, bool]:
    """The render-and-compare score of one pose, differentiable in R (3, 3) and t (3,).

    template_vertices (V, 3) centred, faces (F, 3) long, K (3, 3) at the ``grid`` x ``grid`` feature
    map; similarity (V, P) = <f_v, F_p>; gram (V, V) = <f_v, f_w>; background (P,) the best clutter
    similarity per pixel. Returns the scalar score — mean over pixels of max(<F, rendered>,
    background), background alone off the template, from :func:`rendered_similarity` — and whether
    any pixel sees the template (if none, there is no gradient to follow).
    On the CPU in float32 a fused kernel computes it, projection and its gradient included (equal to
    the torch ops within float32 rounding, checked in the tests); elsewhere the torch ops."""
    tensors = (template_vertices, similarity, gram, background, R, t, K)
    if not all(x.device.type == "cpu" and x.dtype == torch.float32 for x in tensors):
        fg, cover = rendered_similarity(template_vertices, faces, similarity, gram, R, t, K, grid)
        return torch.where(cover, torch.maximum(fg, background), background).mean(), bool(cover.any())
    with torch.no_grad():
        camera = template_vertices @ R.T + t
        screen = to_screen(camera, K)
        face_index = visible_faces(screen, faces, (grid, grid))
    score = _FusedScore.apply(R, t, template_vertices, camera, screen, K, faces, face_index, similarity, gram, background, grid)
    return score, bool((face_index >= 0).any())


class _FusedScore(torch.autograd.Function):
    """The score from the template in camera (V, 3) and screen (V, 3) coordinates and its winners;
    backward to R and t through :func:`uns_pose.geometry.transforms.to_screen`'s projection."""

    @staticmethod
    def forward(ctx, R, t, template_vertices, camera, screen, K, faces, face_index, similarity, gram, background, grid):
        ctx.args = tuple(x.contiguous().numpy() for x in (screen, faces, face_index, similarity, gram, background)) + (grid,)
        ctx.save_for_backward(template_vertices, camera, K)
        return torch.tensor(_kernels()[0](*ctx.args), dtype=torch.float32)

    @staticmethod
    def backward(ctx, grad_score):
        template_vertices, camera, K = ctx.saved_tensors
        g_screen = torch.from_numpy(_kernels()[1](*ctx.args, np.float32(float(grad_score))))  # (V, 3): d/d(u, v, z)
        # u, v = (K camera)_{0,1} / max(z, 1e-6) and the screen's z is the camera's (to_screen)
        z = camera[:, 2:3]
        depth = z.clamp(min=1e-6)
        uv = camera @ K[:2].T  # (V, 2) before the division
        g_uv = g_screen[:, :2] / depth
        g_camera = g_uv @ K[:2]
        g_camera[:, 2] += g_screen[:, 2] - (g_uv * uv).sum(1) / depth[:, 0] * (z[:, 0] > 1e-6)
        return g_camera.T @ template_vertices, g_camera.sum(0), *([None] * 10)


_KERNELS = None


def _kernels():
    """The fused score's forward and backward as numba loops over the covered pixels (compiled on
    first use, cached on disk). Per pixel p on face (a, b, c): screen barycentrics w from the edge
    functions, perspective-correct b_k = (w_k / z_k) / sum_j (w_j / z_j) (as the rasterizer's),
    fg = sum_k b_k S[v_k, p] / sqrt(b^T G b); the score is the mean of max(fg, bg_p)."""
    global _KERNELS
    if _KERNELS is None:
        from numba import njit

        @njit(cache=True)
        def pixel(vs, faces, f, p, grid, similarity, gram):  # pragma: no cover - compiled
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
        def forward(vs, faces, face_index, similarity, gram, background, grid):  # pragma: no cover - compiled
            total = 0.0
            for p in range(face_index.shape[0]):
                f = face_index[p]
                if f < 0:
                    total += background[p]
                    continue
                fg = pixel(vs, faces, f, p, grid, similarity, gram)[0]
                total += max(fg, background[p])
            return total / face_index.shape[0]

        @njit(cache=True)
        def backward(vs, faces, face_index, similarity, gram, background, grid, grad_score):  # pragma: no cover - compiled
            grad = np.zeros(vs.shape, np.float32)
            g_val = grad_score / np.float32(face_index.shape[0])
            for p in range(face_index.shape[0]):
                f = face_index[p]
                if f < 0:
                    continue
                fg, w, q, Q, b, n2, n2c, num, area, e0, e1 = pixel(vs, faces, f, p, grid, similarity, gram)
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

        _KERNELS = (forward, backward)
    return _KERNELS
