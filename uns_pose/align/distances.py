"""Transform-independent parts of the alignment loss (paper §3.2): vertex feature distances,
appearance nearest neighbours psi, 3D cyclic distances, and the cyclic weights.

All 3D quantities are in *normalised* coordinates (each mesh centred and divided by its
diameter), so distances are fractions of a diameter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from uns_pose.choice import FLOAT32_RTOL, argmin_stable_torch
from uns_pose.errors import UnsPoseError
from uns_pose.features.neural_mesh import NeuralMesh
from uns_pose.geometry.transforms import diameter


def vertex_feature_distances(features_a: torch.Tensor, valid_a: torch.Tensor, features_b: torch.Tensor, valid_b: torch.Tensor,
                             mode: str = "mean_min") -> torch.Tensor:
    """Distance between the view-feature sets of every vertex pair.

    Args:
        features_a: (Va, M, D) view features; valid_a: (Va, M) bool. Same for b.
        mode: ``mean_min`` — 0.5 (mean_k min_l |f_ak - f_bl| + mean_l min_k |f_ak - f_bl|);
            ``min_min`` — min_{k,l} |f_ak - f_bl|.
    Returns:
        (Va, Vb) distances; ``inf`` where either vertex has no view.
    """
    Va, M, D = features_a.shape
    Vb, N, _ = features_b.shape
    if mode not in ("mean_min", "min_min"):
        raise UnsPoseError(f"vertex_distance {mode!r}: expected 'mean_min' or 'min_min'")
    # Views without a feature are moved far away (a's and b's to opposite corners) so no minimum
    # picks them, instead of masking the (Va, M, N, Vb) matrix; b is laid out view-major so both
    # minima reduce over an outer axis (a strided reduction over the innermost 16 views is 6x slower).
    far = 1e4
    fa = torch.where(valid_a[..., None], features_a.float(), far).reshape(Va * M, D)
    fb = torch.where(valid_b[..., None], features_b.float(), -far).transpose(0, 1).reshape(N * Vb, D)
    # torch.cdist's own expansion |a|^2 + |b|^2 - 2 a.b as one product of padded vectors, so every
    # squared distance is bit for bit cdist's; blocks of a-vertices that stay in cache are reduced
    # as they come (the whole matrix is 65 MB for 250 x 250 vertices of 16 views), and the square
    # root is taken of the minima only (monotone and correctly rounded: the same values).
    norm_a, norm_b = fa.pow(2).sum(-1, keepdim=True), fb.pow(2).sum(-1, keepdim=True)
    left = torch.cat([fa.mul(-2), norm_a, torch.ones_like(norm_a)], -1)
    right = torch.cat([fb, torch.ones_like(norm_b), norm_b], -1).T.contiguous()
    step = max(1, (1 << 19) // (M * N * Vb))  # a-vertices per block: about 2 MB of float32, an L2's worth
    seen = valid_a.any(1)[:, None] & valid_b.any(1)[None, :]
    inf = torch.tensor(float("inf"), device=fa.device)
    if mode == "min_min":
        nearest = torch.cat([(left[i * M : (i + step) * M] @ right).view(-1, M, N, Vb).amin(dim=(1, 2))
                             for i in range(0, Va, step)]).clamp_min_(0).sqrt_()
        return torch.where(seen, nearest, inf)
    a_to_b = fa.new_empty(Va, M, Vb)  # nearest b-view for each a-view (squared, then the distance)
    b_to_a = fa.new_empty(Va, N, Vb)
    for i in range(0, Va, step):
        block = (left[i * M : (i + step) * M] @ right).view(-1, M, N, Vb)
        torch.amin(block, 2, out=a_to_b[i : i + step])
        torch.amin(block, 1, out=b_to_a[i : i + step])
    a_to_b.clamp_min_(0).sqrt_()
    b_to_a.clamp_min_(0).sqrt_()
    count_a = valid_a.sum(1).clamp(min=1).float()[:, None]
    count_b = valid_b.sum(1).clamp(min=1).float()[None, :]
    mean_a = torch.where(valid_a[:, :, None], a_to_b, 0.0).sum(1) / count_a
    mean_b = torch.where(valid_b.T[None, :, :], b_to_a, 0.0).sum(1) / count_b
    return torch.where(seen, 0.5 * (mean_a + mean_b), inf)


@dataclass(kw_only=True, frozen=True)
class PairTerms:
    """What a pair needs that does not depend on the transform.

    Attributes:
        source, reference: (Vs, 3), (Vr, 3) normalised vertices (centred, divided by the diameter).
        psi_source: (Vs,) appearance nearest neighbour in the reference of each source vertex (-1: unseen).
        psi_reference: (Vr,) the same for reference vertices.
        cyclic_source, cyclic_reference: (Vs,), (Vr,) 3D cyclic distances (normalised units; inf: unseen).
        normalise_source, normalise_reference: (4, 4) maps world -> normalised coordinates.
    """

    source: torch.Tensor
    reference: torch.Tensor
    psi_source: torch.Tensor
    psi_reference: torch.Tensor
    cyclic_source: torch.Tensor
    cyclic_reference: torch.Tensor
    normalise_source: np.ndarray
    normalise_reference: np.ndarray


def normaliser(vertices: np.ndarray) -> np.ndarray:
    """(4, 4) similarity that centres ``vertices`` (V, 3) on their mean and divides by the diameter."""
    extent = diameter(vertices)
    if not np.isfinite(extent) or extent <= 0:
        raise UnsPoseError("mesh has zero extent; expected at least 4 distinct vertices")
    N = np.eye(4) / extent
    N[3, 3] = 1.0
    N[:3, 3] = -vertices.mean(0) / extent
    return N


def pair_terms(source: NeuralMesh, reference: NeuralMesh, mode: str = "mean_min", device: torch.device | str = "cpu") -> PairTerms:
    """Compute the transform-independent terms of aligning ``source`` onto ``reference`` (tensors on ``device``)."""
    for mesh in (source, reference):
        if len(mesh.vertices) < 4:
            raise UnsPoseError(f"sequence {mesh.sequence}: mesh has {len(mesh.vertices)} vertices, expected at least 4")
        if not mesh.seen.any():
            raise UnsPoseError(f"sequence {mesh.sequence}: no vertex was seen in any frame")
        if not np.isfinite(mesh.features[mesh.valid].astype(np.float32)).all():
            raise UnsPoseError(f"sequence {mesh.sequence}: NaN or inf in the vertex features")
    Ns, Nr = normaliser(source.vertices), normaliser(reference.vertices)
    vs = torch.tensor(source.vertices @ Ns[:3, :3].T + Ns[:3, 3], dtype=torch.float32, device=device)
    vr = torch.tensor(reference.vertices @ Nr[:3, :3].T + Nr[:3, 3], dtype=torch.float32, device=device)
    # torch.tensor copies: a mesh handed back by a Ray task holds read-only arrays of the object store.
    arrays = ((source.features, torch.float32), (source.valid, torch.bool),
              (reference.features, torch.float32), (reference.valid, torch.bool))
    dist = vertex_feature_distances(*(torch.tensor(a, dtype=dtype, device=device) for a, dtype in arrays), mode)
    finite = torch.isfinite(dist)
    if not finite.any():
        raise UnsPoseError(f"pair {source.sequence} -> {reference.sequence}: no overlap (no vertex pair has features on both sides)")
    # Appearance neighbours within the float32 tolerance of the nearest: the lowest vertex index.
    psi_s = torch.where(finite.any(1), argmin_stable_torch(dist, FLOAT32_RTOL, 1), -1)
    psi_r = torch.where(finite.any(0), argmin_stable_torch(dist, FLOAT32_RTOL, 0), -1)
    # Cyclic distance: i -> psi(i) = j -> psi(j) = i'; |v_i - v_i'| measured in i's own mesh.
    inf = torch.tensor(float("inf"), device=device)
    back_s = psi_r[psi_s.clamp(min=0)]
    cyc_s = torch.where((psi_s >= 0) & (back_s >= 0), (vs - vs[back_s.clamp(min=0)]).norm(dim=1), inf)
    back_r = psi_s[psi_r.clamp(min=0)]
    cyc_r = torch.where((psi_r >= 0) & (back_r >= 0), (vr - vr[back_r.clamp(min=0)]).norm(dim=1), inf)
    return PairTerms(
        source=vs,
        reference=vr,
        psi_source=psi_s,
        psi_reference=psi_r,
        cyclic_source=cyc_s,
        cyclic_reference=cyc_r,
        normalise_source=Ns,
        normalise_reference=Nr,
    )


def validity(cyclic_i: torch.Tensor, cyclic_j: torch.Tensor, tau: float) -> torch.Tensor:
    """rho(i, j) = -(d_cyc(i) + d_cyc(j)) / (2 tau (D_s + D_r)); with normalised meshes D_s = D_r = 1.
    ``inf`` tau gives zeros (uniform weights); unseen vertices give -inf."""
    total = cyclic_i + cyclic_j
    if np.isinf(tau):
        return torch.where(torch.isfinite(total), torch.zeros_like(total), torch.full_like(total, -float("inf")))
    return -total / (2.0 * tau * 2.0)
