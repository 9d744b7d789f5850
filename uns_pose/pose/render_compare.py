"""Render-and-compare scores: the template's vertex features, rendered at a pose, against a
feature map — for the pose grid (rendered once) and for refinement (one pose per step, with
gradient).

The refinement's score has a fused CPU kernel: the per-pixel work of one step (perspective-correct
barycentrics of the winning face, the normalised feature mix, the comparison with the clutter) is
a few hundred pixels, where ~100 small torch ops and their backward cost more than the arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from uns_pose.geometry.rasterizer import interpolate, rasterize, visible_faces
from uns_pose.geometry.transforms import to_screen


def render_features(template_vertices: torch.Tensor, faces: torch.Tensor, vertex_features: torch.Tensor, R: torch.Tensor,
                    t: torch.Tensor, K: torch.Tensor, grid: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Template features rendered at one pose: (C, G, G) unit features and (G, G) coverage — the
    definition that :func:`grid_scores` and :func:`rendered_similarity` compute without rendering
    (and are checked against in the tests).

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
    frags = rasterize(to_screen(template_vertices @ R.T + t, K), faces, (grid, grid))
    cover = frags.mask.reshape(-1)
    hit = torch.nonzero(cover).squeeze(1)
    corners = faces[frags.face_index.reshape(-1)[hit]]  # (H, 3)
    b = frags.bary.reshape(-1, 3)[hit]
    num = (b * similarity[corners, hit[:, None]]).sum(1)
    norm2 = torch.einsum("hj,hjk,hk->h", b, gram[corners[:, :, None], corners[:, None, :]], b)
    return num.new_zeros(cover.shape[0]).index_put((hit,), num / norm2.clamp_min(1e-12).sqrt()), cover


@dataclass(frozen=True)
class RenderedGrid:
    """A pose grid's renders, kept as what the score needs rather than as 128-d features: per pose
    and pixel, the winning face's three vertices and their barycentric weights divided by the norm
    of the feature they mix, so that <F, rendered> = sum_k weight_k <F, f_k> is a gather from the
    image's vertex similarities (:func:`grid_scores`). For the 144-pose grid at 32 x 32 cells that
    is 5 MB instead of the 75 MB of rendered features, which a matrix-vector product per pixel
    had to stream through for every image.

    Attributes:
        index: (N, P, 3) long, flat indices ``vertex * P + pixel`` into a (V, P) similarity (face 0's
            vertices off the template, where the weights are 0).
        weights: (N, P, 3) b_k / ||sum_j b_j f_j|| (0 off the template).
        coverage: (N, P) bool, the template seen at the pixel.
    """

    index: torch.Tensor
    weights: torch.Tensor
    coverage: torch.Tensor


def render_grid(template_vertices: torch.Tensor, faces: torch.Tensor, vertex_features: torch.Tensor, rotations: torch.Tensor,
                t: torch.Tensor, K: torch.Tensor, grid: int) -> RenderedGrid:
    """:class:`RenderedGrid` of the template (V, 3) centred with unit features (V, C) at rotations
    (N, 3, 3), all at translation t (3,), K (3, 3) at the ``grid`` x ``grid`` cells."""
    pixels = torch.arange(grid * grid, device=template_vertices.device)
    index, weights, coverage = [], [], []
    for R in rotations:
        frags = rasterize(to_screen(template_vertices @ R.T + t, K), faces, (grid, grid))
        mixed = interpolate(frags, faces, vertex_features).reshape(-1, vertex_features.shape[1])  # (P, C)
        corners = faces[frags.face_index.clamp(min=0).reshape(-1)]  # (P, 3)
        # F.normalize's clamp, so that the score equals the dot product with the normalised render
        weights.append(frags.bary.reshape(-1, 3) / mixed.norm(dim=1, keepdim=True).clamp_min(1e-12))
        index.append(corners * len(pixels) + pixels[:, None])
        coverage.append(frags.mask.reshape(-1))
    return RenderedGrid(torch.stack(index), torch.stack(weights), torch.stack(coverage))


def grid_scores(similarity: torch.Tensor, background: torch.Tensor, rendered: RenderedGrid) -> torch.Tensor:
    """The render-and-compare score of every pose of a grid: mean over pixels of max(<F,
    rendered>, <F, background>), the background alone where the template is absent.
    similarity (V, P) = <f_v, F_p>; background (P,) the best clutter similarity per pixel -> (N,)."""
    fg = (similarity.flatten()[rendered.index] * rendered.weights).sum(-1)  # (N, P)
    return torch.where(rendered.coverage, torch.maximum(fg, background), background).mean(-1)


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
        return torch.tensor(fused_kernels()[0](*ctx.args), dtype=torch.float32)

    @staticmethod
    def backward(ctx, grad_score):
        template_vertices, camera, K = ctx.saved_tensors
        g_screen = torch.from_numpy(fused_kernels()[1](*ctx.args, np.float32(float(grad_score))))  # (V, 3): d/d(u, v, z)
        # u, v = (K camera)_{0,1} / max(z, 1e-6) and the screen's z is the camera's (to_screen)
        z = camera[:, 2:3]
        depth = z.clamp(min=1e-6)
        uv = camera @ K[:2].T  # (V, 2) before the division
        g_uv = g_screen[:, :2] / depth
        g_camera = g_uv @ K[:2]
        g_camera[:, 2] += g_screen[:, 2] - (g_uv * uv).sum(1) / depth[:, 0] * (z[:, 0] > 1e-6)
        return g_camera.T @ template_vertices, g_camera.sum(0), *([None] * 10)


def fused_kernels():
    """(forward, backward) of the fused score (:mod:`uns_pose.pose.render_compare_kernels`, which
    imports numba: loaded on first use)."""
    from uns_pose.pose.render_compare_kernels import score_backward, score_forward  # noqa: PLC0415

    return score_forward, score_backward
