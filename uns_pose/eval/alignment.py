"""The ZSP protocol for alignment: relative rotation error (scale removed) of every video against
the reference, Acc@30/15/10 and the median, per category and averaged over categories."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uns_pose.align.category import rotation_angle_deg, rotation_of
from uns_pose.data.labels import SequenceLabel


@dataclass(frozen=True)
class AccuracyReport:
    """Rotation accuracy over n items (percentages and degrees)."""

    n: int
    acc30: float
    acc15: float
    acc10: float
    median: float

    @staticmethod
    def from_errors(errors) -> "AccuracyReport":
        e = np.asarray(list(errors), dtype=np.float64)
        if e.size == 0:
            return AccuracyReport(0, float("nan"), float("nan"), float("nan"), float("nan"))
        return AccuracyReport(int(e.size), 100 * float((e < 30).mean()), 100 * float((e < 15).mean()), 100 * float((e < 10).mean()),
                              float(np.median(e)))


def true_reference_from_source(labels: dict[str, SequenceLabel], reference: str, source: str) -> np.ndarray:
    """GT (4, 4) reference_from_source from ZSP-style labels (x_seq = trans x_labelref)."""
    return labels[reference].sequence_from_reference @ np.linalg.inv(labels[source].sequence_from_reference)


def alignment_errors(reference_from_source: dict[str, np.ndarray], reference: str, labels: dict[str, SequenceLabel]) -> dict[str, float]:
    """Rotation error (degrees) of every labelled source != reference."""
    out = {}
    for s, T in reference_from_source.items():
        if s == reference or s not in labels or reference not in labels:
            continue
        gt = true_reference_from_source(labels, reference, s)
        out[s] = float(rotation_angle_deg(rotation_of(T), rotation_of(gt)))
    return out


def errors_for_reference(pairwise: dict, names: list[str], reference: str, labels: dict[str, SequenceLabel]) -> dict[str, float]:
    """Errors when ``reference`` is used, from the cached pairwise transforms."""
    return alignment_errors({s: pairwise[(reference, s)] for s in names if s != reference}, reference, labels)
