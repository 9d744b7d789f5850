"""Label-free checks of a pose model: one aligned video is held out of training, and the model's
image-only estimates on its frames are compared with the cameras the *alignment* gives them; and
the threshold rule of the check that says "no object" (:mod:`uns_pose.pose.presence`). No label
is involved, so this runs on any category."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uns_pose.align.category import CategoryAlignment
from uns_pose.data.types import evenly_spaced
from uns_pose.geometry.transforms import rotation_angle_deg, rotation_of
from uns_pose.pose.augment import ContextFrames


def heldout_sequence(alignment: CategoryAlignment, min_videos: int = 3) -> str | None:
    """The non-reference video whose alignment is the most consistent (lowest failure score), or
    None when fewer than ``min_videos`` are aligned (then every video is needed for training)."""
    candidates = [s for s in alignment.reference_from_source if s != alignment.reference]
    if len(candidates) + 1 < min_videos:
        return None
    return min(candidates, key=lambda s: (alignment.failure_score.get(s, 0.0), s))


def split_frames(frames, sequence: str | None) -> tuple:
    """(training frames, :class:`ContextFrames` of ``sequence``): the frames unchanged and None when
    ``sequence`` is None or has no frame."""
    if sequence is None:
        return frames, None
    held = np.array([s == sequence for s in frames.sequences])
    if not held.any():
        return frames, None
    return frames.select(np.flatnonzero(~held)), frames.select(np.flatnonzero(held))


@dataclass(frozen=True)
class HeldOutCheck:
    """The model's image-only estimates on evenly spaced held-out frames, against the cameras the
    alignment gives them. index (N,) into the held-out frames; predictions: N PosePrediction;
    errors (N,) degrees."""

    index: np.ndarray
    predictions: list
    errors: np.ndarray


def check_heldout(estimator, frames: ContextFrames, count: int = 6) -> HeldOutCheck:
    """:class:`HeldOutCheck` of ``estimator`` (image and intrinsics only) on ``count`` evenly spaced
    frames of ``frames``."""
    index = np.asarray(evenly_spaced(len(frames), count))
    predictions = estimator.estimate_many([frames.images[i] for i in index], [frames.K[i] for i in index])
    errors = np.array([float(rotation_angle_deg(rotation_of(p.camera_from_object), rotation_of(frames.camera_from_canonical[i])))
                       for p, i in zip(predictions, index)])
    return HeldOutCheck(index, predictions, errors)


def separation_auroc(higher: list[float], lower: list[float]) -> float:
    """Probability that a score of ``higher`` exceeds one of ``lower`` (ties count half)."""
    a, b = np.asarray(higher)[:, None], np.asarray(lower)[None, :]
    return float((a > b).mean() + 0.5 * (a == b).mean())


def absence_threshold(present: np.ndarray, absent: np.ndarray) -> float:
    """The score threshold t (an object is found at score >= t) minimising the miss rate on
    ``present`` plus the false-alarm rate on ``absent``, the lowest of equally good ones: where the
    two kinds separate, just above the highest ``absent`` score, so that an object is missed only
    on clear evidence (a midpoint would call a test image empty for being less typical than the
    calibration frames, which a new photograph of the category often is)."""
    values = np.unique(np.concatenate([present, absent]))
    candidates = np.concatenate([[values[0] - 1.0], values])  # found iff score > candidate
    cost = np.array([(present <= t).mean() + (absent > t).mean() for t in candidates])
    best = candidates[int(np.argmin(cost))]  # argmin: the first, i.e. lowest, of equal costs
    return float(np.nextafter(best, np.inf))  # found iff score >= the returned value
