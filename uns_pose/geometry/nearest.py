"""Exact nearest neighbours between two small point sets under many similarities at once — the
inner loop of hypothesis scoring (``align.ransac``) — and similarity ICP from many starts.

For H hypotheses and Vs x Vr points the work is H Vs Vr distances (1024 x 240 x 250 = 61 M for a
500-face pair). ``torch.cdist`` + ``min`` materialises that matrix (245 MB in float32) and spends
its time writing and re-reading it; the numba kernels (:mod:`uns_pose.geometry.nearest_kernels`)
sweep one point against the other set at a time, in cache and vectorised. Ties go to the lowest
index, as ``torch.min`` does."""

from __future__ import annotations

import numpy as np
import roma
import torch

from uns_pose.devices import launch_parallel_kernel


def _kernels():
    """The numba kernels (:mod:`uns_pose.geometry.nearest_kernels`), imported on first use: the
    first process compiles them (a few seconds), later ones load numba's disk cache."""
    from uns_pose.geometry import nearest_kernels

    return nearest_kernels


def _similarities(rotation: torch.Tensor, translation: torch.Tensor, scale: torch.Tensor) -> np.ndarray:
    """(H, 3, 4) float32 [s R | t]."""
    return torch.cat([scale[:, None, None] * rotation, translation[:, :, None]], 2).to(torch.float32).contiguous().numpy()


def _points(points: torch.Tensor) -> np.ndarray:
    """(V, 3) -> a contiguous float32 array."""
    return points.to(torch.float32).contiguous().numpy()


def _columns(points: torch.Tensor) -> list[np.ndarray]:
    """(V, 3) -> three contiguous float32 (V,) columns (the kernels' inner loop runs along them)."""
    p = _points(points)
    return [np.ascontiguousarray(p[:, k]) for k in range(3)]


def similarity_icp(rotation: torch.Tensor, translation: torch.Tensor, scale: torch.Tensor, source: torch.Tensor,
                   reference: torch.Tensor, steps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """ICP with scale from every start: ``steps`` rounds of the nearest reference point of each
    moved source point, then Umeyama on those matches.

    Args:
        rotation (S, 3, 3), translation (S, 3), scale (S,): the starts, x -> s R x + t.
        source (Vs, 3), reference (Vr, 3): the points.
    Returns:
        rotation (S, 3, 3), translation (S, 3), scale (S,) after the last round, in the inputs'
        dtype and device.

    On the CPU all rounds of all starts run in one numba kernel (Umeyama in float64); roma's
    registration, which the other devices use, cost 2.6 ms a call for 24 starts here (most of
    the seeds' 43 ms per pair), the kernel's 15 rounds 5-9 ms.
    """
    if steps <= 0 or len(rotation) == 0:
        return rotation, translation, scale
    if rotation.device.type != "cpu":
        n = len(rotation)
        for _ in range(steps):
            match = nearest_under_similarities(rotation, translation, scale, source, reference)[0]
            rotation, translation, scale = roma.rigid_points_registration(source.expand(n, -1, -1), reference[match], compute_scaling=True)
        return rotation, translation, scale
    out = launch_parallel_kernel(_kernels().similarity_icp, _similarities(rotation, translation, scale), _points(source),
                                 *_columns(reference), steps)
    return tuple(torch.from_numpy(a).to(rotation.dtype) for a in out)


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
    out = launch_parallel_kernel(_kernels().nearest_both, _similarities(rotation, translation, scale), _points(source),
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
