"""Solving a category's pairs: pair solvers built on demand (:class:`LazySolvers`), every loss
variant of every pair through an optional cache (:func:`variant_pairwise`), and the pairs' loss at
given transforms for the repair (:func:`pair_loss_of`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

from uns_pose.align.config import AlignConfig
from uns_pose.align.distances import pair_terms
from uns_pose.align.graph import aligned_pairs
from uns_pose.align.ransac import PairSolver, score_transforms
from uns_pose.align.repair import PairLoss, PairLosses
from uns_pose.features.neural_mesh import NeuralMesh
from uns_pose.progress import RunProgress, run_progress

Meshes = list[NeuralMesh] | Mapping[str, NeuralMesh]
"""A category's neural meshes: a list, or {sequence: mesh} such as
:class:`uns_pose.features.neural_mesh.NeuralMeshFiles`, which reads them as the pairs need them."""


def by_sequence(meshes: Meshes) -> Mapping[str, NeuralMesh]:
    """{sequence: mesh} of a list, or the mapping itself (a lazy one stays lazy)."""
    return meshes if isinstance(meshes, Mapping) else {m.sequence: m for m in meshes}


class PairCache(Protocol):
    """Pair results kept between runs (the stage keeps them on disk), so a stopped alignment
    resumes without solving again the pairs it had solved."""

    def get(self, source: str, reference: str, alpha: float, tau: float) -> tuple[np.ndarray, float] | None: ...

    def put(self, source: str, reference: str, alpha: float, tau: float, reference_from_source: np.ndarray, loss: float) -> None: ...


class PairTasks(Protocol):
    """Pair work run elsewhere than in this process (Ray tasks): the pairs are solved into the
    :class:`PairCache` before they are read, and the repair's pair losses computed there too.
    An in-process run has none; then the solvers built here do both and keep their pair terms."""

    def solve(self, pairs: list[tuple[str, str]], candidates: list[tuple[float, float]]) -> None:
        """Every (source, reference) of ``pairs`` solved into the cache at each (alpha, tau) of ``candidates``."""
        ...

    def score(self, requests: list[tuple[str, str, np.ndarray]], alpha: float, tau: float) -> list[np.ndarray]:
        """[(N,) loss of each request's pair at its transforms (N, 4, 4) target <- source]."""
        ...


class LazySolvers(Mapping):
    """{(source, reference): PairSolver} for every pair i < j of ``meshes`` (or only those with one
    of ``anchors``), each built on first use (the expensive, alpha/tau-free part): pairs answered
    by a :class:`PairCache` never build one. :meth:`release` drops a solver's hypotheses once its
    variants are solved, so memory grows by the pair terms only (about 0.3 MB a pair for 500-face
    meshes) while the repair's category loss can still score any transform with them."""

    def __init__(self, meshes: Meshes, config: AlignConfig, anchors: list[str] | None = None, device: torch.device | str = "cpu"):
        self.meshes = by_sequence(meshes)
        self.config, self.device = config, device
        self.pairs = aligned_pairs(list(self.meshes), anchors)
        self._pair_set = set(self.pairs)
        self.built: dict = {}

    def __contains__(self, pair) -> bool:  # only the pairs i < j: the Mapping default would build any key
        return pair in self._pair_set

    def __getitem__(self, pair):
        if pair not in self._pair_set:
            raise KeyError(pair)
        if pair not in self.built:
            self.built[pair] = PairSolver(self.meshes[pair[0]], self.meshes[pair[1]], self.config, self.device)
        return self.built[pair]

    def extend(self, pairs: list[tuple[str, str]]) -> None:
        """Allow ``pairs`` too (the second round of anchors); their solvers are built on first use."""
        self.pairs += [p for p in pairs if p not in self._pair_set]
        self._pair_set.update(pairs)

    def release(self, pair) -> None:
        """Drop the hypotheses of ``pair``'s solver, if one was built."""
        if pair in self.built:
            self.built[pair].release()

    def __iter__(self):
        return iter(self.pairs)

    def __len__(self) -> int:
        return len(self.pairs)


def solve_variants(solver: PairSolver, candidates: list[tuple[float, float]], refine: bool) -> list[tuple[float, float, np.ndarray, float]]:
    """[(alpha, tau, reference_from_source (4, 4), loss)] of one pair's solver at every variant."""
    out = []
    for alpha, tau in candidates:
        result = solver.solve(alpha=alpha, tau=tau, refine_best=refine)
        out.append((alpha, tau, result.reference_from_source, float(result.loss)))
    return out


def variant_pairwise(solvers: Mapping, candidates: list[tuple[float, float]], refine: bool, *, cache: PairCache | None = None,
                     progress: bool | RunProgress = False, release: bool = False,
                     pairs: list[tuple[str, str]] | None = None) -> dict[tuple[float, float], tuple[dict, dict]]:
    """For every (alpha, tau) of ``candidates``, all ordered-pair transforms and losses from the
    solvers of ``pairs`` (i, j), i < j (default: every pair of ``solvers``) or the cache:
    {(alpha, tau): (transforms, losses)}. Pair by pair, every variant the cache lacks from one
    solver; with ``release`` (a :class:`LazySolvers` built for this run) its hypotheses are dropped afterwards."""
    out = {v: ({}, {}) for v in candidates}
    pairs = list(solvers) if pairs is None else pairs
    with run_progress(progress, f"align pairs ({len(candidates)} variant(s))") as bar:
        bar.stage("pairs", len(pairs))
        for src, ref in pairs:
            hits = {v: None if cache is None else cache.get(src, ref, *v) for v in candidates}
            missing = [v for v, hit in hits.items() if hit is None]
            if missing:
                for alpha, tau, T, loss in solve_variants(solvers[(src, ref)], missing, refine):
                    hits[(alpha, tau)] = T, loss
                    if cache is not None:
                        cache.put(src, ref, alpha, tau, T, loss)
                if release:
                    solvers.release((src, ref))
            for v, (T, loss) in hits.items():
                transforms, losses = out[v]
                transforms[(ref, src)] = T
                transforms[(src, ref)] = np.linalg.inv(T)
                losses[(ref, src)] = losses[(src, ref)] = loss
            bar.tick("pairs")
    return out


def pairwise_transforms(solvers: Mapping, alpha: float, tau: float, refine: bool, *, cache: PairCache | None = None,
                        progress: bool | RunProgress = False) -> tuple[dict, dict]:
    """All ordered-pair transforms and losses at one (alpha, tau) (:func:`variant_pairwise`)."""
    return variant_pairwise(solvers, [(alpha, tau)], refine, cache=cache, progress=progress)[(alpha, tau)]


def variant_candidates(config: AlignConfig, variants) -> list[tuple[float, float]]:
    """The (alpha, tau) variants a category is aligned with: config's first, then ``variants``."""
    return [(config.alpha, config.tau)] + [v for v in variants if v != (config.alpha, config.tau)]


def solve_pairs(meshes: Mapping, pairs: list[tuple[str, str]], config: AlignConfig, candidates: list[tuple[float, float]],
                device: torch.device | str = "cpu") -> list[tuple]:
    """Each pair (source, reference) solved at every (alpha, tau) of ``candidates``, its solver built
    once: [(source, reference, alpha, tau, reference_from_source (4, 4), loss)], as
    :func:`variant_pairwise` would compute them (the same seed, the same transforms)."""
    return [(src, ref, *row) for src, ref in pairs
            for row in solve_variants(PairSolver(meshes[src], meshes[ref], config, device), candidates, config.refine)]


def pair_loss_of(solvers: Mapping, alpha: float, tau: float, meshes: Mapping[str, NeuralMesh], config: AlignConfig = AlignConfig(),
                 device: torch.device | str = "cpu") -> PairLoss:
    """The :data:`uns_pose.align.repair.PairLoss` of the pairs' solvers (i < j; the other way round
    is inverted). Only pair terms are needed to score: a pair whose solver was never built (the
    pairs an executor solved into the cache, or with ``--pairs anchors`` two videos never aligned
    to each other) is scored from its terms alone, built from ``meshes`` on first use and kept for
    the alignment's lifetime (about 0.3 MB a pair, against about 9 MB for a solver's hypotheses)."""
    built = solvers.built if isinstance(solvers, LazySolvers) else None  # a plain dict holds every solver it names
    unaligned: dict = {}

    def terms_of(source: str, target: str):
        if (source, target) in solvers and (built is None or (source, target) in built):
            return solvers[(source, target)].terms
        if (source, target) not in unaligned:
            unaligned[(source, target)] = pair_terms(meshes[source], meshes[target], config.vertex_distance, device)
        return unaligned[(source, target)]

    def pair_loss(source: str, target: str, target_from_source: np.ndarray) -> np.ndarray:
        if scored_reversed(solvers, source, target):
            return score_transforms(terms_of(target, source), np.linalg.inv(target_from_source), alpha, tau)
        return score_transforms(terms_of(source, target), target_from_source, alpha, tau)

    return pair_loss


def scored_reversed(solvers: Mapping, source: str, target: str) -> bool:
    """Whether the pair (source, target) is scored as its solver's pair (target, source), the
    transforms inverted: the loss is not symmetric, so every scorer must turn a pair the same way."""
    return (source, target) not in solvers and (target, source) in solvers


def oriented_pair_losses(score_pairs: Callable, solvers: Mapping, alpha: float, tau: float) -> PairLosses:
    """``score_pairs`` at (alpha, tau) as :data:`PairLosses`, each pair scored the way round
    :func:`pair_loss_of` scores it (as the solver's pair, the transforms inverted), so an
    executor's losses are the ones this process would compute."""

    def pair_losses(requests: list[tuple[str, str, np.ndarray]]) -> list[np.ndarray]:
        return score_pairs([(t, s, np.linalg.inv(T)) if scored_reversed(solvers, s, t) else (s, t, T) for s, t, T in requests], alpha, tau)

    return pair_losses


def build_solvers(meshes: Meshes, config: AlignConfig, *, progress: bool = True, device: torch.device | str = "cpu") -> dict:
    """{(source, reference): PairSolver} for every pair i < j (the expensive, alpha/tau-free part).
    A pair that cannot be aligned (no overlap) raises UnsPoseError naming both videos."""
    lazy = LazySolvers(meshes, config, device=device)
    return {pair: lazy[pair] for pair in tqdm(lazy, desc="pair solvers", unit="pair", disable=not progress)}
