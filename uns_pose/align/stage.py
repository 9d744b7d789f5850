"""The ``align`` stage at the disk edge: prepare (cached) -> neural meshes (cached per video) ->
category alignment (cached) -> ``OUT/<category>/alignment/``.

Outputs: ``<sequence>.json`` per video — ``trans`` (4x4, maps the reference's world into this
sequence's world, as in the ZSP labels; scale allowed), ``seq``, ``reference_seq``,
``failure_score`` (degrees of cycle inconsistency), ``loss``, ``status`` — ``<sequence>.ply`` (the
mesh in the canonical frame = the reference's world), and ``summary.json`` (reference and variant
scores, every pairwise transform, the cache key). ``overrides.json`` (written by the viewer or by
hand: ``{"reference": seq | null, "failed": [seq, ...]}``) forces a reference or drops videos.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch

from uns_pose.align.category import DEFAULT_VARIANTS, CategoryAlignment, align_category
from uns_pose.align.config import AlignConfig
from uns_pose.align.graph import aligned_pairs, anchors_with_reference, choose_anchors, describe_tie, hubs
from uns_pose.align.pairs import DiskPairCache, ExecutorPairTasks
from uns_pose.align.repair import Repair
from uns_pose.align.solvers import variant_candidates
from uns_pose.align.stage_config import AlignStageConfig
from uns_pose.align.summary import alignment_from_summary, read_summary, summary_payload
from uns_pose.data.types import Video
from uns_pose.devices import resolve_device
from uns_pose.errors import UnsPoseError
from uns_pose.execution import make_executor
from uns_pose.features.backbone import FeatureConfig, backbone_family, make_extractor
from uns_pose.features.neural_mesh import NeuralMesh, NeuralMeshFiles, build_neural_mesh
from uns_pose.geometry.transforms import camera_up, transform_points
from uns_pose.io import (
    atomic_write_bytes,
    atomic_write_json,
    config_key,
    file_digest,
    read_cache,
    read_json,
    read_mesh,
    to_jsonable,
    write_mesh,
)
from uns_pose.layout import CategoryLayout
from uns_pose.progress import RunProgress, notice, run_progress
from uns_pose.reconstruct.prepare import kept_videos, prepare_category, skipped_frame_lines, video_fingerprint


@dataclass(frozen=True, kw_only=True)
class AlignStageResult:
    """The category alignment, the neural meshes it was computed from, and its cache key (what
    depends on the alignment — the pose model — keys its own cache by it)."""

    category: str
    out_dir: Path
    alignment: CategoryAlignment
    failed: dict
    backbone: str
    cached: bool
    meshes: NeuralMeshFiles
    """{sequence: NeuralMesh} of the aligned videos, read from their caches on access."""
    key: str
    videos: dict = field(default_factory=dict)
    """{sequence: Video} of the aligned videos, damaged frames left out (what later stages read)."""
    rejected: dict = field(default_factory=dict)
    """{sequence: reason} of the videos ``prepare`` rejected, for the table."""
    skipped_frames: dict = field(default_factory=dict)
    """{sequence: {frame_number: why}} of the damaged frames ``prepare`` left out."""

    @property
    def aligned_videos(self) -> list:
        """The :class:`Video` of every video the alignment placed (what the pose stage trains on)."""
        return [v for s, v in self.videos.items() if s in self.alignment.reference_from_source]


def read_overrides(layout: CategoryLayout) -> dict:
    """``{"reference": seq | None, "failed": [seq, ...]}`` from ``overrides.json`` (empty when absent)."""
    path = layout.overrides
    if not path.is_file():
        return {"reference": None, "failed": []}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise UnsPoseError(f"{path}: malformed JSON ({exc.msg}); expected {{\"reference\": ..., \"failed\": [...]}}") from None
    return {"reference": data.get("reference"), "failed": list(data.get("failed", []))}


def write_overrides(layout: CategoryLayout, reference: str | None, failed: list[str]) -> None:
    """Force ``reference`` (None: automatic) and leave out ``failed`` from the next alignment."""
    atomic_write_json(layout.overrides, {"reference": reference, "failed": sorted(set(failed))})


def load_neural_meshes(config: AlignStageConfig, videos: dict[str, Video], sequences: list[str], *,
                       progress: bool | RunProgress = True) -> tuple[NeuralMeshFiles, dict, str]:
    """Neural meshes of ``sequences`` (cached in ``OUT/<category>/<seq>/neural_mesh.npz``) from
    ``videos`` (:func:`uns_pose.reconstruct.prepare.kept_videos`), one task per video on the
    configured executor (a GPU task where Ray has GPUs). Each task writes its mesh to the cache
    and hands back only its backbone's name, so the features never pass through the driver.

    Returns {sequence: mesh} read from the caches on access (in the order of ``sequences``),
    {sequence: error} for the videos that failed, and the backbone name."""
    built, failed = {}, {}
    executor = make_executor(config.execution)
    tasks = [(seq, videos.get(seq), config) for seq in sequences]
    with run_progress(progress, f"neural meshes {config.category}") as bar:
        bar.stage("neural meshes", len(tasks))
        for index, result in executor.map(cached_neural_mesh, tasks, sequences, desc=f"neural meshes {config.category}", gpu=True):
            if isinstance(result, UnsPoseError):
                failed[sequences[index]] = str(result)
            else:
                built[sequences[index]] = result
            bar.tick("neural meshes")
    meshes = NeuralMeshFiles({s: config.layout.neural_mesh(s) for s in sequences if s in built})
    backbone = next(iter(built.values())) if built else config.features.features
    return meshes, failed, backbone


def cached_neural_mesh(seq: str, video: Video | None, config: AlignStageConfig) -> str:
    """:func:`neural_mesh_of` as an executor task: the mesh stays in its cache file; the backbone's name comes back."""
    return neural_mesh_of(seq, video, config).backbone


def neural_mesh_of(seq: str, video: Video | None, config: AlignStageConfig) -> NeuralMesh:
    """One video's neural mesh: the cache when its key (features, neural-mesh settings, backbone, the
    mesh file's and the frames' content) matches, else built from ``video`` and written (atomically)
    to the cache."""
    layout = config.layout
    if video is None:
        raise UnsPoseError(f"sequence {seq}: no longer readable in {config.data}")
    extractor = cached_extractor(config.features)
    # what changes the numbers: not the batch size or the device, and bf16 as it resolved on this machine
    features_key = {k: v for k, v in config.features.__dict__.items() if k not in ("batch_size", "device")} | {"bf16": extractor.bf16}
    cache, key_path = layout.neural_mesh(seq), layout.neural_mesh_key(seq)
    # The mesh file and every frame's content (what the features are sampled from), never their mtimes.
    key = config_key(features_key, config.neural, extractor.name, file_digest(layout.mesh(seq)), video_fingerprint(video))
    if not config.force and read_cache(key_path, Path.read_text) == key:
        cached = read_cache(cache, NeuralMesh.load)
        if cached is not None:
            return cached
    vertices, faces = read_mesh(layout.mesh(seq))
    neural = build_neural_mesh(video, vertices, faces, extractor, config.neural)
    neural.save(cache)
    atomic_write_bytes(key_path, key.encode())
    return neural


_EXTRACTORS: dict = {}


def cached_extractor(features: FeatureConfig):
    """One backbone per process and feature config (a Ray worker loads its weights once, not per video)."""
    if features not in _EXTRACTORS:
        _EXTRACTORS[features] = make_extractor(features)
    return _EXTRACTORS[features]


def run_align(config: AlignStageConfig, *, progress: bool | RunProgress = True) -> AlignStageResult:
    """Prepare if needed, build neural meshes, align, write ``OUT/<category>/alignment/``; one
    progress bar for all of it (videos prepared, neural meshes, pairs)."""
    device = resolve_device(config.features.device)  # --device cuda without a GPU: refused before any work
    with run_progress(progress, f"align {config.category}") as bar:
        return _run_align(config, device, bar)


def _run_align(config: AlignStageConfig, device: torch.device, progress: RunProgress) -> AlignStageResult:
    report = prepare_category(config.prepare_config(), progress=progress)
    layout = config.layout
    overrides = read_overrides(layout)
    reference = config.reference or overrides["reference"]
    sequences = [s for s in report.kept if s not in overrides["failed"]]
    failed = {s: "marked failed by the user" for s in overrides["failed"] if s in report.kept}
    videos = kept_videos(config, report)
    meshes, mesh_failed, backbone = load_neural_meshes(config, videos, sequences, progress=progress)
    names = list(meshes)
    failed.update(mesh_failed)
    aligned_videos = {s: videos[s] for s in names}
    rejected = {v.sequence: v.reason for v in report.videos if not v.kept}
    skipped = {v.sequence: v.skipped_frames for v in report.videos if v.skipped_frames}
    if len(meshes) < 2:
        raise UnsPoseError(
            f"category {config.category}: {len(meshes)} video(s) survived filtering and meshing; at least 2 are needed to align"
        )
    if reference is not None and reference not in meshes:
        raise UnsPoseError(
            f"reference {reference!r}: not among the aligned videos of {config.category} ({', '.join(meshes)})"
        )
    if config.pairs not in ("auto", "all", "anchors"):
        raise UnsPoseError(f"pairs {config.pairs!r}: expected auto, all or anchors")
    anchors = None
    if config.pairs == "anchors" or (config.pairs == "auto" and len(meshes) > config.all_pairs_up_to):
        anchors = anchors_by_coverage(report, names, config.anchors)
    if config.anchor_rounds not in (1, 2):
        raise UnsPoseError(f"anchor_rounds {config.anchor_rounds}: expected 1 or 2")
    # Every option that decides the result is in the key (alignment_settings), with what they resolved to here.
    key = config_key(alignment_settings(config), anchors, reference, sorted(failed), backbone,
                     [file_digest(layout.neural_mesh(s)) for s in names])
    summary_path = layout.alignment_summary
    cached = None if config.force else read_cache(summary_path, read_summary)
    if cached is not None and cached[0] == key:
        return AlignStageResult(category=config.category, out_dir=layout.root, alignment=cached[1], failed=failed, backbone=backbone,
                                cached=True, meshes=meshes, key=key, videos=aligned_videos, rejected=rejected, skipped_frames=skipped)
    align_config, variants = variant_rule(config.align, backbone, config.auto_variant)
    cache = DiskPairCache(layout, align_config, backbone)
    executor = make_executor(config.execution)
    # In this process align_category solves the pairs itself, and its solvers keep their pair terms
    # for the repair's category loss; elsewhere (Ray) the pairs are solved into the cache first.
    tasks = None if executor.in_process else ExecutorPairTasks(config, executor, cache, progress=progress)
    if tasks is not None:
        tasks.solve(aligned_pairs(names, anchors_with_reference(names, anchors, reference)), variant_candidates(align_config, variants))
    result = align_category(meshes, align_config, variants=variants, reference=reference, consensus=config.consensus, progress=progress,
                            cache=cache, anchors=anchors, up=up_axes(videos, names), symmetry=config.symmetry,
                            repair=config.repair, device=device, anchor_rounds=config.anchor_rounds, tasks=tasks)
    for seq in meshes:
        mesh = meshes[seq]
        T = result.reference_from_source[mesh.sequence]
        atomic_write_json(
            layout.alignment_record(mesh.sequence),
            {
                "trans": np.linalg.inv(T),
                "seq": mesh.sequence,
                "reference_seq": result.reference,
                "reference_from_source": T,
                "failure_score": result.failure_score[mesh.sequence],
                "failure_score_symmetric": result.failure_score_symmetric[mesh.sequence],
                "symmetry_order": result.symmetry_order,
                "repair": None if mesh.sequence not in result.repairs else result.repairs[mesh.sequence].to_json(),
                "loss": result.loss[mesh.sequence],
                "status": "reference" if mesh.sequence == result.reference else "aligned",
                "alpha": result.alpha,
                "tau": result.tau,
                "features": backbone,
            },
        )
        write_mesh(layout.canonical_mesh(mesh.sequence), transform_points(T, mesh.vertices), mesh.faces)
    for seq, reason in failed.items():
        atomic_write_json(
            layout.alignment_record(seq),
            {"trans": None, "seq": seq, "reference_seq": result.reference, "failure_score": None, "status": "failed", "reason": reason},
        )
    remove_stale_records(layout, set(names) | set(failed))
    atomic_write_json(summary_path, summary_payload(result, key, backbone, failed) | {"settings": alignment_settings(config)})
    return AlignStageResult(category=config.category, out_dir=layout.root, alignment=result, failed=failed, backbone=backbone,
                            cached=False, meshes=meshes, key=key, videos=aligned_videos, rejected=rejected, skipped_frames=skipped)


NOT_IN_KEY = ("category", "data", "out", "force", "execution")
"""The options of :class:`AlignStageConfig` that say where an alignment goes and how it runs, not
what it is. Every other option is part of its cache key, a new one included unless added here (the
rule of every stage's key: list what cannot change the result)."""


def alignment_settings(config: AlignStageConfig) -> dict:
    """The options that made an alignment (every field of :class:`AlignStageConfig` but
    :data:`NOT_IN_KEY`, the features without their batch size and device): its cache key's
    config, which ``summary.json`` records."""
    settings = to_jsonable({f.name: getattr(config, f.name) for f in fields(AlignStageConfig) if f.name not in NOT_IN_KEY})
    settings["features"] = {k: v for k, v in settings["features"].items() if k not in ("batch_size", "device")}
    return settings


def settings_differences(made: dict, asked: dict, prefix: str = "") -> list[str]:
    """``"--name made (asked)"`` for every option whose value differs between two
    :func:`alignment_settings`-style records, nested options dotted (``--align.alpha``)."""
    out = []
    for name in sorted(set(made) | set(asked)):
        a, b = made.get(name), asked.get(name)
        if isinstance(a, dict) and isinstance(b, dict):
            out += settings_differences(a, b, f"{prefix}{name}.")
        elif a != b:
            out.append(f"--{prefix}{name.replace('_', '-')} {a} (this command: {b})")
    return out


def existing_alignment(config: AlignStageConfig, *, progress: bool | RunProgress = True) -> tuple[AlignStageResult, list[str]] | None:
    """The alignment already in ``OUT/<category>/alignment/``, whatever settings made it, with the
    neural meshes on disk it was computed from — nothing is re-solved or rewritten — and how its
    settings differ from ``config``'s (:func:`settings_differences`). None when there is none that
    loads, or one of its videos or meshes is gone (then only :func:`run_align` can make one)."""
    layout = config.layout
    summary = read_cache(layout.alignment_summary, read_json)
    if summary is None:
        return None
    try:
        alignment = alignment_from_summary(summary)
        failed, backbone, key = dict(summary["failed"]), str(summary["features"]), str(summary["key"])
    except (KeyError, TypeError, ValueError) as exc:
        notice(f"notice: {layout.alignment_summary} does not load ({exc}); aligning again")
        return None
    paths = {s: layout.neural_mesh(s) for s in alignment.reference_from_source}
    if not all(path.is_file() for path in paths.values()):
        return None
    report = prepare_category(config.prepare_config(), progress=progress)
    videos = kept_videos(config, report)
    if not set(paths) <= set(videos):
        return None
    differences = (settings_differences(summary["settings"], alignment_settings(config)) if "settings" in summary
                   else ["its settings (not recorded by the version that wrote it)"])
    unaligned = [s for s in report.kept if s not in paths and s not in failed]
    if unaligned:
        more = ", ..." if len(unaligned) > 3 else ""
        differences.append(f"{len(unaligned)} video(s) kept now but not in it ({', '.join(unaligned[:3])}{more})")
    result = AlignStageResult(category=config.category, out_dir=layout.root, alignment=alignment, failed=failed, backbone=backbone,
                              cached=True, meshes=NeuralMeshFiles(paths), key=key, videos={s: videos[s] for s in paths},
                              rejected={v.sequence: v.reason for v in report.videos if not v.kept},
                              skipped_frames={v.sequence: v.skipped_frames for v in report.videos if v.skipped_frames})
    return result, differences


def anchors_by_coverage(report, sequences: list[str], k: int) -> list[str]:
    """The ``k`` of ``sequences`` whose cameras cover the most viewpoints (filter rule c's value in ``report``)."""
    coverage = {v.sequence: v.rules["viewpoint_coverage"]["value"] for v in report.videos if v.kept}
    return choose_anchors({s: coverage[s] for s in sequences}, k)


def up_axes(videos: dict[str, Video], sequences: list[str]) -> dict[str, np.ndarray]:
    """{sequence: (3,) the mean image-up of its cameras}: each candidate reference's world up, for the symmetry estimate."""
    return {s: camera_up(videos[s].camera_from_world) for s in sequences}


def remove_stale_records(layout: CategoryLayout, current: set[str]) -> list[Path]:
    """Delete ``alignment/<seq>.json`` and ``<seq>.ply`` of videos outside ``current`` (dropped since an
    earlier run), so no file says "aligned" for a video this alignment left out. Returns them."""
    keep = {layout.alignment_summary, layout.overrides, layout.align_config}
    stale = [path for pattern in ("*.json", "*.ply") for path in layout.alignment_dir.glob(pattern)
             if path not in keep and path.stem not in current]
    for path in stale:
        path.unlink(missing_ok=True)
    return stale


def variant_rule(align: AlignConfig, backbone: str, auto: bool) -> tuple[AlignConfig, tuple]:
    """(config, candidate variants) of the automatic choice for a backbone."""
    if not auto:
        return align, ()
    if backbone_family(backbone) == "offline":
        return replace(align, tau=math.inf), ()
    return align, DEFAULT_VARIANTS


def _repair_status(repair: Repair) -> str:
    """What the repair did to one video, for the table's status column."""
    loss = f"category loss {repair.loss_before:.3f} -> {repair.loss_after:.3f}"
    if repair.tied:
        loss += f"; tied with {', '.join(repair.tied)} within the tolerance"
    if repair.reason == "ambiguous turn":
        return (f", turned ({repair.candidate}, the category being ambiguous about up; {loss})" if repair.changed else
                f"; the category loss prefers {repair.candidate} ({loss}), not adopted (--repair.no-adopt)")
    return (f", flagged, repaired ({repair.candidate}; {loss})" if repair.changed else
            f", flagged; best candidate {repair.candidate} ({loss}), not adopted (--repair.no-adopt)" if repair.suggested else
            f", flagged, kept (no candidate lowers the category loss {repair.loss_before:.3f})")


def format_alignment_table(result: AlignStageResult) -> str:
    a = result.alignment
    anchors = hubs(a.pairwise, list(a.reference_from_source))  # every video when all pairs were aligned
    lines = [
        f"category {result.category}: reference {a.reference} (chosen by cycle consistency), features {result.backbone}, "
        f"alpha={a.alpha:g} tau={a.tau:g}" + (" [cached]" if result.cached else ""),
        *(f"tie: {describe_tie(choice, tied)}" for choice, tied in a.ties.items()),
        f"pairs: {len(a.pairwise) // 2} aligned" + ("" if len(anchors) == len(a.reference_from_source) else
                                                     f", every video to the anchors {', '.join(anchors)}"),
        "symmetry: " + ("not estimated" if a.symmetry is None else a.symmetry.describe())
        + f"; repair flags failure scores modulo symmetry above {a.repair_threshold:.1f} deg (the category's median + 3 MAD)",
        f"{'sequence':<24} {'failure score (deg)':>19} {'modulo symmetry':>15} {'loss':>8}  status"
        "  (failure score: median disagreement with the paths through other videos)",
    ]
    rows = sorted(a.failure_score, key=lambda s: -a.failure_score[s])
    for s in rows:
        status = "reference" if s == a.reference else "aligned"
        if s in a.repairs:
            status += _repair_status(a.repairs[s])
        lines.append(f"{s:<24} {a.failure_score[s]:19.1f} {a.failure_score_symmetric.get(s, a.failure_score[s]):15.1f} "
                     f"{a.loss[s]:8.4f}  {status}")
    for s, reason in result.failed.items():
        lines.append(f"{s:<24} {'-':>19} {'-':>15} {'-':>8}  failed: {reason}")
    for s, reason in result.rejected.items():
        lines.append(f"{s:<24} {'-':>19} {'-':>15} {'-':>8}  rejected by prepare: {reason}")
    lines += skipped_frame_lines(result.skipped_frames)
    lines.append(f"results in {result.out_dir / 'alignment'}")
    return "\n".join(lines)
