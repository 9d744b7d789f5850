"""Category alignment: every video into one canonical frame with an automatic reference choice and
an unsupervised failure score per video.

All pairs are aligned once (i < j; j -> i is the inverse). A reference r is scored by the *cycle
inconsistency* of its alignments: for a source s, the median over the other videos k of the
angle between the direct rotation r <- s and the composition r <- k <- s. The reference with the
lowest mean inconsistency is chosen (no hand-picked reference), and each video's inconsistency
under it is its failure score (degrees; high = suspicious). Each video's final transform is the
consensus of the direct alignment and the two-step paths through the other videos, then
synchronised over every aligned pair (:func:`synchronise`). The same criterion picks the loss
variant (alpha, tau) among a few candidates, because which one works depends on the features.

With ``anchors`` only the pairs with an anchor are aligned (N K instead of N (N - 1) / 2): the
reference is an anchor and the paths go through the anchors; a second round adds the videos most
consistent through the first anchors as anchors (:func:`second_round_anchors`). Given the reference world's up, the
category's symmetry about it is estimated (:mod:`uns_pose.align.symmetry`) and the videos whose
failure score is an outlier are offered a repair (:mod:`uns_pose.align.repair`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from itertools import combinations
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

from uns_pose.align.config import AlignConfig
from uns_pose.align.distances import pair_terms
from uns_pose.align.ransac import PairSolver, score_transforms
from uns_pose.align.repair import PairLoss, PairLosses, RepairConfig, repair_alignment
from uns_pose.align.symmetry import SymmetryConfig, SymmetryEstimate, disagreement_modulo_symmetry, estimate_symmetry
from uns_pose.choice import FLOAT64_RTOL, argmin_stable, lower, order_stable, tied
from uns_pose.errors import UnsPoseError
from uns_pose.features.neural_mesh import NeuralMesh
from uns_pose.geometry.transforms import rotation_angle_deg, rotation_of
from uns_pose.progress import RunProgress, run_progress

ANGLE_RANGE = 180.0
"""The range of a rotation angle (degrees): the scale of the tolerance of a mean or median of angles."""

DEFAULT_VARIANTS = ((0.2, 0.01), (0.2, 0.1), (0.2, math.inf))
"""(alpha, tau) candidates for the automatic choice: the paper's weighting, a softer one, uniform weights.
Geometry alone (alpha = 0) is not a candidate: it cannot break a shape's symmetries, so its
alignments can be wrong yet cycle-consistent (all flipped alike), which fools the criterion."""


@dataclass(frozen=True)
class CategoryAlignment:
    """Every video's transform into the reference's world (= the canonical frame).

    Attributes:
        reference: the chosen reference sequence.
        reference_from_source: {sequence: (4, 4)}; the reference maps to the identity.
        failure_score: {sequence: degrees of cycle inconsistency under the reference}.
        loss: {sequence: weighted loss of its alignment to the reference}.
        reference_scores: {candidate: mean cycle inconsistency (degrees)}.
        alpha, tau: the loss variant used; variant_scores: {(alpha, tau): best mean inconsistency}.
        pairwise: {(target, source): (4, 4) target_from_source} for every ordered pair.
    """

    reference: str
    reference_from_source: dict
    failure_score: dict
    loss: dict
    reference_scores: dict
    alpha: float
    tau: float
    variant_scores: dict = field(default_factory=dict)
    pairwise: dict = field(default_factory=dict)
    consensus: bool = True
    symmetry: SymmetryEstimate | None = None
    """The category's ambiguity about up (:mod:`uns_pose.align.symmetry`); None when no up was given."""
    failure_score_symmetric: dict = field(default_factory=dict)
    """{sequence: the failure score modulo the symmetry} (equal to ``failure_score`` for order 1)."""
    repairs: dict = field(default_factory=dict)
    """{flagged sequence: Repair} (:mod:`uns_pose.align.repair`): before and after, kept or replaced."""
    repair_threshold: float = math.inf
    """The flag threshold (degrees of failure score modulo symmetry) the category's own scores set."""
    ties: dict = field(default_factory=dict)
    """{"reference" | "variant": [the candidates within the tolerance of the best (:mod:`uns_pose.choice`),
    the chosen one first]}, for the choices that were ties; empty when none was."""

    @property
    def symmetry_order(self) -> float:
        """1, 2, 4 or math.inf (1 when no symmetry was estimated)."""
        return 1 if self.symmetry is None else self.symmetry.order


Meshes = list[NeuralMesh] | Mapping[str, NeuralMesh]
"""A category's neural meshes: a list, or {sequence: mesh} such as
:class:`uns_pose.features.neural_mesh.NeuralMeshFiles`, which reads them as the pairs need them."""


def by_sequence(meshes: Meshes) -> Mapping[str, NeuralMesh]:
    """{sequence: mesh} of a list, or the mapping itself (a lazy one stays lazy)."""
    return meshes if isinstance(meshes, Mapping) else {m.sequence: m for m in meshes}


def paths(pairwise: dict, names: list[str], reference: str, source: str) -> list[np.ndarray]:
    """The direct transform reference <- source, then every two-step path reference <- k <- source
    that the aligned pairs hold (all of them when every pair was aligned; through the anchors, or
    any video when source is an anchor, with ``--pairs anchors``)."""
    return [pairwise[(reference, source)]] + [
        pairwise[(reference, k)] @ pairwise[(k, source)] for k in names
        if k not in (reference, source) and (reference, k) in pairwise and (k, source) in pairwise
    ]


def hubs(pairwise: dict, names: list[str]) -> list[str]:
    """The videos aligned directly to every other one: every video with all pairs, the anchors with
    ``--pairs anchors`` (only they can be the reference)."""
    return [r for r in names if all((r, s) in pairwise for s in names if s != r)]


def anchor_pairs(names: list[str], anchors: list[str]) -> list[tuple[str, str]]:
    """The pairs (names[i], names[j]), i < j, with at least one anchor: N K - K (K + 1) / 2 of them."""
    chosen = set(anchors)
    return [(a, b) for a, b in combinations(names, 2) if a in chosen or b in chosen]


def aligned_pairs(names: list[str], anchors: list[str] | None) -> list[tuple[str, str]]:
    """The pairs a category aligns: every (names[i], names[j]), i < j, or those with an anchor."""
    return list(combinations(names, 2)) if anchors is None else anchor_pairs(names, anchors)


def choose_anchors(quality: dict[str, float], k: int) -> list[str]:
    """The ``k`` videos of highest ``quality`` (label-free: e.g. the viewpoint coverage of filter
    rule c, so the anchors are the best-observed objects); ties by name."""
    return sorted(quality, key=lambda s: (-quality[s], s))[:k]


def consistency_through_anchors(pairwise: dict, names: list[str], anchors: list[str]) -> dict[str, float]:
    """{video: mean over anchors a of median_b angle(R_{v<-a}, R_{v<-b} R_{b<-a})} (degrees) over
    the other anchors b: how well each video would serve as an anchor, from the pairs with the
    anchors alone (inf where fewer than two other anchors give a path)."""
    out = {}
    for v in names:
        per_anchor = []
        for a in anchors:
            via = [pairwise[(v, b)] @ pairwise[(b, a)] for b in anchors if b not in (a, v)]
            if a != v and via:
                per_anchor.append(np.median(rotation_angle_deg(rotation_of(pairwise[(v, a)])[None], rotation_of(np.stack(via)))))
        out[v] = float(np.mean(per_anchor)) if len(per_anchor) >= 2 else math.inf
    return out


def second_round_anchors(pairwise: dict, names: list[str], anchors: list[str]) -> list[str]:
    """The videos that join ``anchors`` in the second round: of the len(anchors) videos most
    consistent through the first-round anchors (:func:`consistency_through_anchors`, ties within
    :data:`~uns_pose.choice.FLOAT64_RTOL` by name), those not yet anchors, in ``names`` order. Coverage picks well-observed videos, not
    well-aligning ones: on a generated 24-video category three of its 8 anchors were among the 4
    least consistent references, and their pairs outvoted the right transform of 5 videos."""
    score = consistency_through_anchors(pairwise, names, anchors)
    ranked = sorted(v for v in names if math.isfinite(score[v]))
    best = {ranked[i] for i in order_stable([score[v] for v in ranked], FLOAT64_RTOL, ANGLE_RANGE)[: len(anchors)]}
    return [v for v in names if v in best and v not in anchors]


def cycle_inconsistency(pairwise: dict, names: list[str], reference: str) -> dict[str, float]:
    """{source: median_k angle(R_{r<-s}, R_{r<-k} R_{k<-s})} for every source != reference."""
    out = {}
    for s in names:
        if s == reference:
            continue
        direct, *via = paths(pairwise, names, reference, s)
        out[s] = float(np.median(rotation_angle_deg(rotation_of(direct)[None], rotation_of(np.stack(via))))) if via else 0.0
    return out


def consensus_transforms(pairwise: dict, names: list[str], reference: str, cap_deg: float = 60.0) -> dict[str, np.ndarray]:
    """{source: reference_from_source} by a robust consensus of paths: among the direct transform
    and every two-step path r <- k <- s, the one whose rotation is closest to the others (sum of
    angles capped at ``cap_deg``, so a few wrong paths cannot drag it) — a light-weight rotation
    synchronisation that repairs a flipped pairwise alignment when most paths agree."""
    out = {reference: np.eye(4)}
    for s in names:
        if s == reference:
            continue
        candidates = paths(pairwise, names, reference, s)
        R = rotation_of(np.stack(candidates))
        cost = np.minimum(rotation_angle_deg(R[:, None], R[None, :]), cap_deg).sum(1)
        out[s] = candidates[argmin_stable(cost, FLOAT64_RTOL, len(candidates) * cap_deg)]  # ties: the direct transform, then names' order
    return out


def synchronisation_cost(pairwise: dict, transforms: dict[str, np.ndarray], cap_deg: float = 60.0) -> float:
    """Sum over the aligned pairs (each direction once) of min(angle(T_u P_{u<-v}, T_v), ``cap_deg``):
    how far ``transforms`` {video: reference_from_video} are from agreeing with every pair, each
    wrong pair counting at most ``cap_deg`` (degrees)."""
    keys = [(u, v) for u, v in pairwise if u < v]
    if not keys:
        return 0.0
    moved = rotation_of(np.stack([transforms[u] @ pairwise[(u, v)] for u, v in keys]))
    return float(np.minimum(rotation_angle_deg(moved, rotation_of(np.stack([transforms[v] for _, v in keys]))), cap_deg).sum())


def synchronise(pairwise: dict, names: list[str], reference: str, start: dict[str, np.ndarray], cap_deg: float = 60.0,
                sweeps: int = 100) -> dict[str, np.ndarray]:
    """{source: reference_from_source} by rotation synchronisation over the whole graph of aligned
    pairs, from ``start``: in turn, each video (the reference stays the identity) moves to the one
    of T_u P_{u<-v}, over the videos u it was aligned to, whose rotation is closest to the others'
    (sum of angles capped at ``cap_deg``), when that is strictly closer than its current transform.
    The two-step paths see a video's pairs with the reference only; this lets every pair vote,
    which matters when the pairs are sparse (``--pairs anchors``: a video's transform through an
    anchor whose own transform was repaired). Every move lowers :func:`synchronisation_cost`, so
    it ends, when a sweep moves nothing (or after ``sweeps``); moving all videos at once from the
    previous sweep's transforms, as this did before, can cycle: on the sample's mug with 8 anchors
    it alternated between two states (Acc30 63.6 and 72.7) whose costs, 3975 and 4059, are both
    above that of the right one (3552, Acc30 100)."""
    neighbours = {v: [u for u in names if u != v and (u, v) in pairwise] for v in names}
    current = dict(start)
    current[reference] = np.eye(4)
    for _ in range(sweeps):
        moved = False
        for v in names:
            if v == reference or not neighbours[v]:
                continue
            votes = [current[u] @ pairwise[(u, v)] for u in neighbours[v]]
            candidates = rotation_of(np.stack([current[v]] + votes))
            cost = np.minimum(rotation_angle_deg(candidates[:, None], candidates[None, 1:]), cap_deg).sum(1)
            scale = len(votes) * cap_deg
            best = argmin_stable(cost, FLOAT64_RTOL, scale)  # the current transform first: it stays on a tie
            if best > 0 and lower(cost[best], cost[0], FLOAT64_RTOL, scale):
                current[v], moved = votes[best - 1], True
        if not moved:
            break
    return current


def synchronised_transforms(pairwise: dict, names: list[str], reference: str, cap_deg: float = 60.0) -> dict[str, np.ndarray]:
    """{source: reference_from_source}: :func:`synchronise` from the consensus of paths through each
    video aligned to all others (:func:`hubs`; the reference's own consensus first), each re-expressed
    relative to the reference, keeping the result of lowest :func:`synchronisation_cost` (ties: the
    earlier start). One start descends to the nearest agreement; near-symmetric objects, whose pairs
    disagree about a turn, have several, and the consensus through another hub often starts in the
    right one (the sample's mug: 8 anchors 72.7 -> 100 Acc30, every pair 100 as before)."""
    best = None
    for hub in [reference] + [h for h in hubs(pairwise, names) if h != reference]:
        through = consensus_transforms(pairwise, names, hub, cap_deg)
        rebase = np.linalg.inv(through[reference])
        result = synchronise(pairwise, names, reference, {v: rebase @ through[v] for v in names}, cap_deg)
        cost = synchronisation_cost(pairwise, result, cap_deg)
        if best is None or lower(cost, best[0], FLOAT64_RTOL, len(pairwise) / 2 * cap_deg):
            best = (cost, result)
    return best[1]


def transforms_for_reference(pairwise: dict, names: list[str], reference: str, consensus: bool = True) -> dict[str, np.ndarray]:
    """{source: reference_from_source} for any reference: the consensus of paths refined by
    synchronisation over all aligned pairs (:func:`synchronised_transforms`), or the direct pairs."""
    if consensus:
        return synchronised_transforms(pairwise, names, reference)
    return {s: (np.eye(4) if s == reference else pairwise[(reference, s)]) for s in names}


def disagreement(pairwise: dict, names: list[str], reference: str, chosen: dict[str, np.ndarray]) -> dict[str, float]:
    """{source: median angle (degrees) between its chosen transform and all paths r <- (k <-) s}."""
    out = {}
    for s in names:
        if s == reference:
            out[s] = 0.0
            continue
        candidates = paths(pairwise, names, reference, s)
        out[s] = float(np.median(rotation_angle_deg(rotation_of(chosen[s])[None], rotation_of(np.stack(candidates)))))
    return out


class PairCache(Protocol):
    """Pair results kept between runs (the stage keeps them on disk), so a stopped alignment
    resumes without solving again the pairs it had solved."""

    def get(self, source: str, reference: str, alpha: float, tau: float) -> tuple[np.ndarray, float] | None: ...

    def put(self, source: str, reference: str, alpha: float, tau: float, reference_from_source: np.ndarray, loss: float) -> None: ...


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


def anchors_with_reference(names: list[str], anchors: list[str] | None, reference: str | None) -> list[str] | None:
    """The anchors among ``names`` (in their order), a forced ``reference`` joining them; None: all pairs."""
    if anchors is None:
        return None
    wanted = set(anchors) | ({reference} if reference else set())
    kept = [a for a in names if a in wanted]
    if not kept:
        raise UnsPoseError(f"anchors: none of them is among the aligned videos ({', '.join(names)})")
    return kept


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


def choose_reference(pairwise: dict, names: list[str]) -> tuple[str, dict[str, float]]:
    """The video whose alignments are the most cycle-consistent, and every candidate's mean
    inconsistency (degrees); candidates within :data:`~uns_pose.choice.FLOAT64_RTOL` of the
    lowest tie (:func:`reference_ties`), and a tie goes to the first name in sorted order."""
    scores = {r: float(np.mean(list(cycle_inconsistency(pairwise, names, r).values()))) for r in hubs(pairwise, names)}
    return reference_ties(scores)[0], scores


def reference_ties(scores: dict[str, float]) -> list[str]:
    """The candidates (sorted by name) whose mean inconsistency (degrees) is within the tolerance
    of the lowest: the first is the reference; more than one means the choice was a tie."""
    candidates = sorted(scores)
    return [candidates[i] for i in tied([scores[r] for r in candidates], FLOAT64_RTOL, ANGLE_RANGE)]


def describe_tie(choice: str, candidates: list[str]) -> str:
    """One line for a tied choice of :attr:`CategoryAlignment.ties` (the table, the inspector)."""
    return (f"the {choice} {candidates[0]} was chosen by its fixed order (names sorted; the configured variant first) among "
            f"{', '.join(candidates)}, whose scores are equal within the tolerance of uns_pose.choice")


def align_category(
    meshes: Meshes,
    config: AlignConfig = AlignConfig(),
    *,
    variants=DEFAULT_VARIANTS,
    reference: str | None = None,
    consensus: bool = True,
    progress: bool | RunProgress = True,
    solvers: Mapping | None = None,
    cache: PairCache | None = None,
    anchors: list[str] | None = None,
    up: np.ndarray | None = None,
    symmetry: SymmetryConfig = SymmetryConfig(),
    repair: RepairConfig = RepairConfig(),
    device: torch.device | str = "cpu",
    anchor_rounds: int = 2,
    before_solving: Callable[[list[tuple[str, str]], list[tuple[float, float]]], None] | None = None,
    score_pairs: Callable[[list[tuple[str, str, np.ndarray]], float, float], list[np.ndarray]] | None = None,
) -> CategoryAlignment:
    """Align all ``meshes`` (>= 2; a list, or {sequence: mesh} read as the pairs need them) into one frame.

    Args:
        config: pairwise settings; its (alpha, tau) is one of the candidates.
        variants: (alpha, tau) candidates chosen among by cycle consistency; ``()`` uses config's only.
        reference: force this reference instead of the automatic choice.
        consensus: each video's transform is the consensus of the paths through the other videos
            (:func:`consensus_transforms`) instead of its direct alignment to the reference.
        solvers: precomputed {(source, reference): PairSolver} to reuse (the viewer, the benchmark);
            default: built lazily, only for the pairs ``cache`` does not answer.
        cache: pair results of an earlier (possibly interrupted) run.
        anchors: align every video to these only (N K pairs instead of N (N - 1) / 2); the
            reference is the most cycle-consistent anchor, each video's paths go through the
            anchors. A forced ``reference`` joins them.
        anchor_rounds: 2: after the first round has chosen the variant and the reference, the
            videos most consistent through the anchors join them (:func:`second_round_anchors`;
            at most N K more pairs, solved at the chosen variant) before the transforms are
            synchronised; 1: the first round only.
        before_solving: called with the second round's pairs and its [(alpha, tau)] before they
            are read (the stage's Ray executor solves them into ``cache`` there).
        score_pairs: ``score_pairs(requests, alpha, tau)``, the repair's :data:`PairLosses` at that
            alpha and tau (the stage's Ray executor scores the check of the ambiguous turns' screen
            as tasks; default: here, pair by pair).
        up: (3,) up of the reference's world, for the symmetry estimate; the stage passes the mean
            image-up of each candidate reference's cameras as {sequence: (3,)}. With it, the videos
            the failure score flags are repaired (``repair``).
        device: where the solvers built here keep their tensors (:func:`uns_pose.devices.resolve_device`).
    """
    meshes = by_sequence(meshes)
    names = list(meshes)
    if len(names) < 2:
        raise UnsPoseError(f"{len(names)} video(s) to align; expected at least 2")
    if reference is not None and reference not in names:
        raise UnsPoseError(f"reference {reference!r} is not among the aligned videos: {', '.join(names)}")
    anchors = anchors_with_reference(names, anchors, reference)
    built_here = solvers is None
    if built_here:
        solvers = LazySolvers(meshes, config, anchors, device)
    candidates = variant_candidates(config, variants)
    pairs = aligned_pairs(names, anchors)
    by_variant = variant_pairwise(solvers, candidates, config.refine, cache=cache, progress=progress, release=built_here, pairs=pairs)
    chosen_by_variant, variant_scores = {}, {}
    for alpha, tau in candidates:
        pairwise, losses = by_variant[(alpha, tau)]
        ref, scores = (
            (reference, {reference: float(np.mean(list(cycle_inconsistency(pairwise, names, reference).values())))})
            if reference is not None
            else choose_reference(pairwise, names)
        )
        variant_scores[(alpha, tau)] = scores[ref]
        chosen_by_variant[(alpha, tau)] = ref, scores, pairwise, losses
    close = [candidates[i] for i in tied([variant_scores[v] for v in candidates], FLOAT64_RTOL, ANGLE_RANGE)]
    alpha, tau = close[0]  # a tie goes to the earlier candidate: config's own (alpha, tau) first
    ref, scores, pairwise, losses = chosen_by_variant[(alpha, tau)]
    ties = {"variant": [f"alpha={a:g} tau={t:g}" for a, t in close]} if len(close) > 1 else {}
    tied_references = reference_ties(scores)
    if reference is None and len(tied_references) > 1:
        ties["reference"] = tied_references
    if anchors is not None and anchor_rounds > 1:
        joining = second_round_anchors(pairwise, names, anchors)
        first = set(pairs)
        more = [p for p in aligned_pairs(names, anchors + joining) if p not in first]
        if more:
            if before_solving is not None:
                before_solving(more, [(alpha, tau)])
            if built_here:
                solvers.extend(more)
            elif not all(p in solvers for p in more):
                raise UnsPoseError(f"second round of anchors ({', '.join(joining)}): the given solvers lack {len(more)} of its pairs")
            extra = variant_pairwise(solvers, [(alpha, tau)], config.refine, cache=cache, progress=progress, release=built_here,
                                     pairs=more)[(alpha, tau)]
            pairwise, losses = pairwise | extra[0], losses | extra[1]
    chosen = transforms_for_reference(pairwise, names, ref, consensus)
    failure = disagreement(pairwise, names, ref, chosen)
    found, failure_symmetric, repairs, threshold = None, dict(failure), {}, math.inf
    if up is not None:
        repair_alpha = alpha if repair.alpha is None else repair.alpha
        found, chosen, failure_symmetric, repairs, threshold = _symmetry_and_repair(
            pairwise, names, ref, chosen, failure, up[ref] if isinstance(up, Mapping) else up, meshes[ref].vertices.mean(0),
            pair_loss_of(solvers, repair_alpha, tau, meshes, config, device), symmetry, repair,
            None if score_pairs is None else _oriented(score_pairs, solvers, repair_alpha, tau))
    return CategoryAlignment(
        reference=ref,
        reference_from_source=chosen,
        failure_score=failure,
        loss={s: (0.0 if s == ref else losses[(ref, s)]) for s in names},
        reference_scores=scores,
        alpha=alpha,
        tau=tau,
        variant_scores=variant_scores,
        pairwise=pairwise,
        consensus=consensus,
        symmetry=found,
        failure_score_symmetric=failure_symmetric,
        repairs=repairs,
        repair_threshold=threshold,
        ties=ties,
    )


def _oriented(score_pairs: Callable, solvers: Mapping, alpha: float, tau: float) -> PairLosses:
    """``score_pairs`` at (alpha, tau) as :data:`PairLosses`, each pair scored the way round
    :func:`pair_loss_of` scores it (as the solver's pair, the transforms inverted), so an
    executor's losses are the ones this process would compute."""

    def pair_losses(requests: list[tuple[str, str, np.ndarray]]) -> list[np.ndarray]:
        return score_pairs([(t, s, np.linalg.inv(T)) if scored_reversed(solvers, s, t) else (s, t, T) for s, t, T in requests], alpha, tau)

    return pair_losses


def _symmetry_and_repair(pairwise: dict, names: list[str], reference: str, chosen: dict, failure: dict, up: np.ndarray,
                         center: np.ndarray, pair_loss: PairLoss, symmetry: SymmetryConfig, repair: RepairConfig,
                         pair_losses: PairLosses | None = None):
    """The symmetry estimate, the failure scores modulo it, and the repair of the flagged videos
    (``failure`` is updated in place for the videos whose transform the repair replaced)."""
    others = [s for s in names if s != reference]
    source_paths = {s: paths(pairwise, names, reference, s) for s in others}
    found = estimate_symmetry({s: chosen[s] for s in others}, source_paths, up, symmetry)
    failure_symmetric = {reference: 0.0} | disagreement_modulo_symmetry({s: chosen[s] for s in others}, source_paths, found)
    chosen, repairs, threshold = repair_alignment(chosen, {s: failure_symmetric[s] for s in others}, pairwise, reference, pair_loss,
                                                  found.up, center, found.order, repair, pair_losses)
    changed = [s for s, r in repairs.items() if r.changed]
    if changed:
        again = disagreement(pairwise, names, reference, chosen)
        failure.update({s: again[s] for s in changed})
        failure_symmetric.update(disagreement_modulo_symmetry({s: chosen[s] for s in changed}, {s: source_paths[s] for s in changed},
                                                              found))
    return found, chosen, failure_symmetric, repairs, threshold


def build_solvers(meshes: Meshes, config: AlignConfig, *, progress: bool = True, device: torch.device | str = "cpu") -> dict:
    """{(source, reference): PairSolver} for every pair i < j (the expensive, alpha/tau-free part).
    A pair that cannot be aligned (no overlap) raises UnsPoseError naming both videos."""
    lazy = LazySolvers(meshes, config, device=device)
    return {pair: lazy[pair] for pair in tqdm(lazy, desc="pair solvers", unit="pair", disable=not progress)}
