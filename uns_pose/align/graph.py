"""The rotation graph of a category: videos as nodes, solved pairs as edges carrying transforms.
Paths through it, the reference choice by cycle consistency, the consensus of paths and its
synchronisation, anchors and their second round: pure functions of ``pairwise``
({(target, source): (4, 4) target_from_source}) and the video names."""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np

from uns_pose.choice import FLOAT64_RTOL, argmin_stable, lower, order_stable, tied
from uns_pose.errors import UnsPoseError
from uns_pose.geometry.transforms import rotation_angle_deg, rotation_of

ANGLE_RANGE = 180.0
"""The range of a rotation angle (degrees): the scale of the tolerance of a mean or median of angles."""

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
    anchor_set = set(anchors)
    return [(a, b) for a, b in combinations(names, 2) if a in anchor_set or b in anchor_set]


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
    it ends, when a sweep moves nothing (or after ``sweeps``); moving all videos at once can cycle."""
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
    right one."""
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


def disagreement(pairwise: dict, names: list[str], reference: str, reference_from_source: dict[str, np.ndarray]) -> dict[str, float]:
    """{source: median angle (degrees) between its transform ``reference_from_source[s]`` and all paths r <- (k <-) s}."""
    out = {}
    for s in names:
        if s == reference:
            out[s] = 0.0
            continue
        candidates = paths(pairwise, names, reference, s)
        out[s] = float(np.median(rotation_angle_deg(rotation_of(reference_from_source[s])[None], rotation_of(np.stack(candidates)))))
    return out


def anchors_with_reference(names: list[str], anchors: list[str] | None, reference: str | None) -> list[str] | None:
    """The anchors among ``names`` (in their order), a forced ``reference`` joining them; None: all pairs."""
    if anchors is None:
        return None
    wanted = set(anchors) | ({reference} if reference else set())
    kept = [a for a in names if a in wanted]
    if not kept:
        raise UnsPoseError(f"anchors: none of them is among the aligned videos ({', '.join(names)})")
    return kept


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


