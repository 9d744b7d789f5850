"""Label-free repair of the videos the failure score flags.

A video is flagged when its failure score (modulo the category's symmetry, so a mug's turns about
its axis are not failures) is an outlier of the category's own scores: above the median plus
``mad_factor`` robust standard deviations (1.4826 x the median absolute deviation). No label and
no fixed angle decides it.

For each flagged video the candidates are transforms the alignment already has — its direct
alignment to the reference and every path through another video — and the turns about up that
the category is ambiguous under (the half turn always: front and back are the usual confusion).
Each candidate C is scored by the paper's loss summed over the category instead of one pair:
sum over the trusted videos k (not flagged, or already repaired) of the loss of the pair (k, s)
at the transform k <- s that C implies, T_k^-1 C. The best candidate is adopted when it lowers
that sum by at least ``min_gain`` (a fraction); the search runs ``rounds`` times (the repaired
videos join the trusted ones for the second).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

PairLoss = Callable[[str, str, np.ndarray], np.ndarray]
"""``pair_loss(source, target, target_from_source (N, 4, 4)) -> (N,)``: the alignment loss of a pair at given transforms."""


@dataclass(frozen=True)
class RepairConfig:
    """When a video counts as flagged and when a candidate replaces its transform."""

    enabled: bool = True
    """Off: report the flags, change nothing."""
    mad_factor: float = 3.0
    """Flagged above median + this x 1.4826 x MAD of the category's failure scores (modulo symmetry)."""
    min_gain: float = 0.02
    """Adopt a candidate only when it lowers the category loss by at least this fraction."""
    rounds: int = 2
    """Search passes; later ones trust the videos repaired before."""


@dataclass(frozen=True)
class Repair:
    """One flagged video: its transform and category loss before and after (equal when kept).

    Attributes:
        sequence: the video.
        before, after: (4, 4) reference_from_source.
        loss_before, loss_after: the loss summed over the trusted videos (module doc).
        candidate: what was adopted ("kept", "direct", "via <video>", "turn <deg> about up").
    """

    sequence: str
    before: np.ndarray
    after: np.ndarray
    loss_before: float
    loss_after: float
    candidate: str

    @property
    def changed(self) -> bool:
        return self.candidate != "kept"

    def to_json(self) -> dict:
        return {"before": self.before, "after": self.after, "loss_before": self.loss_before, "loss_after": self.loss_after,
                "candidate": self.candidate}


def flag_threshold(scores: dict[str, float], mad_factor: float = 3.0) -> float:
    """median + mad_factor x 1.4826 x MAD of the scores (degrees); inf for fewer than 3 scores."""
    values = np.asarray(list(scores.values()), float)
    if len(values) < 3:
        return math.inf
    median = float(np.median(values))
    return median + mad_factor * 1.4826 * float(np.median(np.abs(values - median)))


def _turn(up: np.ndarray, center: np.ndarray, degrees: float) -> np.ndarray:
    """(4, 4) the rigid turn by ``degrees`` about the line through ``center`` along ``up``."""
    G = np.eye(4)
    G[:3, :3] = Rotation.from_rotvec(math.radians(degrees) * np.asarray(up, float) / np.linalg.norm(up)).as_matrix()
    G[:3, 3] = center - G[:3, :3] @ center
    return G


def candidates_for(source: str, chosen: dict, pairwise: dict, reference: str, trusted: list[str], up: np.ndarray,
                   center: np.ndarray, order: float) -> dict[str, np.ndarray]:
    """{name: (4, 4) reference_from_source} of the candidates of ``source`` (module doc)."""
    current = chosen[source]
    out = {"kept": current, "direct": pairwise[(reference, source)]}
    for k in trusted:
        if k not in (reference, source):
            out[f"via {k}"] = chosen[k] @ pairwise[(k, source)]
    turns = {180.0} | ({360.0 / order * i for i in range(1, int(order))} if 1 < order < math.inf else set())
    if math.isinf(order):
        turns |= {45.0 * i for i in range(1, 8)}
    for degrees in sorted(turns):
        out[f"turn {degrees:g} about up"] = _turn(up, center, degrees) @ current
    return out


def category_loss(source: str, candidates: np.ndarray, chosen: dict, trusted: list[str], pair_loss: PairLoss) -> np.ndarray:
    """(N,) sum over trusted k of the pair (k, source)'s loss at k <- source = T_k^-1 C, for candidates C (N, 4, 4)."""
    total = np.zeros(len(candidates))
    for k in trusted:
        if k != source:
            total += pair_loss(source, k, np.linalg.inv(chosen[k])[None] @ candidates)
    return total


def repair_alignment(chosen: dict, scores: dict, pairwise: dict, reference: str, pair_loss: PairLoss, up: np.ndarray,
                     center: np.ndarray, order: float = 1, config: RepairConfig = RepairConfig()) -> tuple[dict, dict[str, Repair], float]:
    """Repair the flagged videos of one category alignment.

    Args:
        chosen: {sequence: (4, 4) reference_from_source}, the reference included (identity).
        scores: {sequence: failure score modulo the symmetry}, the reference excluded.
        pairwise: {(target, source): (4, 4)} of the chosen variant.
        pair_loss: the pairs' loss at given transforms (:data:`PairLoss`).
        up, center: (3,) the reference world's up and the reference object's centre (the turns' axis).
        order: the category's symmetry order (its turns become candidates).

    Returns:
        the transforms after repair, {flagged sequence: Repair}, and the flag threshold (degrees).
    """
    threshold = flag_threshold(scores, config.mad_factor)
    flagged = [s for s in sorted(scores, key=lambda s: -scores[s]) if scores[s] > threshold and s != reference]
    out = dict(chosen)
    repairs: dict[str, Repair] = {}
    trusted = [s for s in chosen if s not in flagged]
    for _ in range(config.rounds if config.enabled else 0):
        for s in flagged:
            named = candidates_for(s, out, pairwise, reference, trusted, up, center, order)
            names = list(named)
            losses = category_loss(s, np.stack([named[n] for n in names]), out, trusted, pair_loss)
            best = int(np.argmin(losses))
            keep = losses[best] > (1.0 - config.min_gain) * losses[0]
            pick = 0 if keep else best
            earlier = repairs.get(s)
            repairs[s] = Repair(s, chosen[s] if earlier is None else earlier.before, named[names[pick]],
                                float(losses[0]) if earlier is None else earlier.loss_before, float(losses[pick]),
                                names[pick] if pick else (earlier.candidate if earlier else "kept"))
            out[s] = named[names[pick]]
        trusted = list(dict.fromkeys(trusted + [s for s in flagged if repairs[s].changed]))
    for s in flagged:
        repairs.setdefault(s, Repair(s, chosen[s], chosen[s], math.nan, math.nan, "kept"))
    return out, repairs, threshold
