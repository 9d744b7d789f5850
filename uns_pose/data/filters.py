"""Video filtering: the three rules of the supplementary ("Videos Filtering").

a) object too far: by default on the object's *span* in the frame (mean over frames of the mask's
   largest extent / the image diagonal >= 0.30); the paper's pixel count (mean mask coverage
   >= 10 %) with ``size_rule="pixels"``. Both are measured and reported; one decides.
b) object not in focus: the 3D centre (least-squares convergence of the optical axes) projects into
   the central 60 % rectangle in >= 80 % of the frames;
c) too few viewpoints: camera directions seen from that centre cover >= 15 % of 38 sphere bins.
Each rule returns its measured value and, when it fails, a reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product
from typing import Literal

import cv2
import numpy as np
from scipy.spatial.distance import pdist

from uns_pose.data.types import Video
from uns_pose.errors import UnsPoseError
from uns_pose.geometry.cameras import camera_centers, optical_axes, project_points, ray_convergence_point


@dataclass(frozen=True)
class FilterConfig:
    """Thresholds of the three filter rules (defaults: the paper's supplementary)."""

    size_rule: Literal["span", "pixels"] = "span"
    """Rule a's measure: ``span`` (the object's extent, :func:`mask_span`) or ``pixels`` (the paper's
    foreground fraction). Pixels measure thinness as much as distance: a bicycle or a chair fills
    few pixels of a frame it spans."""
    min_span: float = 0.30
    """Rule a (span): minimum mean object span, as a fraction of the image diagonal: the span a
    compact object has at the paper's 10 % coverage (docs/decisions.md)."""
    min_mask_coverage: float = 0.10
    """Rule a (pixels): minimum mean fraction of foreground pixels over all frames."""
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
    unused: tuple[RuleResult, ...] = ()
    """Rule a's other measure, reported beside the one that decides (it does not reject)."""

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
            "rules": {r.name: {"value": r.value, "threshold": r.threshold, "passed": r.passed, "applied": r in self.rules}
                      for r in self.rules + self.unused},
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


def mask_span(mask: np.ndarray, threshold: float = 0.5, min_part: float = 0.01) -> float:
    """The object's largest extent in one (H, W) mask in [0, 1]: the diameter of the convex hull of
    its foreground, as a fraction of the image diagonal. Specks (components under ``min_part`` of
    the foreground) are left out, so one stray pixel cannot stretch the span."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats((mask >= threshold).astype(np.uint8), connectivity=8)
    if count <= 1:
        return 0.0
    area = stats[1:, cv2.CC_STAT_AREA]
    parts = 1 + np.nonzero(area >= min_part * area.sum())[0]
    points = np.argwhere(np.isin(labels, parts))[:, ::-1].astype(np.float32)
    hull = cv2.convexHull(points)[:, 0]
    return float(pdist(hull).max() / np.hypot(*mask.shape)) if len(hull) > 1 else 0.0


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
    span = float(np.mean([mask_span(m, config.mask_threshold) for m in masks]))
    cams = video.camera_from_world
    centers = camera_centers(cams)
    center = ray_convergence_point(centers, optical_axes(cams))
    centred = centred_fraction(video, center, config.central_fraction)
    views = viewpoint_coverage(centers, center)
    pct = lambda x: f"{100 * x:.1f}%"  # noqa: E731
    size_rules = {
        "span": RuleResult("object_span", span, config.min_span, span >= config.min_span,
                           f"object too far: mean span {pct(span)} of the image diagonal < {pct(config.min_span)}"),
        "pixels": RuleResult("mask_coverage", coverage, config.min_mask_coverage, coverage >= config.min_mask_coverage,
                             f"object too far: mean mask coverage {pct(coverage)} < {pct(config.min_mask_coverage)}"),
    }
    if config.size_rule not in size_rules:
        raise UnsPoseError(f"size_rule {config.size_rule!r}: expected one of {', '.join(size_rules)}")
    rules = (
        size_rules[config.size_rule],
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
    return FilterResult(video.sequence, rules, center, tuple(r for key, r in size_rules.items() if key != config.size_rule))
