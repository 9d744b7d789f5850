"""The inspector's state and actions: a thin client of :mod:`uns_pose` (no algorithm code here)."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uns_pose.align.config import AlignConfig
from uns_pose.align.ransac import PairAlignment, PairSolver
from uns_pose.align.stage import AlignStageConfig, load_neural_meshes, read_overrides, run_align, write_overrides
from uns_pose.features.backbone import FeatureConfig


@dataclass
class AppState:
    """Everything the page shows, and the cached solvers behind the live RANSAC rerun."""

    config: AlignStageConfig
    reference: str
    order: list[str]
    """Videos sorted by failure score, worst first (the reference last)."""
    failure_score: dict
    meshes: dict
    alpha: float
    tau: float
    num_hypotheses: int = 1000
    seed: int = 0
    selected: str | None = None
    result: PairAlignment | None = None
    solvers: dict = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def out_dir(self) -> Path:
        return Path(self.config.out) / self.config.category


def load_state(category: str, data: Path, out: Path, features: str = "auto", *, progress: bool = True) -> AppState:
    """Run the missing stages (prepare -> align, cached) and load what the page needs."""
    config = AlignStageConfig(category=category, data=data, out=out, features=FeatureConfig(features=features))
    aligned = run_align(config, progress=progress)
    a = aligned.alignment
    meshes, _, _ = load_neural_meshes(config, list(a.reference_from_source), progress=False)
    order = sorted((s for s in a.failure_score if s != a.reference), key=lambda s: -a.failure_score[s]) + [a.reference]
    state = AppState(config, a.reference, order, dict(a.failure_score), {m.sequence: m for m in meshes}, a.alpha, a.tau)
    select(state, order[0])
    return state


def _solver(state: AppState, source: str) -> PairSolver:
    key = (source, state.reference, state.num_hypotheses, state.seed)
    if key not in state.solvers:
        cfg = AlignConfig(num_hypotheses=state.num_hypotheses, seed=state.seed)
        state.solvers[key] = PairSolver(state.meshes[source], state.meshes[state.reference], cfg)
    return state.solvers[key]


def select(state: AppState, source: str) -> PairAlignment | None:
    """Show ``source`` against the reference (the reference itself shows alone)."""
    with state.lock:
        state.selected = source
        state.result = None if source == state.reference else _solver(state, source).solve(alpha=state.alpha, tau=state.tau)
        return state.result


def rerun(state: AppState, *, alpha: float | None = None, tau: float | None = None, num_hypotheses: int | None = None,
          seed: int | None = None) -> PairAlignment | None:
    """Re-score (alpha/tau: milliseconds) or re-sample (hypotheses/seed) the selected pair."""
    with state.lock:
        state.alpha = state.alpha if alpha is None else float(alpha)
        state.tau = state.tau if tau is None else (math.inf if tau >= 1e6 else float(tau))
        state.num_hypotheses = state.num_hypotheses if num_hypotheses is None else int(num_hypotheses)
        state.seed = state.seed if seed is None else int(seed)
        if state.selected is None or state.selected == state.reference:
            return None
        state.result = _solver(state, state.selected).solve(alpha=state.alpha, tau=state.tau)
        return state.result


def use_as_reference(state: AppState, sequence: str) -> None:
    """Save ``sequence`` as the forced reference (applied on the next align / launch)."""
    overrides = read_overrides(state.out_dir)
    write_overrides(state.out_dir, sequence, overrides["failed"])


def mark_failed(state: AppState, sequence: str) -> None:
    """Save ``sequence`` as failed: the next align / train leaves it out."""
    overrides = read_overrides(state.out_dir)
    write_overrides(state.out_dir, overrides["reference"], overrides["failed"] + [sequence])


def weight_colors(weights: np.ndarray) -> np.ndarray:
    """(V,) weights (1 = average) -> (V, 3) uint8 on a blue (low) -> yellow (high) ramp, log scale."""
    w = np.log10(np.clip(np.nan_to_num(weights, nan=0.0), 1e-3, 1e3))
    t = np.clip((w + 3) / 6, 0, 1)[:, None]
    low, mid, high = np.array([40, 40, 160.0]), np.array([40, 170, 120.0]), np.array([250, 220, 40.0])
    rgb = np.where(t < 0.5, low + (mid - low) * (t / 0.5), mid + (high - mid) * ((t - 0.5) / 0.5))
    return rgb.astype(np.uint8)


def aligned_source(state: AppState) -> np.ndarray | None:
    """(V, 3) the selected source's vertices in the canonical frame, or None for the reference."""
    if state.result is None:
        return None
    T = state.result.reference_from_source
    return state.meshes[state.selected].vertices @ T[:3, :3].T + T[:3, 3]


def strongest_correspondences(state: AppState, k: int = 40) -> np.ndarray:
    """(k, 2, 3) segments from the aligned source to the reference for the k heaviest correspondences."""
    result = state.result
    top = result.correspondences[np.argsort(-result.correspondence_weights)[:k]]
    return np.stack([aligned_source(state)[top[:, 0]], state.meshes[state.reference].vertices[top[:, 1]]], 1)
