"""RANSAC over appearance correspondences + Umeyama (similarity), all hypotheses scored in one
batch, optional gradient refinement (paper §3.2; kornia-style sample -> estimate -> verify -> polish).

The split mirrors what depends on what: :func:`pair_terms` (features, psi, cyclic distances) and
:func:`make_hypotheses` (transforms and their Euclidean nearest neighbours) do not depend on
alpha or tau, so :func:`score_hypotheses` — a few gathers and weighted sums — is all a change of
alpha/tau costs (the viewer's live rerun).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np
import roma
import torch

from uns_pose.align.config import AlignConfig
from uns_pose.align.distances import PairTerms, pair_terms, validity
from uns_pose.choice import FLOAT32_RTOL, argmin_stable_torch
from uns_pose.devices import launch_parallel_kernel
from uns_pose.errors import UnsPoseError
from uns_pose.features.neural_mesh import NeuralMesh
from uns_pose.geometry.nearest import nearest_under_similarities, similarity_icp
from uns_pose.geometry.transforms import octahedral_rotations, similarity_scale

ORIGINS = ("appearance", "geometric", "refined")


@dataclass(frozen=True)
class Hypotheses:
    """H similarity hypotheses (normalised frames) and their transform-dependent distances.

    Attributes:
        rotation (H, 3, 3), translation (H, 3), scale (H,): ``x_ref = s R x_src + t``.
        origin: (H,) index into ORIGINS.
        nn_source (H, Vs) / dist_source (H, Vs): Euclidean nearest reference vertex of each transformed source vertex.
        nn_reference (H, Vr) / dist_reference (H, Vr): nearest transformed source vertex of each reference vertex.
        app_source (H, Vs): |T v_i - v_psi(i)|; app_reference (H, Vr): |T v_psi(j) - v_j|.
    """

    rotation: torch.Tensor
    translation: torch.Tensor
    scale: torch.Tensor
    origin: torch.Tensor
    nn_source: torch.Tensor
    dist_source: torch.Tensor
    nn_reference: torch.Tensor
    dist_reference: torch.Tensor
    app_source: torch.Tensor
    app_reference: torch.Tensor


@dataclass(frozen=True)
class PairAlignment:
    """Result of aligning a source neural mesh onto a reference.

    Attributes:
        reference_from_source: (4, 4) similarity in world units (x_ref_world = T x_src_world).
        loss: weighted loss L of the chosen transform (normalised units).
        origin: ``appearance``, ``geometric`` or ``refined``.
        losses: (H,) loss of every hypothesis.
        correspondences: (K, 2) appearance pairs (source vertex, reference vertex), both directions.
        correspondence_weights: (K,) their weights (softmax, summing to the appearance share).
        weights_source (Vs,), weights_reference (Vr,): each vertex's appearance-correspondence weight x its count (1 = average).
        geometric_weights_source (Vs,), geometric_weights_reference (Vr,): the same for the Euclidean (Chamfer) correspondences.
    """

    source: str
    reference: str
    reference_from_source: np.ndarray
    loss: float
    origin: str
    losses: np.ndarray
    correspondences: np.ndarray
    correspondence_weights: np.ndarray
    weights_source: np.ndarray
    weights_reference: np.ndarray
    geometric_weights_source: np.ndarray
    geometric_weights_reference: np.ndarray


@dataclass(frozen=True)
class CorrespondenceWeights:
    """The softmax weights of one hypothesis, by kind: the layout of
    :func:`correspondence_logits` ([geo source, geo reference, app source, app reference]) named.

    Attributes:
        geometric_source (Vs,), geometric_reference (Vr,): Euclidean (Chamfer) correspondences.
        appearance_source (Vs,), appearance_reference (Vr,): appearance (psi) correspondences.
    """

    geometric_source: torch.Tensor
    geometric_reference: torch.Tensor
    appearance_source: torch.Tensor
    appearance_reference: torch.Tensor

    @staticmethod
    def split(weights: torch.Tensor, n_source: int, n_reference: int) -> "CorrespondenceWeights":
        """(2 Vs + 2 Vr,) weights -> the four groups."""
        if weights.shape != (2 * (n_source + n_reference),):
            raise ValueError(f"weights: expected shape ({2 * (n_source + n_reference)},), got {tuple(weights.shape)}")
        parts = torch.split(weights, [n_source, n_reference, n_source, n_reference])
        return CorrespondenceWeights(*parts)


def principal_axes_seeds(
    source: torch.Tensor, reference: torch.Tensor, icp_steps: int = 15, mode: str = "flips"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Principal-axes alignments, each polished by similarity ICP.

    ``mode``: ``flips`` — the 4 proper sign flips of matched axes; ``octahedral`` — all 24 axis
    permutations and flips, for shapes whose axis order differs between instances or is
    degenerate (near-symmetric objects). source (Vs, 3), reference (Vr, 3) ->
    rotation (S, 3, 3), translation (S, 3), scale (S,)."""

    def axes(x):
        c = x.mean(0)
        _, _, Vt = torch.linalg.svd(x - c, full_matrices=False)
        E = Vt.T
        return c, E * torch.linalg.det(E).sign(), (x - c).norm(dim=1).pow(2).mean().sqrt()

    cs, Es, rs = axes(source)
    cr, Er, rr = axes(reference)
    if mode == "octahedral":
        middle = torch.tensor(octahedral_rotations(), dtype=source.dtype, device=source.device)
    else:
        flips = torch.tensor([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=source.dtype, device=source.device)
        middle = torch.diag_embed(flips)
    R = Er[None] @ middle @ Es.T[None]
    s = (rr / rs).expand(len(R)).clone()
    t = cr - s[:, None] * torch.einsum("hij,j->hi", R, cs)
    return similarity_icp(R, t, s, source, reference, icp_steps)


@functools.lru_cache(maxsize=64)
def _sample_orders(seed: int, n: int, hypotheses: int, sample_size: int) -> torch.Tensor:
    """(hypotheses, sample_size) int64: the first ``sample_size`` entries of one ``torch.randperm(n)``
    per hypothesis from a generator seeded with ``seed``. They depend on n alone, which is the same
    for every pair with the same source mesh, so they are drawn once per process (1000 permutations
    cost about 10 ms); each is written in place (a third of the time of slicing a new one)."""
    gen = torch.Generator().manual_seed(seed)
    orders = torch.empty(hypotheses, n, dtype=torch.long)
    for order in orders:
        torch.randperm(n, generator=gen, out=order)
    return orders[:, :sample_size].clone()


def make_hypotheses(terms: PairTerms, config: AlignConfig) -> Hypotheses:
    """Sample, estimate (Umeyama with scale) and precompute the nearest neighbours of every hypothesis."""
    if config.geometric_hypotheses not in ("none", "flips", "octahedral"):
        raise UnsPoseError(f"geometric_hypotheses {config.geometric_hypotheses!r}: expected 'none', 'flips' or 'octahedral'")
    # The samples are drawn on the CPU whatever the device: the same seed, the same hypotheses everywhere.
    usable = torch.nonzero(terms.psi_source.cpu() >= 0).squeeze(1)
    H = config.num_hypotheses if len(usable) >= config.sample_size else 0
    picks = usable[_sample_orders(config.seed, len(usable), H, config.sample_size)].to(terms.source.device)
    x = terms.source[picks]
    y = terms.reference[terms.psi_source[picks]]
    R, t, s = (
        roma.rigid_points_registration(x, y, compute_scaling=True)
        if len(picks)
        else tuple(terms.source.new_zeros(shape) for shape in ((0, 3, 3), (0, 3), (0,)))
    )
    origin = torch.zeros(len(R), dtype=torch.long, device=R.device)
    if config.geometric_hypotheses != "none":
        Rg, tg, sg = principal_axes_seeds(terms.source, terms.reference, mode=config.geometric_hypotheses)
        R, t, s = torch.cat([R, Rg]), torch.cat([t, tg]), torch.cat([s, sg])
        origin = torch.cat([origin, torch.ones(len(Rg), dtype=torch.long, device=R.device)])
    ok = torch.isfinite(R).all(-1).all(-1) & torch.isfinite(t).all(-1) & (s > 1e-3) & (s < 1e3)
    R, t, s, origin = R[ok], t[ok], s[ok], origin[ok]
    return _neighbours(terms, R, t, s, origin)


def _neighbours(terms: PairTerms, R, t, s, origin) -> Hypotheses:
    psi_s, psi_r = terms.psi_source.clamp(min=0), terms.psi_reference.clamp(min=0)
    found = nearest_under_similarities(R, t, s, terms.source, terms.reference, psi_s, psi_r)
    return Hypotheses(R, t, s, origin, *found)


def correspondence_logits(terms: PairTerms, nn_source: torch.Tensor, nn_reference: torch.Tensor, tau: float) -> torch.Tensor:
    """(H, 2 Vs + 2 Vr) validities rho of [geo source, geo reference, app source, app reference]."""
    cs, cr = terms.cyclic_source, terms.cyclic_reference
    geo_s = validity(cs[None], cr[nn_source], tau)
    geo_r = validity(cr[None], cs[nn_reference], tau)
    app_s = validity(cs, cr[terms.psi_source.clamp(min=0)], tau).expand(len(nn_source), -1)
    app_r = validity(cr, cs[terms.psi_reference.clamp(min=0)], tau).expand(len(nn_source), -1)
    return torch.cat([geo_s, geo_r, app_s, app_r], 1)


def weighted_loss(terms: PairTerms, logits: torch.Tensor, geo: torch.Tensor, app: torch.Tensor, alpha: float) -> torch.Tensor:
    """L = (1 - alpha) sum w d_geo + alpha sum w d_app with w = softmax(rho) over all correspondences.

    logits (H, C), geo (H, Vs + Vr), app (H, Vs + Vr) -> (H,)."""
    w = torch.softmax(logits, dim=1)
    n_geo = geo.shape[1]
    w = torch.nan_to_num(w, nan=0.0)
    return (1 - alpha) * (w[:, :n_geo] * geo).sum(1) + alpha * (w[:, n_geo:] * app).sum(1)


def _log_factors(cyclic: torch.Tensor, tau: float) -> torch.Tensor:
    """(V,) each vertex's share of the validity rho(i, j) = f(i) + f(j): -d_cyc / (4 tau), 0 for
    uniform weights (tau = inf), -inf where unseen (see :func:`validity`)."""
    share = torch.zeros_like(cyclic) if np.isinf(tau) else -cyclic / (2.0 * tau * 2.0)
    return torch.where(torch.isfinite(cyclic), share, -float("inf"))


def _gather(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values[index] for a (V,) table and an (H, P) index, by ``index_select`` on the flat index
    (measured 4x faster than advanced indexing on this CPU for 1024 x 300)."""
    return values.index_select(0, index.reshape(-1)).view(index.shape)


def score_hypotheses(terms: PairTerms, hyps: Hypotheses, alpha: float, tau: float) -> torch.Tensor:
    """(H,) weighted losses (:func:`weighted_loss` of :func:`correspondence_logits`); cheap: no
    transform is applied, and no (H, 2 Vs + 2 Vr) softmax is formed.

    Every validity is a sum rho(i, j) = f(i) + f(j) of per-vertex terms, so every softmax weight is
    a product u_i v_j of two vectors (up to a factor common to all, which cancels) and the
    appearance correspondences, the same for every hypothesis, reduce to one dot product each (on
    the CPU one numba loop per hypothesis, :mod:`uns_pose.align.ransac_kernels`). Where the terms
    span more than float32's exponent range (tau far below the defaults), the softmax is
    stabilised per hypothesis instead."""
    f_s, f_r = _log_factors(terms.cyclic_source, tau), _log_factors(terms.cyclic_reference, tau)
    seen_s, seen_r = torch.isfinite(f_s), torch.isfinite(f_r)
    finite = torch.cat([f_s[seen_s], f_r[seen_r]])
    if not (seen_s.any() and seen_r.any()) or float(finite.max() - finite.min()) > 40.0:
        logits = correspondence_logits(terms, hyps.nn_source, hyps.nn_reference, tau)
        geo = torch.cat([hyps.dist_source, hyps.dist_reference], 1)
        return weighted_loss(terms, logits, geo, torch.cat([hyps.app_source, hyps.app_reference], 1), alpha)
    u_s, u_r = torch.exp(f_s - f_s.max()), torch.exp(f_r - f_r.max())  # (Vs,), (Vr,); 0 where unseen
    a_s, a_r = u_s * u_r[terms.psi_source.clamp(min=0)], u_r * u_s[terms.psi_reference.clamp(min=0)]  # (Vs,), (Vr,)
    if u_s.device.type == "cpu" and len(hyps.nn_source):
        from uns_pose.align.ransac_kernels import weighted_losses  # noqa: PLC0415 - numba: loaded on first use

        arrays = (u_s, u_r, hyps.nn_source, hyps.dist_source, hyps.nn_reference, hyps.dist_reference, hyps.app_source,
                  hyps.app_reference, a_s, a_r)
        return torch.from_numpy(launch_parallel_kernel(weighted_losses, *(a.contiguous().numpy() for a in arrays), float(alpha)))
    w_s, w_r = u_s[None] * _gather(u_r, hyps.nn_source), u_r[None] * _gather(u_s, hyps.nn_reference)  # (H, Vs), (H, Vr)
    geo = (w_s * hyps.dist_source).sum(1) + (w_r * hyps.dist_reference).sum(1)
    app = hyps.app_source @ a_s + hyps.app_reference @ a_r
    total = w_s.sum(1) + w_r.sum(1) + (a_s.sum() + a_r.sum())
    return ((1 - alpha) * geo + alpha * app) / total


def refine(
    terms: PairTerms, R: torch.Tensor, t: torch.Tensor, s: torch.Tensor, config: AlignConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]:
    """Adam on (rotation vector, translation, log scale) through the weighted loss, nearest
    neighbours re-found at every step. R (3, 3), t (3,), s () -> refined R, t, s and loss."""
    omega = R.new_zeros(3, requires_grad=True)
    dt = R.new_zeros(3, requires_grad=True)
    log_s = R.new_zeros((), requires_grad=True)
    opt = torch.optim.Adam([omega, dt, log_s], lr=config.refine_lr)
    psi_s, psi_r = terms.psi_source.clamp(min=0), terms.psi_reference.clamp(min=0)

    def loss_at():
        Rn = roma.rotvec_to_rotmat(omega) @ R
        sn = s * log_s.exp()
        moved = sn * terms.source @ Rn.T + t + dt
        with torch.no_grad():
            nn_s = torch.cdist(moved, terms.reference).argmin(1)
            nn_r = torch.cdist(terms.reference, moved).argmin(1)
        geo = torch.cat([(moved - terms.reference[nn_s]).norm(dim=1), (terms.reference - moved[nn_r]).norm(dim=1)])[None]
        app = torch.cat([(moved - terms.reference[psi_s]).norm(dim=1), (moved[psi_r] - terms.reference).norm(dim=1)])[None]
        logits = correspondence_logits(terms, nn_s[None], nn_r[None], config.tau)
        return weighted_loss(terms, logits, geo, app, config.alpha)[0], Rn, sn

    for _ in range(config.refine_steps):
        opt.zero_grad()
        loss, _, _ = loss_at()
        loss.backward()
        opt.step()
    with torch.no_grad():
        loss, Rn, sn = loss_at()
    return Rn.detach(), (t + dt).detach(), sn.detach(), float(loss)


def to_world(terms: PairTerms, R: torch.Tensor, t: torch.Tensor, s: torch.Tensor) -> np.ndarray:
    """(4, 4) world reference_from_source from a normalised-frame similarity."""
    T = np.eye(4)
    T[:3, :3] = float(s) * R.double().cpu().numpy()
    T[:3, 3] = t.double().cpu().numpy()
    return np.linalg.inv(terms.normalise_reference) @ T @ terms.normalise_source


def score_transforms(terms: PairTerms, reference_from_source: np.ndarray, alpha: float, tau: float) -> np.ndarray:
    """(N,) the weighted loss of world similarities (N, 4, 4) reference <- source under a pair's
    terms (no hypotheses needed: the repair scores pairs it never aligned this way)."""
    M = terms.normalise_reference @ np.asarray(reference_from_source, np.float64) @ np.linalg.inv(terms.normalise_source)
    scale = similarity_scale(M)
    dtype, device = terms.source.dtype, terms.source.device
    R, t, s = (torch.as_tensor(a, dtype=dtype, device=device) for a in (M[:, :3, :3] / scale[:, None, None], M[:, :3, 3], scale))
    hyps = _neighbours(terms, R, t, s, torch.zeros(len(M), dtype=torch.long, device=device))
    return score_hypotheses(terms, hyps, alpha, tau).cpu().numpy()


class PairSolver:
    """Cached terms and hypotheses of one pair, their tensors on ``device``; :meth:`solve`
    re-scores for any alpha/tau and hands its result back as CPU arrays."""

    def __init__(self, source: NeuralMesh, reference: NeuralMesh, config: AlignConfig = AlignConfig(), device: torch.device | str = "cpu"):
        self.source, self.reference, self.config = source.sequence, reference.sequence, config
        self.terms = pair_terms(source, reference, config.vertex_distance, device)
        self._hypotheses: Hypotheses | None = make_hypotheses(self.terms, config)

    @property
    def hypotheses(self) -> Hypotheses:
        """The RANSAC and geometric hypotheses with their neighbours (built again after :meth:`release`)."""
        if self._hypotheses is None:
            self._hypotheses = make_hypotheses(self.terms, self.config)
        return self._hypotheses

    def release(self) -> None:
        """Drop the hypotheses, most of the solver's memory (about 9 MB of 1024 hypotheses for
        500-face meshes, against 0.3 MB of pair terms); :meth:`score` does not need them, a later
        :meth:`solve` rebuilds them (the same seed: the same hypotheses)."""
        self._hypotheses = None

    def score(self, reference_from_source: np.ndarray, alpha: float | None = None, tau: float | None = None) -> np.ndarray:
        """(N,) the weighted loss of any world similarities (N, 4, 4) reference <- source, as
        :meth:`solve` scores its own hypotheses (the pair's alpha/tau unless given)."""
        return score_transforms(self.terms, reference_from_source, self.config.alpha if alpha is None else alpha,
                                self.config.tau if tau is None else tau)

    def solve(self, alpha: float | None = None, tau: float | None = None, refine_best: bool | None = None) -> PairAlignment:
        changes = {k: v for k, v in (("alpha", alpha), ("tau", tau), ("refine", refine_best)) if v is not None}
        config = replace(self.config, **changes)
        terms, hyps = self.terms, self.hypotheses
        losses = score_hypotheses(terms, hyps, config.alpha, config.tau)
        best = int(argmin_stable_torch(losses, FLOAT32_RTOL))  # near-equal hypotheses: the lowest index
        R, t, s = hyps.rotation[best], hyps.translation[best], hyps.scale[best]
        loss, origin = float(losses[best]), ORIGINS[int(hyps.origin[best])]
        if config.refine:
            R2, t2, s2, loss2 = refine(terms, R, t, s, config)
            if loss2 < loss:
                R, t, s, loss, origin = R2, t2, s2, loss2, "refined"
        logits = correspondence_logits(terms, hyps.nn_source[best : best + 1], hyps.nn_reference[best : best + 1], config.tau)[0]
        Vs, Vr = len(terms.source), len(terms.reference)
        w = CorrespondenceWeights.split(torch.nan_to_num(torch.softmax(logits, 0), nan=0.0), Vs, Vr)
        count = (Vs + Vr) * 2  # correspondences in all: a weight x count is 1 on average
        index_s, index_r = torch.arange(Vs, device=losses.device), torch.arange(Vr, device=losses.device)
        pairs = torch.cat([torch.stack([index_s, terms.psi_source], 1), torch.stack([terms.psi_reference, index_r], 1)])
        pair_w = torch.cat([w.appearance_source, w.appearance_reference])
        keep = (pairs >= 0).all(1)

        def cpu(x: torch.Tensor) -> np.ndarray:
            return x.cpu().numpy()

        return PairAlignment(
            source=self.source,
            reference=self.reference,
            reference_from_source=to_world(terms, R, t, s),
            loss=loss,
            origin=origin,
            losses=cpu(losses),
            correspondences=cpu(pairs[keep]),
            correspondence_weights=cpu(pair_w[keep]),
            weights_source=cpu(w.appearance_source * count),
            weights_reference=cpu(w.appearance_reference * count),
            geometric_weights_source=cpu(w.geometric_source * count),
            geometric_weights_reference=cpu(w.geometric_reference * count),
        )


def align_pair(source: NeuralMesh, reference: NeuralMesh, config: AlignConfig = AlignConfig(),
               device: torch.device | str = "cpu") -> PairAlignment:
    """Align ``source`` onto ``reference``: the transform, its loss, weights and correspondences."""
    return PairSolver(source, reference, config, device).solve()
