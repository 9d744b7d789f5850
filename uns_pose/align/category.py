"""Category alignment: every video into one canonical frame with an automatic reference choice and
an unsupervised failure score per video.

All pairs are aligned once (i < j; j -> i is the inverse). A reference r is scored by the *cycle
inconsistency* of its alignments: for a source s, the median over the other videos k of the
angle between the direct rotation r <- s and the composition r <- k <- s. The reference with the
lowest mean inconsistency is chosen (no hand-picked reference), and each video's inconsistency
under it is its failure score (degrees; high = suspicious). Each video's final transform is the
consensus of the direct alignment and the two-step paths through the other videos, then
synchronised over every aligned pair (:func:`uns_pose.align.graph.synchronise`). The same criterion picks the loss
variant (alpha, tau) among a few candidates, because which one works depends on the features.

With ``anchors`` only the pairs with an anchor are aligned (N K instead of N (N - 1) / 2): the
reference is an anchor and the paths go through the anchors; a second round adds the videos most
consistent through the first anchors as anchors (:func:`uns_pose.align.graph.second_round_anchors`). Given the reference world's up, the
category's symmetry about it is estimated (:mod:`uns_pose.align.symmetry`) and the videos whose
failure score is an outlier are offered a repair (:mod:`uns_pose.align.repair`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import torch

from uns_pose.align.config import AlignConfig
from uns_pose.align.graph import (
    ANGLE_RANGE,
    aligned_pairs,
    anchors_with_reference,
    choose_reference,
    cycle_inconsistency,
    disagreement,
    paths,
    reference_ties,
    second_round_anchors,
    transforms_for_reference,
)
from uns_pose.align.repair import PairLoss, PairLosses, RepairConfig, repair_alignment
from uns_pose.align.solvers import (
    LazySolvers,
    Meshes,
    PairCache,
    PairTasks,
    by_sequence,
    oriented_pair_losses,
    pair_loss_of,
    variant_candidates,
    variant_pairwise,
)
from uns_pose.align.symmetry import SymmetryConfig, SymmetryEstimate, disagreement_modulo_symmetry, estimate_symmetry
from uns_pose.choice import FLOAT64_RTOL, tied
from uns_pose.errors import UnsPoseError
from uns_pose.progress import RunProgress

DEFAULT_VARIANTS = ((0.2, 0.01), (0.2, 0.1), (0.2, math.inf))
"""(alpha, tau) candidates for the automatic choice: the paper's weighting, a softer one, uniform weights.
Geometry alone (alpha = 0) is not a candidate: it cannot break a shape's symmetries, so its
alignments can be wrong yet cycle-consistent (all flipped alike), which fools the criterion."""
CONSENSUS_STAGE = "consensus and repair"
"""The progress stage of what follows the pairs: the variant and reference chosen, the transforms
synchronised, the symmetry estimated and the flagged videos repaired."""


@dataclass(kw_only=True, frozen=True)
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
    tasks: PairTasks | None = None,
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
        tasks: where pair work runs when not here (:class:`uns_pose.align.solvers.PairTasks`, the
            stage's Ray executor): the second round's pairs are solved into ``cache`` and the
            repair's pair losses scored there; default: here, pair by pair.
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
    if isinstance(progress, RunProgress):  # the caller's bar (the stage's, the page's) shows this step too
        progress.stage(CONSENSUS_STAGE, 1)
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
            if tasks is not None:
                tasks.solve(more, [(alpha, tau)])
            if built_here:
                solvers.extend(more)
            elif not all(p in solvers for p in more):
                raise UnsPoseError(f"second round of anchors ({', '.join(joining)}): the given solvers lack {len(more)} of its pairs")
            extra = variant_pairwise(solvers, [(alpha, tau)], config.refine, cache=cache, progress=progress, release=built_here,
                                     pairs=more)[(alpha, tau)]
            pairwise, losses = pairwise | extra[0], losses | extra[1]
    reference_from_source = transforms_for_reference(pairwise, names, ref, consensus)
    failure = disagreement(pairwise, names, ref, reference_from_source)
    found, failure_symmetric, repairs, threshold = None, dict(failure), {}, math.inf
    if up is not None:
        repair_alpha = alpha if repair.alpha is None else repair.alpha
        found, reference_from_source, failure_symmetric, repairs, threshold = _symmetry_and_repair(
            pairwise, names, ref, reference_from_source, failure, up[ref] if isinstance(up, Mapping) else up, meshes[ref].vertices.mean(0),
            pair_loss_of(solvers, repair_alpha, tau, meshes, config, device), symmetry, repair,
            None if tasks is None else oriented_pair_losses(tasks.score, solvers, repair_alpha, tau))
    if isinstance(progress, RunProgress):
        progress.tick(CONSENSUS_STAGE)
    return CategoryAlignment(
        reference=ref,
        reference_from_source=reference_from_source,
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


def _symmetry_and_repair(pairwise: dict, names: list[str], reference: str, reference_from_source: dict, failure: dict, up: np.ndarray,
                         center: np.ndarray, pair_loss: PairLoss, symmetry: SymmetryConfig, repair: RepairConfig,
                         pair_losses: PairLosses | None = None):
    """The symmetry estimate, the failure scores modulo it, and the repair of the flagged videos
    (``failure`` is updated in place for the videos whose transform the repair replaced)."""
    others = [s for s in names if s != reference]
    source_paths = {s: paths(pairwise, names, reference, s) for s in others}
    found = estimate_symmetry({s: reference_from_source[s] for s in others}, source_paths, up, symmetry)
    failure_symmetric = {reference: 0.0} | disagreement_modulo_symmetry({s: reference_from_source[s] for s in others}, source_paths, found)
    reference_from_source, repairs, threshold = repair_alignment(
        reference_from_source,
        {s: failure_symmetric[s] for s in others},
        pairwise,
        reference,
        pair_loss,
        found.up,
        center,
        found.order,
        repair,
        pair_losses,
    )
    changed = [s for s, r in repairs.items() if r.changed]
    if changed:
        again = disagreement(pairwise, names, reference, reference_from_source)
        failure.update({s: again[s] for s in changed})
        failure_symmetric.update(
            disagreement_modulo_symmetry({s: reference_from_source[s] for s in changed}, {s: source_paths[s] for s in changed}, found)
        )
    return found, reference_from_source, failure_symmetric, repairs, threshold


