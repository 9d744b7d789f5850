"""``summary.json``, the category alignment on disk: :func:`summary_payload` writes a
:class:`CategoryAlignment` with its cache key, :func:`alignment_from_summary` reads it back
(older summaries without the newer fields included)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from uns_pose.align.category import CategoryAlignment
from uns_pose.align.repair import Repair
from uns_pose.align.symmetry import SymmetryEstimate
from uns_pose.io import json_float, read_json


def summary_payload(result: CategoryAlignment, key: str, backbone: str, failed: dict) -> dict:
    return {
        "key": key,
        "reference": result.reference,
        "alpha": result.alpha,
        "tau": result.tau,
        "features": backbone,
        "consensus": result.consensus,
        "reference_scores": result.reference_scores,
        "variant_scores": [[a, t, s] for (a, t), s in result.variant_scores.items()],
        "failure_score": result.failure_score,
        "failure_score_symmetric": result.failure_score_symmetric,
        "symmetry_order": result.symmetry_order,
        "symmetry": None if result.symmetry is None else result.symmetry.to_json(),
        "repairs": {s: r.to_json() for s, r in result.repairs.items()},
        "repair_threshold": result.repair_threshold,
        "ties": result.ties,
        "loss": result.loss,
        "failed": failed,
        "reference_from_source": result.reference_from_source,
        "pairwise": [[target, source, T] for (target, source), T in result.pairwise.items()],
    }


def read_summary(path: Path) -> tuple[str, CategoryAlignment]:
    """(cache key, alignment) of a ``summary.json``; raises when it is malformed or incomplete."""
    summary = read_json(path)
    if not {"symmetry", "failure_score_symmetric", "repairs"} <= set(summary):
        raise KeyError("symmetry and repairs (written since they exist)")
    return summary["key"], alignment_from_summary(summary)


def alignment_from_summary(summary: dict) -> CategoryAlignment:
    """Rebuild a CategoryAlignment from ``summary.json``."""
    return CategoryAlignment(
        reference=summary["reference"],
        reference_from_source={k: np.asarray(v) for k, v in summary["reference_from_source"].items()},
        failure_score=summary["failure_score"],
        loss=summary["loss"],
        reference_scores=summary["reference_scores"],
        alpha=float(summary["alpha"]),
        tau=json_float(summary["tau"]),
        variant_scores={(float(a), json_float(t)): s for a, t, s in summary["variant_scores"]},
        pairwise={(t, s): np.asarray(T) for t, s, T in summary["pairwise"]},
        consensus=bool(summary.get("consensus", True)),
        symmetry=None if summary.get("symmetry") is None else SymmetryEstimate.from_json(summary["symmetry"]),  # absent: older summaries
        failure_score_symmetric=summary.get("failure_score_symmetric", summary["failure_score"]),
        repairs={s: Repair.from_json(s, r) for s, r in summary.get("repairs", {}).items()},
        repair_threshold=json_float(summary.get("repair_threshold", math.inf)),
        ties=summary.get("ties", {}),
    )
