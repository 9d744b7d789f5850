"""Speed benchmark: the main job's stages run cold, each beside its floor, with the accuracy that
must hold, in one run.

    python benchmarks/speed.py [--categories car chair mug] [--unseen bottle table bicycle] [--train car]
        [--viewer car] [--data sample_data]

Per category, in an empty OUT, ``align`` as the command runs it (:func:`uns_pose.align.stage.run_align`),
each of its progress stages timed (prepare, neural meshes, pairs, consensus and repair), and beside
each stage its floor, measured in the same run on the same inputs:

- neural meshes: the backbone's forward passes alone over the same crops (cropped beforehand);
- pairs: each pair's one product of view features (the (Va M) x (D + 2) by (D + 2) x (N Vb) product
  the pair terms cannot do without), and, where ``open3d`` is installed (the ``bench`` extra), Open3D
  FPFH + RANSAC + ICP on the same pairs: the peer a fresh pair is held against;
- the alignment's Acc30 against the labels (read here only to score; symmetry-aware where the
  label-free estimate found a symmetry), which a faster stage must keep.

``--train CATEGORY``: ``train`` on the aligned category, its time beside its floor (the bare
network's forward + backward over the same number of steps, ``benchmarks/pose.py``'s measure).
``--viewer CATEGORY``: seconds from ``python -m viewer`` on an empty OUT to its page answering,
beside the seconds to import the viewer (the floor of any page served by a Python process).
``--contention``: the pose network's bare training steps alone and with a second job doing the same
beside it, under OpenMP's spinning waits (as before) and the passive waits ``uns_pose`` sets.
``--unseen`` generates categories the sample does not have (``make-sample --seed 7``, 8 videos each),
as ``benchmarks/alignment.py`` does.

Ratios are of times measured in the same run, so they hold across machines that differ 2-3x in speed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import torch

from uns_pose.align.stage import AlignStageConfig, cached_extractor, run_align
from uns_pose.align.symmetry import fold_name
from uns_pose.data.labels import read_zsp_labels
from uns_pose.devices import cpu_kernels
from uns_pose.eval.alignment import AccuracyReport, alignment_errors
from uns_pose.features.backbone import FeatureConfig
from uns_pose.geometry.crop import crop_around_mask
from uns_pose.layout import DataLayout
from uns_pose.pose.train import NullLogger
from uns_pose.progress import RunProgress

REPO = Path(__file__).resolve().parents[1]


def backbone_floor(config: AlignStageConfig, aligned) -> tuple[float, int]:
    """(seconds, frames) of the backbone's forward passes alone over the crops the neural meshes
    used (the same frames, sizes and batches; the crops made beforehand, outside the clock)."""
    extractor = cached_extractor(config.features)
    size, margin = extractor.config.image_size, extractor.config.crop_margin
    seconds, frames = 0.0, 0
    for video in aligned.videos.values():
        picked = video.evenly_spaced_frames(config.neural.max_frames)
        crops = [crop_around_mask(video.image(j), video.mask(j), video.frames[j].K, size, margin)[:2] for j in picked]
        for i in range(0, len(crops), extractor.batch_size):
            images, masks = map(np.stack, zip(*crops[i : i + extractor.batch_size]))
            t0 = time.perf_counter()
            extractor(images, masks)
            seconds += time.perf_counter() - t0
        frames += len(crops)
    return seconds, frames


def product_floor(meshes, pairs) -> float:
    """Seconds of every pair's bare product of view features ((Va M) x (D + 2) by (D + 2) x (N Vb),
    the padded vectors of :func:`uns_pose.align.distances.vertex_feature_distances`), summed."""
    seconds = 0.0
    for source, reference in pairs:
        a, b = meshes[source], meshes[reference]
        left = torch.randn(a.features.shape[0] * a.features.shape[1], a.features.shape[2] + 2)
        right = torch.randn(b.features.shape[2] + 2, b.features.shape[0] * b.features.shape[1])
        t0 = time.perf_counter()
        left @ right
        seconds += time.perf_counter() - t0
    return seconds


def open3d_seconds(meshes, pairs) -> float | None:
    """Seconds of Open3D FPFH + RANSAC + ICP on the same pairs (None without open3d)."""
    try:
        from uns_pose.align.peers import open3d_fpfh_ransac_icp

        t0 = time.perf_counter()
        for source, reference in pairs:
            open3d_fpfh_ransac_icp(meshes[source].vertices, meshes[reference].vertices)
        return time.perf_counter() - t0
    except ImportError:
        return None


def accuracy(result, labels) -> str:
    """``Acc30`` of the alignment (``plain / symmetry-aware`` where a symmetry was found)."""
    a = result.alignment
    plain = AccuracyReport.from_errors(alignment_errors(a.reference_from_source, a.reference, labels).values())
    if a.symmetry is None or a.symmetry.order == 1:
        return f"{plain.acc30:.1f}"
    aware = AccuracyReport.from_errors(alignment_errors(a.reference_from_source, a.reference, labels, a.symmetry).values())
    return f"{plain.acc30:.1f} / {aware.acc30:.1f} (modulo its symmetry {fold_name(a.symmetry.order)})"


def bench_align(category: str, data: Path, features: FeatureConfig) -> tuple[list[str], object, AlignStageConfig]:
    """Table rows of one category's cold ``align`` (stage, seconds, floor, ratio), its result and config."""
    with tempfile.TemporaryDirectory(prefix="uns_pose_speed_") as out:
        config = AlignStageConfig(category=category, data=data, out=Path(out), features=features)
        bar = RunProgress(f"align {category}", enabled=False)
        t0 = time.perf_counter()
        result = run_align(config, progress=bar)
        total = time.perf_counter() - t0
        stages = {s.name: s for s in bar.snapshot()}
        names = list(result.meshes)
        meshes = {s: result.meshes[s] for s in names}
        pairs = sorted({tuple(sorted(p)) for p in result.alignment.pairwise})  # each aligned pair once
        forward, frames = backbone_floor(config, result)
        product = product_floor(meshes, pairs)
        peer = open3d_seconds(meshes, pairs)
        labels = read_zsp_labels(DataLayout(data).labels).get(category, {})
        mesh_s, pair_s = stages["neural meshes"].elapsed_s, stages["pairs"].elapsed_s
        n = len(pairs)
        rows = [
            f"| {category} | prepare ({stages['prepare'].total} videos) | {stages['prepare'].elapsed_s:.1f} | | |",
            f"| {category} | neural meshes ({len(names)} videos, {frames} frames) | {mesh_s:.1f} | {forward:.1f} "
            f"(the backbone's forward passes) | {mesh_s / forward:.2f} |",
            f"| {category} | pairs ({n}; ms a pair) | {pair_s:.1f} ({1000 * pair_s / n:.0f}) | {product:.1f} "
            f"({1000 * product / n:.0f}; the bare feature products) | {pair_s / product:.2f} |",
        ]
        if peer is not None:
            rows.append(f"| {category} | pairs: Open3D FPFH + RANSAC + ICP, same pairs (ms a pair) | {peer:.1f} "
                        f"({1000 * peer / n:.0f}) | ours / Open3D | {pair_s / peer:.2f} |")
        rows += [
            f"| {category} | consensus and repair | {stages['consensus and repair'].elapsed_s:.1f} | | |",
            f"| {category} | **align in all** (Acc30 {accuracy(result, labels) if labels else 'n/a'}) | **{total:.1f}** | | |",
        ]
        return rows, result, config


class _StepCounter(NullLogger):
    """A training logger that keeps the number of batches the training takes (its progress total)."""

    steps = 0

    def progress(self, done, total, epoch, epochs):
        self.steps = total


def bench_train(category: str, data: Path, features: FeatureConfig) -> list[str]:
    """Rows of a cold ``train`` (its alignment timed apart) beside its bare steps: the network's
    forward + backward alone, as many steps as the training takes."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    from pose import bare_step_seconds

    from uns_pose.pose.stage import TrainStageConfig, run_train

    with tempfile.TemporaryDirectory(prefix="uns_pose_speed_train_") as out:
        config = TrainStageConfig(category=category, data=data, out=Path(out), features=features)
        t0 = time.perf_counter()
        aligned = run_align(config, progress=False)
        align_s = time.perf_counter() - t0
        counter = _StepCounter()
        t0 = time.perf_counter()
        ckpt, _, _ = run_train(config, aligned=aligned, logger=counter, progress=False)
        train_s = time.perf_counter() - t0
        step_s = bare_step_seconds(config.train.learned, config.train.crop_size("learned"), len(ckpt.template.vertices))
        floor = counter.steps * step_s
        return [f"| {category} | align (before train) | {align_s:.1f} | | |",
                f"| {category} | train ({counter.steps} steps) | {train_s:.0f} | {floor:.0f} ({1000 * step_s:.0f} ms a bare step) | "
                f"{train_s / floor:.2f} |"]


def bench_viewer(category: str, data: Path) -> list[str]:
    """Rows of the seconds from ``python -m viewer`` (empty OUT, ``--no-pose``) to its page answering
    HTTP, and to the alignment view in it (the stages done behind the page)."""
    from viewer.headless import free_port, wait_until_ready

    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import viewer.__main__, viser"], check=True)
    imports = time.perf_counter() - t0
    port = free_port()
    with tempfile.TemporaryDirectory(prefix="uns_pose_speed_viewer_") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "viewer", "--category", category, "--data", str(data), "--out", out,
                                 "--port", str(port), "--no-pose"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            served = None
            while served is None and proc.poll() is None and time.perf_counter() - t0 < 600:
                try:
                    urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1).read(1)
                    served = time.perf_counter() - t0
                except OSError:
                    time.sleep(0.05)
            wait_until_ready(proc)
            ready = time.perf_counter() - t0
        finally:
            proc.kill()
            proc.wait()
    return [f"| {category} | `python -m viewer`, empty OUT: the page answers | {served:.1f} | {imports:.1f} (python imports the "
            f"viewer and viser) | {served / imports:.2f} |",
            f"| {category} | the same: the alignment view in the page (the stages behind it) | {ready:.1f} | | |"]


CONTENTION_STEPS = 12
"""Bare training steps each job times (after 2 that allocate)."""


def bare_steps_ms() -> float:
    """Median milliseconds of the pose network's bare training step (``benchmarks/pose.py``'s measure)."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    from pose import bare_step_seconds

    from uns_pose.pose.config import LearnedNetworkConfig

    return 1000 * bare_step_seconds(LearnedNetworkConfig(), 128, 1000, repeats=CONTENTION_STEPS)


def bench_contention() -> list[str]:
    """Rows of a bare training step alone and beside a second job, per OpenMP wait policy."""
    rows = []
    for policy, name in (("", "spinning waits (OpenMP's default, before)"), ("PASSIVE", "passive waits (uns_pose's default)")):
        env = {**os.environ, "OMP_WAIT_POLICY": policy}  # an empty value: libgomp's own default
        command = [sys.executable, __file__, "--bare-steps"]
        alone = float(subprocess.run(command, env=env, check=True, capture_output=True, text=True).stdout.split()[-1])
        jobs = [subprocess.Popen(command, env=env, stdout=subprocess.PIPE, text=True) for _ in range(2)]
        beside = [float(job.communicate()[0].split()[-1]) for job in jobs]
        rows += [f"| - | pose training step, {name}: alone (ms) | {alone:.0f} | | |",
                 f"| - | the same, two jobs at once (ms, each) | {beside[0]:.0f}, {beside[1]:.0f} | {alone:.0f} alone | "
                 f"{max(beside) / alone:.2f} |"]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--categories", nargs="*", default=["car", "chair", "mug"])
    parser.add_argument("--unseen", nargs="*", default=["bottle", "table", "bicycle"],
                        help="generated categories the sample does not have (none: skip)")
    parser.add_argument("--unseen-videos", type=int, default=8)
    parser.add_argument("--features", default="auto")
    parser.add_argument("--train", nargs="*", default=[], help="categories to train cold (minutes each)")
    parser.add_argument("--viewer", nargs="*", default=["car"], help="categories to time the viewer's first page on")
    parser.add_argument("--contention", action="store_true", help="time training steps alone and beside a second job")
    parser.add_argument("--bare-steps", action="store_true", help=argparse.SUPPRESS)  # a job of --contention
    args = parser.parse_args()
    if args.bare_steps:
        print(f"{bare_steps_ms():.1f}")
        return
    features = FeatureConfig(features=args.features)
    print(f"CPU kernels: {cpu_kernels()}; torch threads {torch.get_num_threads()}")
    header = ["| category | stage | seconds | floor (seconds), same run | ratio |", "|---|---|---|---|---|"]
    rows = []
    for category in args.viewer:
        rows += bench_viewer(category, args.data)
    for category in args.categories:
        rows += bench_align(category, args.data, features)[0]
    if args.unseen:
        from uns_pose.synthetic.generate import SampleConfig, make_sample

        with tempfile.TemporaryDirectory(prefix="uns_pose_unseen_") as root:
            make_sample(SampleConfig(out=Path(root), seed=7, categories=tuple(args.unseen), videos_per_category=args.unseen_videos,
                                     failing_videos=False, wild_per_category=0))
            for category in args.unseen:
                rows += bench_align(category, Path(root), features)[0]
    for category in args.train:
        rows += bench_train(category, args.data, features)
    if args.contention:
        rows += bench_contention()
    print("\n".join(header + rows))


if __name__ == "__main__":
    main()
