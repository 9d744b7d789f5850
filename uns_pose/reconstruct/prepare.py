"""The ``prepare`` stage: filter -> clean -> mesh for every video of a category, cached per video.

Outputs under ``OUT/<category>/``: ``filter.json`` (every video: kept or rejected, each rule's
value, the reason, or the error that stopped it) and, per kept video, ``<sequence>/mesh.ply``
(world frame), ``<sequence>/points_clean.ply`` and ``<sequence>/prepare.json`` (stats and the
cache key). A video is recomputed only when its inputs or the config change; one that failed
is retried on the next run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import tyro

from uns_pose.data.co3d import read_category
from uns_pose.data.filters import FilterConfig, filter_video
from uns_pose.data.images import write_point_cloud
from uns_pose.data.types import Video
from uns_pose.errors import UnsPoseError
from uns_pose.execution import ExecutorConfig, make_executor
from uns_pose.io import atomic_write_json, config_key, file_digest, read_cache, read_json, write_mesh
from uns_pose.layout import CategoryLayout
from uns_pose.progress import RunProgress, run_progress
from uns_pose.reconstruct.config import ReconstructConfig
from uns_pose.reconstruct.mesh import reconstruct_mesh

CACHE_VERSION = 2


@dataclass(frozen=True)
class PrepareConfig:
    """Filter and reconstruct every video of one category."""

    category: str = "car"
    """Category folder under ``data``."""
    data: Path = Path("sample_data")
    """CO3D-layout root."""
    out: Path = Path("outputs")
    """Where caches and results go (``OUT/<category>/...``)."""
    filter: FilterConfig = field(default_factory=FilterConfig)
    reconstruct: ReconstructConfig = field(default_factory=ReconstructConfig)
    force: bool = False
    """Recompute even when a cached result matches."""
    min_frames: int = 5
    """A video with fewer readable frames is rejected (damaged frames are skipped and reported);
    whether the rest still sees the object from enough sides is filter rule c's call."""
    execution: tyro.conf.OmitArgPrefixes[ExecutorConfig] = field(default_factory=ExecutorConfig)
    """Where the per-video (and per-pair) work runs; no cache key depends on it."""

    @property
    def layout(self) -> CategoryLayout:
        """Where this category's outputs go (``OUT/<category>/...``)."""
        return CategoryLayout(self.out, self.category)


@dataclass(kw_only=True, frozen=True)
class VideoReport:
    """What ``prepare`` did with one video (one row of the printed table)."""

    sequence: str
    kept: bool
    reason: str
    rules: dict = field(default_factory=dict)
    error: str | None = None
    points_in: int | None = None
    points_kept: int | None = None
    faces: int | None = None
    watertight: bool | None = None
    skipped_frames: dict = field(default_factory=dict)
    """{frame_number: why} of the damaged frames left out."""
    cached: bool = False
    seconds: float = 0.0
    timings: dict = field(default_factory=dict)

    def skipped(self) -> list[int]:
        """Frame numbers of the damaged frames left out."""
        return sorted(self.skipped_frames)

    def to_json(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("sequence", "cached")}


@dataclass(frozen=True)
class PrepareReport:
    category: str
    out_dir: Path
    videos: tuple[VideoReport, ...]

    @property
    def kept(self) -> list[str]:
        return [v.sequence for v in self.videos if v.kept]


def _decodes_at_size(path: Path | None, h: int, w: int) -> str | None:
    """Why the image at ``path`` is unusable (missing, undecodable, not H x W), or None if it is fine.

    Decoded at 1/8 resolution (JPEG DCT scaling): fast, and still catches truncated or corrupt files."""
    if path is None:
        return "has no mask; masks are required"
    if not path.is_file():
        return f"{path} is missing"
    data = np.fromfile(path, dtype=np.uint8)
    small = cv2.imdecode(data, cv2.IMREAD_REDUCED_GRAYSCALE_8) if data.size else None
    if small is None:
        return f"{path} cannot be decoded (truncated or corrupt?)"
    # JPEG rounds the 1/8 size up, other formats down.
    if small.shape[0] not in (h // 8, -(-h // 8)) or small.shape[1] not in (w // 8, -(-w // 8)):
        return f"{path}: size does not match the annotated {h}x{w} (HxW)"
    return None


def damaged_frames(video: Video) -> dict[int, str]:
    """{frame_number: why} for every frame whose image or mask is missing, does not decode or has
    another size than annotated; the other frames are usable (cameras were checked on reading)."""
    damaged = {}
    for frame in video.frames:
        h, w = frame.image_size
        why = _decodes_at_size(frame.image_path, h, w)
        mask_why = None if why else _decodes_at_size(frame.mask_path, h, w)
        if why or mask_why:
            damaged[frame.frame_number] = why if why else f"mask {mask_why}"
    return damaged


def without_frames(video: Video, frame_numbers) -> Video:
    """``video`` without the frames numbered ``frame_numbers`` (the damaged ones ``prepare`` skipped)."""
    drop = set(frame_numbers)
    return replace(video, frames=tuple(f for f in video.frames if f.frame_number not in drop)) if drop else video


def video_fingerprint(video: Video) -> list:
    """Inputs that invalidate a cached result: cameras, and the content digest of every file."""
    stamp = lambda p: None if p is None else file_digest(p)  # noqa: E731
    return [
        np.round(video.camera_from_world, 9).tolist(),
        np.round(video.K, 6).tolist(),
        [[stamp(f.image_path), stamp(f.mask_path)] for f in video.frames],
        stamp(video.point_cloud_path),
    ]


def _read_record(path: Path) -> tuple[str, VideoReport]:
    """(cache key, report) of a ``prepare.json``; raises when it is malformed or incomplete."""
    record = read_json(path)
    report = record["report"]
    skipped = {int(k): v for k, v in report.pop("skipped_frames", {}).items()}  # JSON keys are strings
    return record["key"], VideoReport(sequence=path.parent.name, cached=True, skipped_frames=skipped, **report)


def prepare_video(video: Video, config: PrepareConfig) -> VideoReport:
    """Filter and, if kept, reconstruct one video; reuses ``OUT/<category>/<seq>/`` when its key matches."""
    layout = config.layout
    settings = {"version": CACHE_VERSION, "filter": config.filter, "reconstruct": config.reconstruct, "min_frames": config.min_frames}
    key = config_key(settings, video_fingerprint(video))
    meta_path = layout.prepare_record(video.sequence)
    cached = None if config.force else read_cache(meta_path, _read_record)
    if cached is not None and cached[0] == key and (not cached[1].kept or layout.mesh(video.sequence).is_file()):
        return cached[1]
    report = _filter_and_reconstruct(video, config)
    atomic_write_json(meta_path, {"key": key, "report": report.to_json()})
    return report


def _filter_and_reconstruct(video: Video, config: PrepareConfig) -> VideoReport:
    """The verdict on one video from its readable frames, and its mesh (written) if kept."""
    layout = config.layout
    start = time.perf_counter()
    damaged = damaged_frames(video)
    usable = len(video) - len(damaged)
    if usable < config.min_frames:
        return VideoReport(
            sequence=video.sequence,
            kept=False,
            reason=f"only {usable} of {len(video)} frames are readable (at least {config.min_frames} needed)",
            skipped_frames=damaged,
            seconds=time.perf_counter() - start,
        )
    video = without_frames(video, damaged)
    masks = [video.mask(i) for i in range(len(video))]
    verdict = filter_video(video, masks, config.filter)
    rules = verdict.to_json()["rules"]
    if not verdict.kept:
        return VideoReport(
            sequence=video.sequence,
            kept=False,
            reason=verdict.reason,
            rules=rules,
            skipped_frames=damaged,
            seconds=time.perf_counter() - start,
        )
    points, _ = video.point_cloud()
    mesh = reconstruct_mesh(points, video.camera_from_world, video.K, masks, config.reconstruct, name=video.sequence)
    write_point_cloud(layout.points_clean(video.sequence), mesh.points_clean)
    write_mesh(layout.mesh(video.sequence), mesh.vertices, mesh.faces)
    return VideoReport(
        sequence=video.sequence,
        kept=True,
        reason="kept",
        rules=rules,
        skipped_frames=damaged,
        points_in=mesh.points_in,
        points_kept=mesh.points_kept,
        faces=int(len(mesh.faces)),
        watertight=mesh.watertight,
        seconds=time.perf_counter() - start,
        timings={k: round(v, 4) for k, v in mesh.timings.items()},
    )


def prepare_category(config: PrepareConfig, *, progress: bool | RunProgress = True) -> PrepareReport:
    """Run ``prepare`` on every video of ``config.category``; a video that fails is reported with
    its error and the others go on. Writes ``filter.json`` after every video, so nothing computed
    is lost if the run stops. ``progress``: a bar of its own, none, or a stage of the caller's."""
    layout = config.layout
    category = read_category(Path(config.data), config.category)
    reports: dict[str, VideoReport] = {
        name: VideoReport(sequence=name, kept=False, reason=f"error: {msg}", error=msg) for name, msg in category.errors.items()
    }

    def save() -> None:
        atomic_write_json(layout.filter_report, {
            "category": config.category,
            "data": str(config.data),
            "config": {"filter": config.filter, "reconstruct": config.reconstruct},
            "videos": {name: reports[name].to_json() for name in sorted(reports)},
        })

    videos = category.videos
    executor = make_executor(config.execution)
    with run_progress(progress, f"prepare {config.category}") as bar:
        bar.stage("prepare", len(videos))
        for index, result in executor.map(prepare_video, [(v, config) for v in videos], [v.sequence for v in videos],
                                          desc=f"prepare {config.category}"):
            name = videos[index].sequence
            reports[name] = (
                VideoReport(sequence=name, kept=False, reason=f"error: {result}", error=str(result))
                if isinstance(result, UnsPoseError)
                else result
            )
            save()
            bar.tick("prepare")
    save()
    return PrepareReport(config.category, layout.root, tuple(reports[n] for n in sorted(reports)))


def kept_videos(config: PrepareConfig, report: PrepareReport) -> dict[str, Video]:
    """{sequence: video} of the videos ``prepare`` kept, without the damaged frames it skipped:
    what every later stage reads."""
    skipped = {v.sequence: v.skipped() for v in report.videos}
    videos = read_category(Path(config.data), config.category, sequences=report.kept).videos
    return {v.sequence: without_frames(v, skipped[v.sequence]) for v in videos if v.sequence in skipped}


def format_table(report: PrepareReport) -> str:
    """The table ``prepare`` prints: verdict and reason, rule a's two measures (pixel coverage and
    span, the one that decides starred), points before/after cleaning, faces, watertight."""
    head = (f"{'sequence':<24} {'verdict':<8} {'coverage':>8} {'span':>7} {'points in':>9} {'kept':>6} {'faces':>5} {'watertight':>10} "
            f"{'time':>6}  reason")
    lines = [head, "-" * len(head)]
    for v in report.videos:
        verdict = "kept" if v.kept else ("error" if v.error else "rejected")
        fmt = lambda x: "-" if x is None else str(x)  # noqa: E731
        seconds = "cached" if v.cached else f"{v.seconds:.1f}s"
        lines.append(f"{v.sequence:<24} {verdict:<8} {_rule_cell(v.rules, 'mask_coverage'):>8} {_rule_cell(v.rules, 'object_span'):>7} "
                     f"{fmt(v.points_in):>9} {fmt(v.points_kept):>6} {fmt(v.faces):>5} {fmt(v.watertight):>10} {seconds:>6}  "
                     f"{'' if v.kept else v.reason}")
    lines += skipped_frame_lines({v.sequence: v.skipped_frames for v in report.videos})
    kept = len(report.kept)
    lines.append(f"{kept} of {len(report.videos)} videos kept; results in {report.out_dir}")
    return "\n".join(lines)


def _rule_cell(rules: dict | None, name: str) -> str:
    """A rule's measured value in percent, starred when it is the one that decides ("-": not measured)."""
    rule = (rules or {}).get(name)
    if rule is None:
        return "-"
    return f"{100 * rule['value']:.1f}%" + ("*" if rule.get("applied", True) else " ")


def skipped_frame_lines(skipped: dict) -> list[str]:
    """One line per damaged frame left out: {sequence: {frame_number: why}} -> lines."""
    return [f"skipped {sequence} frame {number}: {why}" for sequence, frames in skipped.items() for number, why in frames.items()]
