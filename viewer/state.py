"""The inspector's alignment state and actions: a thin client of :mod:`uns_pose` (no algorithm code here).

Ground-truth labels, when a label folder exists, are read here for display only (the error column
beside the failure score); nothing the method computes ever sees them."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from uns_pose.align.ransac import PairAlignment, PairSolver
from uns_pose.align.stage import AlignStageConfig, AlignStageResult, read_overrides, run_align, write_overrides
from uns_pose.align.symmetry import SymmetryEstimate
from uns_pose.data.labels import SequenceLabel, read_zsp_labels
from uns_pose.data.types import Video
from uns_pose.devices import resolve_device
from uns_pose.errors import UnsPoseError
from uns_pose.eval.alignment import alignment_errors
from uns_pose.features.backbone import backbone_family
from uns_pose.features.pca import pca_colors
from uns_pose.geometry.cameras import camera_centers
from uns_pose.geometry.transforms import (
    camera_up,
    diameter,
    rigid_part,
    rotation_angle_deg,
    rotation_of,
    similarity_scale,
    transform_points,
)
from uns_pose.layout import CategoryLayout

COLOR_MODES = ("appearance weight", "geometric weight", "feature PCA", "video colour")
"""Vertex colourings: the cyclic-distance weight of the appearance or of the Euclidean
correspondences (1 = average), a PCA of the vertex features fitted on both meshes together, or each
vertex's mean colour in its video's frames (what a person recognises: a car's tail lights)."""


TAU_SLIDER_UNIFORM = 3.0
"""The log10-tau slider's top end: it stands for tau = inf (uniform weights)."""


def tau_to_slider(tau: float) -> float:
    """log10(tau) on the slider, its top end for tau = inf (or anything at least 10^3)."""
    return TAU_SLIDER_UNIFORM if tau >= 10**TAU_SLIDER_UNIFORM else math.log10(tau)


def slider_to_tau(value: float) -> float:
    """The slider's log10(tau) -> tau; the top end is ``math.inf``."""
    return math.inf if value >= TAU_SLIDER_UNIFORM else 10.0**value


@dataclass(kw_only=True)
class AppState:
    """Everything the alignment view shows, and the cached solvers behind the live RANSAC rerun."""

    config: AlignStageConfig
    reference: str
    order: list[str]
    """Videos sorted by failure score, worst first (the reference last)."""
    failure_score: dict
    meshes: dict
    alpha: float
    tau: float
    videos: dict = field(default_factory=dict)
    """{sequence: Video}, for the camera frustums."""
    labels: dict = field(default_factory=dict)
    """{sequence: SequenceLabel}: evaluation only (the error column), empty without a label folder."""
    gt_error: dict = field(default_factory=dict)
    """{sequence: degrees} of the category alignment against the labels."""
    symmetry: SymmetryEstimate | None = None
    """The category's ambiguity about up, as the alignment estimated it (label-free)."""
    failure_score_symmetric: dict = field(default_factory=dict)
    """{sequence: failure score modulo the symmetry}."""
    repairs: dict = field(default_factory=dict)
    """{flagged sequence: uns_pose.align.repair.Repair}."""
    ties: dict = field(default_factory=dict)
    """{choice: tied candidates, the chosen first} (:attr:`uns_pose.align.category.CategoryAlignment.ties`)."""
    backbone: str = "offline"
    """The features the neural meshes were built from (:class:`uns_pose.features.backbone.FeatureExtractor`'s name)."""
    num_hypotheses: int = 1000
    seed: int = 0
    color_mode: str = COLOR_MODES[0]
    selected: str | None = None
    result: PairAlignment | None = None
    solvers: dict = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def layout(self) -> CategoryLayout:
        return self.config.layout


def read_labels(labels_dir: Path | None, category: str) -> dict[str, SequenceLabel]:
    """The category's ZSP-style labels, or {} when there is no label folder."""
    if labels_dir is None or not Path(labels_dir).is_dir():
        return {}
    return read_zsp_labels(Path(labels_dir)).get(category, {})


def load_state(config: AlignStageConfig, labels_dir: Path | None = None, *, aligned: AlignStageResult | None = None,
               progress: bool = True) -> AppState:
    """What the alignment view needs; runs the missing stages (prepare -> align, cached) unless
    the caller passes their result as ``aligned``."""
    aligned = aligned or run_align(config, progress=progress)
    a = aligned.alignment
    meshes = [aligned.meshes[s] for s in aligned.meshes if s in a.reference_from_source]  # the inspector holds them all
    order = sorted((s for s in a.failure_score if s != a.reference), key=lambda s: -a.failure_score[s]) + [a.reference]
    videos = {s: v for s, v in aligned.videos.items() if s in a.reference_from_source}
    labels = read_labels(labels_dir, config.category)
    state = AppState(
        config=config,
        reference=a.reference,
        order=order,
        failure_score=dict(a.failure_score),
        meshes={m.sequence: m for m in meshes},
        alpha=a.alpha,
        tau=a.tau,
        videos=videos,
        labels=labels,
        gt_error=alignment_errors(a.reference_from_source, a.reference, labels),
        symmetry=a.symmetry,
        failure_score_symmetric=dict(a.failure_score_symmetric),
        repairs=dict(a.repairs),
        ties=dict(a.ties),
        backbone=aligned.backbone,
        color_mode=default_color_mode(a.tau),
    )
    select(state, order[0])
    return state


def video_label(state: AppState, sequence: str) -> str:
    """The dropdown entry: name, failure score and (with labels) the true error."""
    if sequence == state.reference:
        return f"{sequence} (reference)"
    text = f"{sequence}  fail {state.failure_score[sequence]:.0f}"
    if sequence in state.gt_error:
        text += f" | GT err {state.gt_error[sequence]:.0f}"
    return text


def features_note(state: AppState) -> str:
    """One line naming the features the alignment used, and what they are."""
    kind = {"dinov2": "DINOv2, the paper's features", "imagenet": "an ImageNet-trained CNN shipped in a PyPI wheel; no DINOv2 weights here",
            "offline": "hand-crafted descriptors: no DINOv2 weights and no ImageNet CNN here"}[backbone_family(state.backbone)]
    return f"features: **{state.backbone}** ({kind})"


def symmetric(state: AppState) -> bool:
    """Whether the alignment found the category ambiguous about up (order > 1)."""
    return state.symmetry is not None and state.symmetry.order != 1


def repair_note(state: AppState, sequence: str) -> str | None:
    """What the label-free repair did to a flagged or turned video (None when it did nothing to it)."""
    repair = state.repairs.get(sequence)
    if repair is None:
        return None
    return _repair_text(repair) + (f" (tied within the tolerance with {', '.join(repair.tied)}: the first in candidate order won)"
                                   if repair.tied else "")


def _repair_text(repair) -> str:
    if repair.reason == "ambiguous turn":
        loss = f"category loss {repair.loss_before:.3f} -> {repair.loss_after:.3f}"
        why = "the category is ambiguous about up and the appearance over the other videos prefers"
        return (f"turned: {why} {repair.candidate} ({loss})" if repair.changed else
                f"{why} {repair.candidate} ({loss}); not adopted (align --repair.no-adopt was set)")
    if not repair.suggested:
        return f"flagged by its failure score; kept (no candidate lowers the category loss {repair.loss_before:.3f})"
    turn = float(rotation_angle_deg(rotation_of(repair.before), rotation_of(repair.after)))
    loss = f"category loss {repair.loss_before:.3f} -> {repair.loss_after:.3f}"
    if repair.changed:
        return f"flagged and repaired: {repair.candidate}, {loss}, {turn:.0f} deg from the transform before repair"
    return (f"flagged by its failure score; its best candidate ({repair.candidate}, {loss}) is {turn:.0f} deg from this "
            "transform, not adopted (align --repair.no-adopt was set)")


def _solver(state: AppState, source: str) -> PairSolver:
    key = (source, state.reference, state.num_hypotheses, state.seed)
    if key not in state.solvers:
        # The stage's settings (vertex distance, seeds, sample size...) with the page's sampling.
        cfg = replace(state.config.align, num_hypotheses=state.num_hypotheses, seed=state.seed)
        device = resolve_device(state.config.features.device)
        state.solvers[key] = PairSolver(state.meshes[source], state.meshes[state.reference], cfg, device)
    return state.solvers[key]


def select(state: AppState, source: str) -> PairAlignment | None:
    """Show ``source`` against the reference (the reference itself shows alone)."""
    if source not in state.meshes:
        raise UnsPoseError(f"video {source!r}: not among the aligned videos ({', '.join(state.order)})")
    with state.lock:
        state.selected = source
        state.result = None if source == state.reference else _solver(state, source).solve(alpha=state.alpha, tau=state.tau)
        return state.result


def rerun(state: AppState, *, alpha: float | None = None, tau: float | None = None, num_hypotheses: int | None = None,
          seed: int | None = None) -> PairAlignment | None:
    """Re-score (alpha/tau: milliseconds) or re-sample (hypotheses/seed) the selected pair;
    ``tau = math.inf`` is uniform weights."""
    with state.lock:
        state.alpha = state.alpha if alpha is None else float(alpha)
        state.tau = state.tau if tau is None else float(tau)
        state.num_hypotheses = state.num_hypotheses if num_hypotheses is None else int(num_hypotheses)
        state.seed = state.seed if seed is None else int(seed)
        if state.selected is None or state.selected == state.reference:
            return None
        state.result = _solver(state, state.selected).solve(alpha=state.alpha, tau=state.tau)
        return state.result


def current_gt_error(state: AppState) -> float | None:
    """True rotation error (degrees) of the displayed transform, when labels exist."""
    if state.result is None:
        return None
    return alignment_errors({state.selected: state.result.reference_from_source}, state.reference, state.labels).get(state.selected)


def alignment_stage_name(state: AppState) -> str:
    """Which transform the alignment kept for the selected video: "after the consensus of paths",
    "after the consensus and the repair" (the repair replaced it), or "the direct pair" (no consensus)."""
    repair = state.repairs.get(state.selected)
    consensus = state.config.consensus
    base = "after the consensus of paths" if consensus else "the direct pair"
    return f"{base} and the repair" if repair is not None and repair.changed else base


def use_as_reference(state: AppState, sequence: str) -> None:
    """Save ``sequence`` as the forced reference (applied on the next align / launch)."""
    overrides = read_overrides(state.layout)
    write_overrides(state.layout, sequence, overrides["failed"])


def mark_failed(state: AppState, sequence: str) -> None:
    """Save ``sequence`` as failed: the next align / train leaves it out."""
    overrides = read_overrides(state.layout)
    if sequence not in overrides["failed"]:
        write_overrides(state.layout, overrides["reference"], overrides["failed"] + [sequence])


def weight_colors(weights: np.ndarray) -> np.ndarray:
    """(V,) weights (1 = average) -> (V, 3) uint8 on a blue (low) -> yellow (high) ramp, log10 from -3 to 3."""
    w = np.log10(np.clip(np.nan_to_num(weights, nan=0.0), 1e-3, 1e3))
    t = np.clip((w + 3) / 6, 0, 1)[:, None]
    low, mid, high = np.array([40, 40, 160.0]), np.array([40, 170, 120.0]), np.array([250, 220, 40.0])
    rgb = np.where(t < 0.5, low + (mid - low) * (t / 0.5), mid + (high - mid) * ((t - 0.5) / 0.5))
    return rgb.astype(np.uint8)


LEGEND_TICKS = {-3: "1e-3", -2: "0.01", -1: "0.1", 0: "1", 1: "10", 2: "100", 3: "1e3"}
"""log10 weight: label of the colour bar's ticks."""


def color_legend(height: int = 24, width: int = 256, ticks: bool = True) -> np.ndarray:
    """(height, width, 3) uint8 colour bar of :func:`weight_colors` (left: weight 1e-3, right: 1e3),
    with a tick and its label under it per power of ten (``ticks``: 20 px more, white)."""
    bar = np.repeat(weight_colors(10.0 ** np.linspace(-3, 3, width))[None], height, 0)
    if not ticks:
        return bar
    scale = np.full((20, width, 3), 255, np.uint8)
    for power, text in LEGEND_TICKS.items():
        x = round((power + 3) / 6 * (width - 1))
        scale[:5, max(0, x - 1) : x + 1] = 60
        (w, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.35, 1)
        left = int(np.clip(x - w / 2, 0, width - w))
        cv2.putText(scale, text, (left, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (40, 40, 40), 1, cv2.LINE_AA)
    return np.concatenate([bar, scale])


def vertex_colors(state: AppState) -> tuple[np.ndarray, np.ndarray | None]:
    """(Vr, 3) and (Vs, 3) uint8 colours of the reference and the selected source (None: no source)."""
    ref = state.meshes[state.reference]
    result = state.result
    if state.color_mode == "video colour":
        return video_colors(ref), (video_colors(state.meshes[state.selected]) if result is not None else None)
    if state.color_mode == "feature PCA":
        parts = [ref.mean_features()] + ([state.meshes[state.selected].mean_features()] if result is not None else [])
        colors = pca_colors(np.concatenate(parts))
        return colors[: len(ref.vertices)], (colors[len(ref.vertices):] if result is not None else None)
    if result is None:
        return weight_colors(np.ones(len(ref.vertices))), None
    if state.color_mode == "geometric weight":
        return weight_colors(result.geometric_weights_reference), weight_colors(result.geometric_weights_source)
    return weight_colors(result.weights_reference), weight_colors(result.weights_source)


def aligned_source(state: AppState) -> np.ndarray | None:
    """(V, 3) the selected source's vertices in the canonical frame, or None for the reference."""
    if state.result is None:
        return None
    return transform_points(state.result.reference_from_source, state.meshes[state.selected].vertices)


PLAUSIBLE_SIZE = (0.5, 2.0)
"""An aligned source whose diameter is outside this range of the reference's is flagged: the
videos show objects of one category, so a 20x shrink is a degenerate solution, not a small car."""


def size_ratio(state: AppState) -> float | None:
    """Diameter of the aligned source / the reference's (None for the reference itself)."""
    if state.result is None:
        return None
    source, reference = state.meshes[state.selected].vertices, state.meshes[state.reference].vertices
    return similarity_scale(state.result.reference_from_source) * diameter(source) / max(diameter(reference), 1e-12)


def plausibility_warning(state: AppState) -> str | None:
    """A one-line warning when the current transform is implausible (degenerate scale), else None."""
    ratio = size_ratio(state)
    if ratio is None or PLAUSIBLE_SIZE[0] <= ratio <= PLAUSIBLE_SIZE[1]:
        return None
    return (f"warning: the aligned source is {ratio:.2g}x the reference's size — a degenerate scale, so this transform is not "
            "plausible (try other alpha / tau, or mark the video failed)")


def video_colors(mesh) -> np.ndarray:
    """(V, 3) uint8 the mesh's vertex colours from its frames; grey for a mesh cached before they were kept."""
    return mesh.colors if mesh.colors is not None else np.full((len(mesh.vertices), 3), 128, np.uint8)


def default_color_mode(tau: float) -> str:
    """The colouring a page opens with: the video's colours where the weights are uniform (tau = inf:
    one colour for every vertex says nothing), else the appearance weights."""
    return "video colour" if math.isinf(tau) else "appearance weight"


def weights_vary(state: AppState) -> bool:
    """Whether the colours show weights that differ between vertices (the colour bar applies)."""
    return state.color_mode not in ("feature PCA", "video colour") and not math.isinf(state.tau)


def weight_legend(state: AppState) -> str:
    """What the vertex colours mean now (the colour bar is shown only when :func:`weights_vary`)."""
    if state.color_mode == "feature PCA":
        return "colours: a PCA of the vertex features fitted on both meshes (similar colour = similar features)"
    if state.color_mode == "video colour":
        missing = [s for s in (state.reference, state.selected) if state.meshes[s].colors is None]
        note = f" ({', '.join(missing)}: cached without colours, grey; --force rebuilds)" if missing else ""
        return "colours: each vertex's mean colour in its video's frames" + note
    if not weights_vary(state):
        return "uniform weights (tau = inf): every vertex weighs 1, so both meshes have one colour"
    return f"colours: the {state.color_mode} of each vertex, log scale: 1e-3 blue, 1 (average) green, 1e3 yellow"


def strongest_correspondences(state: AppState, k: int = 40, source_offset: np.ndarray | float = 0.0,
                              reference_offset: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(k, 2, 3) segments from the aligned source (moved by ``source_offset`` (3,)) to the reference
    (moved by ``reference_offset``) for the k heaviest correspondences, heaviest first, and their
    (k, 2, 3) uint8 colours: yellow for the heaviest, through orange, to red for the k-th."""
    result = state.result
    top = result.correspondences[np.argsort(-result.correspondence_weights, kind="stable")[:k]]
    segments = np.stack([aligned_source(state)[top[:, 0]] + source_offset, state.meshes[state.reference].vertices[top[:, 1]]
                         + reference_offset], 1)
    rank = np.linspace(0.0, 1.0, len(top))[:, None]
    colors = np.round((1 - rank) * np.array([255, 230, 40]) + rank * np.array([230, 30, 30])).astype(np.uint8)
    return segments, np.repeat(colors[:, None], 2, 1)


@dataclass(frozen=True)
class InitialView:
    """The page's first camera, each (3,) in the canonical frame: the reference video's mean
    image-up, the point it looks at, a camera position in the reference's first frame's direction,
    the screen's right (where the side-by-side copies go), and the reference's diameter."""

    up: np.ndarray
    look_at: np.ndarray
    position: np.ndarray
    right: np.ndarray
    diameter: float


VIEW_DISTANCE = 3.0
"""The first view's distance from what it looks at, in reference diameters."""


def initial_view(state: AppState, shift: float = 0.0) -> InitialView:
    """The first view of the reference, looking ``shift`` diameters right of its centre (the page
    passes the side copies' offset, so the overlay and both copies sit left of the control panel
    that covers the screen's right)."""
    video: Video = state.videos[state.reference]
    up = camera_up(video.camera_from_world)
    vertices = state.meshes[state.reference].vertices
    center = vertices.mean(0)
    first = camera_centers(video.frames[0].camera_from_world)
    direction = (first - center) / max(np.linalg.norm(first - center), 1e-9)
    right = np.cross(up, direction)  # the camera looks along -direction: forward x up is the screen's right
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-6 else video.frames[0].camera_from_world[0, :3]
    extent = diameter(vertices)
    look_at = center + shift * extent * right
    return InitialView(up, look_at, look_at + VIEW_DISTANCE * extent * direction, right, extent)


@dataclass(frozen=True)
class CameraView:
    """One frame's camera in the canonical frame: ``canonical_from_camera`` (4, 4) rigid (the
    similarity's scale is moved into the position), vertical field of view (radians), aspect W/H
    and a small RGB thumbnail (h, w, 3) uint8 (None when not asked for)."""

    canonical_from_camera: np.ndarray
    fov: float
    aspect: float
    thumbnail: np.ndarray | None


def camera_views(state: AppState, sequence: str, count: int = 6, thumbnail_width: int = 96, *,
                 thumbnails: bool = True) -> list[CameraView]:
    """``count`` evenly spaced cameras of ``sequence`` mapped into the canonical frame
    (``thumbnails=False``: poses only, no frame is read)."""
    import cv2

    T = np.eye(4) if sequence == state.reference else (
        state.result.reference_from_source if sequence == state.selected and state.result is not None else None)
    if T is None:
        raise UnsPoseError(f"video {sequence!r}: cameras are shown for the reference and the selected video only")
    video: Video = state.videos[sequence]
    out = []
    for i in video.evenly_spaced_frames(count):
        frame = video.frames[i]
        pose = rigid_part(T @ np.linalg.inv(frame.camera_from_world))
        h, w = frame.image_size
        thumb = cv2.resize(video.image(int(i)), (thumbnail_width, max(1, round(thumbnail_width * h / w))),
                           interpolation=cv2.INTER_AREA) if thumbnails else None
        out.append(CameraView(pose, 2 * math.atan(h / 2 / frame.K[1, 1]), w / h, thumb))
    return out
