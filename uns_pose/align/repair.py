"""Label-free repair of the videos the failure score flags.

A video is flagged when its failure score (modulo the category's symmetry, so a mug's turns about
its axis are not failures) is an outlier of the category's own scores: above the median plus
``mad_factor`` robust standard deviations (1.4826 x the median absolute deviation). No label and
no fixed angle decides it.

For each flagged video the candidates are transforms the alignment already has — its direct
alignment to the reference and every path through another video — and the turns about up that
the category is ambiguous under (the half turn always: front and back are the usual confusion).
Under order infinity the turn about up is left as it is: every candidate is turned back to the
current transform's turn, so only a tilt can be repaired.
Each candidate C is scored by the paper's loss summed over the category instead of one pair:
sum over the trusted videos k (not flagged, or already repaired: those s was aligned to, then, with
``--pairs anchors``, others up to ``max_scoring_videos``) of the loss of the pair (k, s) at the
transform k <- s that C implies, T_k^-1 C. The best candidate (the first of those within the
tolerance of :data:`uns_pose.choice.FLOAT32_RTOL`, the alignment's own transform first) is adopted
when it lowers that sum by at least ``min_gain`` (a fraction) and ``adopt`` is on (the default, see
:class:`RepairConfig`); the search then runs ``rounds`` times (the repaired videos join the trusted
ones for the second). Every round scores the alignment's own transform beside the candidates
against the others as they stand, so the loss before and after a repair come from one evaluation,
and a repair that the others' later moves left without its ``min_gain`` is undone. With ``adopt`` off the best candidate is only reported
beside the transform.

A flip that is consistent across the category — a video whose pairs with nearly every other video
came out turned by the same half turn — leaves the paths in agreement, so its failure score is no
outlier. Where the category's estimated order k is finite and above 1 (the paths confuse front and
back, :mod:`uns_pose.align.symmetry`), the appearance over all the videos is the evidence left:
:func:`check_ambiguous_turns` then scores every video's k - 1 turns about up by the same category
loss (over the videos it was aligned to; with ``--pairs anchors`` confirmed over up to
``max_scoring_videos``) and adopts a turn on the same ``min_gain``. Under order infinity
(a mug, a bottle) the loss of any turn about up is as flat as the paths say and is not trusted.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from uns_pose.align.symmetry import turns_about
from uns_pose.choice import FLOAT32_RTOL, FLOAT64_RTOL, argmin_stable, order_stable, tied
from uns_pose.geometry.transforms import rotation_angle_deg, rotation_of

PairLoss = Callable[[str, str, np.ndarray], np.ndarray]
"""``pair_loss(source, target, target_from_source (N, 4, 4)) -> (N,)``: the alignment loss of a pair at given transforms."""
PairLosses = Callable[[list[tuple[str, str, np.ndarray]]], list[np.ndarray]]
"""``pair_losses([(source, target, target_from_source (N, 4, 4)), ...]) -> [(N,), ...]``: many pairs'
losses at once, as :data:`PairLoss` gives them one by one (the stage's executor computes them as tasks)."""


@dataclass(frozen=True)
class RepairConfig:
    """When a video counts as flagged and when a candidate replaces its transform."""

    adopt: bool = True
    """Replace a flagged video's transform by its best candidate (``--repair.no-adopt``: the
    candidate is found, scored and reported, and the transform stays)."""
    alpha: float | None = 1.0
    """alpha of the loss the candidates are scored with; None: the alignment's. 1 (appearance only):
    the candidates differ mostly by turns about up, which the Chamfer term of a near-symmetric shape
    cannot tell apart."""
    mad_factor: float = 3.0
    """Flagged above median + this x 1.4826 x MAD of the category's failure scores (modulo symmetry)."""
    min_gain: float = 0.02
    """Adopt a candidate only when it lowers the category loss by at least this fraction."""
    rounds: int = 2
    """Search passes when adopting; later ones trust the videos repaired before."""
    max_scoring_videos: int = 32
    """A flagged video's candidates are scored over the trusted videos it was aligned to and, with
    ``--pairs anchors``, the other trusted ones up to this many in all (their pair terms are built for it)."""
    ambiguous_turns: bool = True
    """In a category of finite order k > 1, check every video's turns by 360 / k about up
    (:func:`check_ambiguous_turns`); order infinity is not checked (its turns' losses are flat)."""


@dataclass(kw_only=True, frozen=True)
class Repair:
    """One flagged video: its transform and category loss, and its best candidate's.

    Attributes:
        sequence: the video.
        before: (4, 4) reference_from_source of the alignment.
        after: (4, 4) the best candidate's (``before`` when none lowers the loss enough).
        loss_before, loss_after: the loss summed over the trusted videos (module doc) at both.
        candidate: the best candidate ("kept" when none lowers the loss, "direct", "via <video>",
            "turn <deg> about up").
        adopted: whether ``after`` replaced the transform (``RepairConfig.adopt``).
        reason: "flagged" (its failure score is an outlier) or "ambiguous turn" (the category is
            k-fold ambiguous and the category loss prefers a turn, :func:`check_ambiguous_turns`).
        tied: the other candidates whose loss was within the tolerance of the best
            (:data:`uns_pose.choice.FLOAT32_RTOL`); the best was the first of them in candidate order.

    ``loss_before`` and ``loss_after`` come from one evaluation, against the same transforms of
    every other video, so the gain they show is the one the adoption was decided on.
    """

    sequence: str
    before: np.ndarray
    after: np.ndarray
    loss_before: float
    loss_after: float
    candidate: str
    adopted: bool = False
    reason: str = "flagged"
    tied: tuple[str, ...] = ()

    @property
    def changed(self) -> bool:
        """Whether the alignment's transform was replaced."""
        return self.adopted and self.candidate != "kept"

    @property
    def suggested(self) -> bool:
        """Whether a candidate lowers the category loss (adopted or not)."""
        return self.candidate != "kept"

    def to_json(self) -> dict:
        return {"before": self.before, "after": self.after, "loss_before": self.loss_before, "loss_after": self.loss_after,
                "candidate": self.candidate, "adopted": self.adopted, "reason": self.reason, "tied": list(self.tied)}

    @staticmethod
    def from_json(sequence: str, record: dict) -> "Repair":
        """The repair :meth:`to_json` wrote for ``sequence`` (records from before ``adopted`` existed
        were written when every best candidate was adopted, and before ``reason`` only flagged videos were)."""
        return Repair(
            sequence=sequence,
            before=np.asarray(record["before"], float),
            after=np.asarray(record["after"], float),
            loss_before=float(record["loss_before"]),
            loss_after=float(record["loss_after"]),
            candidate=record["candidate"],
            adopted=bool(record.get("adopted", record["candidate"] != "kept")),
            reason=record.get("reason", "flagged"),
            tied=tuple(record.get("tied", ())),
        )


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


def symmetry_turns(order: float) -> list[float]:
    """The turns about up (degrees) a category of this order cannot tell from no turn (none for 1 and infinity)."""
    return [360.0 / order * i for i in range(1, int(order))] if 1 < order < math.inf else []


def candidates_for(source: str, reference_from_source: dict, pairwise: dict, reference: str, trusted: list[str], up: np.ndarray,
                   center: np.ndarray, order: float) -> dict[str, np.ndarray]:
    """{name: (4, 4) reference_from_source} of the candidates of ``source`` (module doc)."""
    current = reference_from_source[source]
    out = {"kept": current, "direct": pairwise[(reference, source)]}
    for k in trusted:
        if k not in (reference, source):
            out[f"via {k}"] = reference_from_source[k] @ pairwise[(k, source)]
    if math.isinf(order):
        # Any turn about up is as good as another to the paths, and the appearance cannot be trusted to
        # pick one (on the sample's mug six right videos prefer some turn by 2-4 %): each candidate
        # keeps the current turn about up and offers only what it changes otherwise (a tilt).
        return {name: _turn(up, center, _turn_towards(C, current, up)) @ C for name, C in out.items()}
    for degrees in sorted({180.0} | set(symmetry_turns(order))):
        out[f"turn {degrees:g} about up"] = _turn(up, center, degrees) @ current
    return out


def _turn_towards(candidate: np.ndarray, current: np.ndarray, up: np.ndarray) -> float:
    """The turn about ``up`` (degrees, to 1 degree) that brings ``candidate``'s rotation closest to ``current``'s ((4, 4) each)."""
    turned = turns_about(up, math.inf) @ rotation_of(candidate)  # (360, 3, 3), one per degree
    return float(argmin_stable(rotation_angle_deg(turned, rotation_of(current)[None]), FLOAT64_RTOL, 180.0))


def scoring_partners(source: str, aligned: list[str], trusted: list[str], config: RepairConfig) -> list[str]:
    """The trusted videos whose pairs with ``source`` score its candidates: the ones it was aligned
    to, then the other trusted ones, up to ``config.max_scoring_videos`` in all."""
    rest = [k for k in trusted if k != source and k not in aligned]
    return aligned + rest[:max(0, config.max_scoring_videos - len(aligned))]


def category_losses(candidates: dict[str, np.ndarray], reference_from_source: dict, trusted: dict[str, list[str]],
                    pair_losses: PairLosses) -> dict[str, np.ndarray]:
    """{source: (N,) sum over k in trusted[source] of the pair (k, source)'s loss at k <- source =
    T_k^-1 C, for its candidates C (N, 4, 4)}, every pair of every source in one ``pair_losses`` call."""
    requests = [(s, k, np.linalg.inv(reference_from_source[k])[None] @ C) for s, C in candidates.items() for k in trusted[s] if k != s]
    total = {s: np.zeros(len(C)) for s, C in candidates.items()}
    for (s, _, _), loss in zip(requests, pair_losses(requests)):
        total[s] += loss
    return total


def one_by_one(pair_loss: PairLoss) -> PairLosses:
    """``pair_loss`` as :data:`PairLosses`, pair after pair."""
    return lambda requests: [pair_loss(*request) for request in requests]


def category_loss(source: str, candidates: np.ndarray, reference_from_source: dict, trusted: list[str], pair_loss: PairLoss) -> np.ndarray:
    """(N,) :func:`category_losses` of one video."""
    return category_losses({source: candidates}, reference_from_source, {source: trusted}, one_by_one(pair_loss))[source]


def repair_alignment(reference_from_source: dict, scores: dict, pairwise: dict, reference: str, pair_loss: PairLoss, up: np.ndarray,
                     center: np.ndarray, order: float = 1, config: RepairConfig = RepairConfig(),
                     pair_losses: PairLosses | None = None) -> tuple[dict, dict[str, Repair], float]:
    """Repair the flagged videos of one category alignment.

    Args:
        reference_from_source: {sequence: (4, 4)}, the reference included (identity).
        scores: {sequence: failure score modulo the symmetry}, the reference excluded.
        pairwise: {(target, source): (4, 4)} of the chosen variant.
        pair_loss: the pairs' loss at given transforms (:data:`PairLoss`).
        up, center: (3,) the reference world's up and the reference object's centre (the turns' axis).
        order: the category's symmetry order (its turns become candidates).
        pair_losses: computes the check of the ambiguous turns' first screen of every video at
            once (:data:`PairLosses`; default: ``pair_loss`` pair by pair).

    Returns:
        the transforms after repair (the input ones unless ``config.adopt``), {flagged sequence:
        Repair}, and the flag threshold (degrees).
    """
    threshold = flag_threshold(scores, config.mad_factor)
    ranked = sorted(scores)  # worst first; failure scores equal within the tolerance in name order
    ranked = [ranked[i] for i in order_stable([-scores[s] for s in ranked], FLOAT64_RTOL, 180.0)]
    flagged = [s for s in ranked if scores[s] > threshold and s != reference]
    out = dict(reference_from_source)
    repairs: dict[str, Repair] = {}
    unflagged = [s for s in reference_from_source if s not in flagged]
    trusted = unflagged
    for _ in range(config.rounds if config.adopt else 1):
        for s in flagged:
            partners = [k for k in trusted if (k, s) in pairwise]  # with --pairs anchors, the anchors
            named = candidates_for(s, out, pairwise, reference, partners, up, center, order)
            earlier = repairs.get(s)
            if earlier is not None and earlier.changed:
                # "kept" is always the alignment's own transform, so before and after are scored
                # together against the others as they stand; the earlier pick competes under its name.
                current = named.pop("kept")
                named = {"kept": reference_from_source[s], earlier.candidate: current} | {
                    n: C for n, C in named.items() if n != earlier.candidate
                }
            names = list(named)
            losses = category_loss(s, np.stack([named[n] for n in names]), out, scoring_partners(s, partners, trusted, config), pair_loss)
            best = argmin_stable(losses, FLOAT32_RTOL)  # a tie keeps the alignment's transform (index 0)
            pick = best if losses[best] <= (1.0 - config.min_gain) * losses[0] else 0
            repairs[s] = Repair(
                sequence=s,
                before=reference_from_source[s],
                after=named[names[pick]],
                loss_before=float(losses[0]),
                loss_after=float(losses[pick]),
                candidate=names[pick],
                adopted=config.adopt,
                tied=tuple(names[i] for i in tied(losses, FLOAT32_RTOL) if i != best),
            )
            if config.adopt:
                out[s] = named[names[pick]]
        trusted = unflagged + [s for s in flagged if repairs[s].changed]
    if config.ambiguous_turns and symmetry_turns(order):
        out = check_ambiguous_turns(out, pairwise, reference, pair_loss, up, center, order, config, repairs, pair_losses)
    return out, repairs, threshold


def check_ambiguous_turns(
    reference_from_source: dict,
    pairwise: dict,
    reference: str,
    pair_loss: PairLoss,
    up: np.ndarray,
    center: np.ndarray,
    order: float,
    config: RepairConfig,
    repairs: dict[str, Repair],
    pair_losses: PairLosses | None = None,
) -> dict:
    """Score every video's turns about up (:func:`symmetry_turns`) by the category loss against
    every other video aligned to it (all of them, or with ``--pairs anchors`` the anchors), and
    adopt the best where it lowers that loss by ``min_gain`` — with ``--pairs anchors`` only when
    the wider category confirms it: the same loss over up to ``max_scoring_videos`` videos
    (:func:`scoring_partners`), whose pair terms are built for the few videos that pass the
    first test. (Measured on the generated 24-video car with 4 anchors: the anchors alone turn a
    right video, car_005, by a half turn; the wider test keeps it.)

    Each pass screens every video at once (``pair_losses``: an executor's tasks where the stage
    has one), then visits the videos the screen shows gaining, in order of their gain, each
    re-scored at its turn against the transforms as they stand (a video turned earlier counts
    turned); a video whose gain appears only once another has turned waits for the next pass.
    There are ``config.rounds`` passes, or fewer when none turns; a video turns once at most. The
    videos already in ``repairs`` (the flagged ones, whose candidates include these turns) are left
    as the repair left them. Videos that take a turn (or, with ``adopt`` off, are offered one) are
    added to ``repairs`` (in place) with reason "ambiguous turn".

    Args:
        reference_from_source: {sequence: (4, 4)}.
        order: finite, > 1.

    Returns:
        the transforms after the check (``reference_from_source``'s unless ``config.adopt``).
    """
    out = dict(reference_from_source)
    turns = {f"turn {d:g} about up": _turn(up, center, d) for d in symmetry_turns(order)}
    names = ["kept", *turns]

    def aligned(s: str) -> list[str]:  # every video is checked: first over the pairs aligned
        return [k for k in out if k != s and (k, s) in pairwise]

    def candidates(s: str) -> np.ndarray:
        return np.stack([out[s]] + [G @ out[s] for G in turns.values()])

    def scored(s: str, partners: list[str]) -> np.ndarray:
        return category_loss(s, candidates(s), out, partners, pair_loss)

    def screened(videos: list[str]) -> dict[str, np.ndarray]:  # scored(s, aligned(s)) for every s, in one batch
        return category_losses({s: candidates(s) for s in videos}, out, {s: aligned(s) for s in videos},
                               pair_losses or one_by_one(pair_loss))

    def gains(losses: np.ndarray) -> bool:
        best = argmin_stable(losses, FLOAT32_RTOL)
        return best != 0 and losses[best] <= (1.0 - config.min_gain) * losses[0]

    unturned = [s for s in reference_from_source if s != reference and s not in repairs]
    for _ in range(config.rounds if config.adopt else 1):
        first = screened(unturned)
        turned = []
        gaining = [s for s in unturned if gains(first[s])]
        for s in [gaining[i] for i in order_stable([(first[s].min() - first[s][0]) / first[s][0] for s in gaining], FLOAT32_RTOL, 1.0)]:
            partners = aligned(s)
            losses = scored(s, partners) if set(turned) & set(partners) else first[s]  # as screened unless a partner has turned
            if not gains(losses):
                continue
            wider = scoring_partners(s, partners, list(out), config)
            if len(wider) > len(partners):
                losses = scored(s, wider)
                if not gains(losses):
                    continue
            best = argmin_stable(losses, FLOAT32_RTOL)
            repairs[s] = Repair(
                sequence=s,
                before=out[s],
                after=turns[names[best]] @ out[s],
                loss_before=float(losses[0]),
                loss_after=float(losses[best]),
                candidate=names[best],
                adopted=config.adopt,
                reason="ambiguous turn",
                tied=tuple(names[i] for i in tied(losses, FLOAT32_RTOL) if i != best),
            )
            if config.adopt:
                out[s] = repairs[s].after
                turned.append(s)
        if not turned:
            break
        unturned = [s for s in unturned if s not in turned]  # one turn each: a second would undo or compound it
    return out
