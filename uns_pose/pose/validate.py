"""Label-free model selection: one aligned video is held out of training, and the pose model's
image-only estimates on its frames are compared with the cameras the *alignment* gives them (no
label is involved, so this runs on any category)."""

from __future__ import annotations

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


def heldout_errors(estimator, frames: ContextFrames, count: int = 6) -> np.ndarray:
    """Rotation errors (degrees) of ``estimator`` (image and intrinsics only) on ``count`` evenly
    spaced held-out frames against their alignment-derived canonical cameras."""
    index = evenly_spaced(len(frames), count)
    predictions = estimator.estimate_many([frames.images[i] for i in index], [frames.K[i] for i in index])
    return np.array([float(rotation_angle_deg(rotation_of(p.camera_from_object), rotation_of(frames.camera_from_canonical[i])))
                     for p, i in zip(predictions, index)])
