"""Video filtering: the three rules of the supplementary ("Videos Filtering").

a) object too far: mean mask coverage over all frames >= 10 %;
b) object not in focus: the 3D centre (least-squares convergence of the optical axes) projects into
   the central 60 % rectangle in >= 80 % of the frames;
c) too few viewpoints: camera directions seen from that centre cover >= 15 % of 38 sphere bins.
Each rule returns its measured value and, when it fails, a reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np

from uns_pose.data.types import Video
from uns_pose.geometry.cameras import camera_centers, optical_axes, project_points, ray_convergence_point


@dataclass(frozen=True)
class FilterConfig:
    """Thresholds of the three filter rules (defaults: the paper's supplementary)."""

    min_mask_coverage: float = 0.10
    """Rule a: minimum mean fraction of foreground pixels over all frames."""
    central_fraction: float = 0.60
    """Rule b: side of the centred rectangle, as a fraction of image width and height."""
    min_centred_frames: float = 0.80
    """Rule b: minimum fraction of frames whose projected 3D centre lies in that rectangle."""
    min_viewpoint_coverage: float = 0.15
    """Rule c: minimum fraction of the 38 viewpoint bins that hold a camera."""
    mask_threshold: float = 0.5
    """A mask pixel counts as foreground at or above this value."""


@dataclass(frozen=True)
class RuleResult:
    name: str
    value: float
    threshold: float
    passed: bool
    reason: str


@dataclass(frozen=True)
class FilterResult:
    """Verdict on one video: each rule's measurement and the 3D centre used by rules b and c."""

    sequence: str
    rules: tuple[RuleResult, ...]
    center_world: np.ndarray

    @property
    def kept(self) -> bool:
        return all(r.passed for r in self.rules)

    @property
    def reason(self) -> str:
        failed = [r.reason for r in self.rules if not r.passed]
        return "; ".join(failed) if failed else "kept"

    def to_json(self) -> dict:
        return {
            "kept": self.kept,
            "reason": self.reason,
            "center_world": self.center_world.tolist(),
            "rules": {r.name: {"value": r.value, "threshold": r.threshold, "passed": r.passed} for r in self.rules},
        }


def viewpoint_bins() -> np.ndarray:
    """(38, 3) unit bin centres: the points of a 5x5x5 grid on [-1, 1]^3 whose norm is within 1/5
    of 1 (6 axis points, 24 edge-midpoint-like, 8 corners of the half cube), normalised."""
    grid = np.array(list(product(np.linspace(-1, 1, 5), repeat=3)))
    norms = np.linalg.norm(grid, axis=1)
    bins = grid[np.abs(norms - 1.0) < 0.2]
    return bins / np.linalg.norm(bins, axis=1, keepdims=True)


def mask_coverage(masks: list[np.ndarray], threshold: float = 0.5) -> float:
    """Mean foreground fraction over frames; ``masks``: list of (H, W) arrays in [0, 1]."""
    return float(np.mean([(m >= threshold).mean() for m in masks]))


def centred_fraction(video: Video, center_world: np.ndarray, central_fraction: float) -> float:
    """Fraction of frames in which ``center_world`` (3,) projects into the centred rectangle."""
    inside = []
    for frame in video.frames:
        uv, depth = project_points(center_world[None], frame.camera_from_world, frame.K)
        h, w = frame.image_size
        margin = (1.0 - central_fraction) / 2.0
        u, v = uv[0]
        inside.append(bool(depth[0] > 0 and margin * w <= u <= (1 - margin) * w and margin * h <= v <= (1 - margin) * h))
    return float(np.mean(inside))


def viewpoint_coverage(camera_positions: np.ndarray, center_world: np.ndarray) -> float:
    """Fraction of the 38 bins hit by the directions from ``center_world`` to each camera (N, 3)."""
    directions = camera_positions - center_world[None]
    directions = directions / np.maximum(np.linalg.norm(directions, axis=1, keepdims=True), 1e-12)
    bins = viewpoint_bins()
    hit = np.unique(np.argmax(directions @ bins.T, axis=1))
    return len(hit) / len(bins)


def filter_video(video: Video, masks: list[np.ndarray], config: FilterConfig = FilterConfig()) -> FilterResult:
    """Apply the three rules to ``video``, whose per-frame masks (H, W) in [0, 1] are given."""
    coverage = mask_coverage(masks, config.mask_threshold)
    cams = video.camera_from_world
    centers = camera_centers(cams)
    center = ray_convergence_point(centers, optical_axes(cams))
    centred = centred_fraction(video, center, config.central_fraction)
    views = viewpoint_coverage(centers, center)
    pct = lambda x: f"{100 * x:.1f}%"  # noqa: E731
    rules = (
        RuleResult(
            "mask_coverage",
            coverage,
            config.min_mask_coverage,
            coverage >= config.min_mask_coverage,
            f"object too far: mean mask coverage {pct(coverage)} < {pct(config.min_mask_coverage)}",
        ),
        RuleResult(
            "centred_frames",
            centred,
            config.min_centred_frames,
            centred >= config.min_centred_frames,
            f"object not centred: 3D centre inside the central {pct(config.central_fraction)} in {pct(centred)} of frames"
            f" < {pct(config.min_centred_frames)}",
        ),
        RuleResult(
            "viewpoint_coverage",
            views,
            config.min_viewpoint_coverage,
            views >= config.min_viewpoint_coverage,
            f"too few viewpoints: {pct(views)} of 38 bins < {pct(config.min_viewpoint_coverage)}",
        ),
    )
    return FilterResult(video.sequence, rules, center)
