"""Scale benchmark: one generated category of N small videos (N = 24, 48, 96 by default), prepare +
neural meshes + align timed for the ``local`` and ``ray`` executors (Ray with 1 and 2 CPUs) and for
``--pairs all`` vs ``anchors``, with the peak memory of the whole process tree (Ray's workers
included) and Acc30 against the generator's labels; then a cost model fitted to the local runs
(seconds per video, per pair) and its projection to a 300-video CO3D category.

    python benchmarks/scale.py [--sizes 24 48 96] [--all-up-to 48] [--anchors 8] [--frames 8] [--work DIR]

Every configuration starts from an empty output folder (nothing cached). ``all`` pairs are timed
up to ``--all-up-to`` videos (above that they would take hours here; the fitted model says how long).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import psutil
import torch
from scipy.optimize import nnls

from uns_pose.align.stage import AlignStageConfig, load_neural_meshes, run_align
from uns_pose.data.labels import read_sample_labels
from uns_pose.eval.alignment import alignment_errors
from uns_pose.execution import ExecutorConfig
from uns_pose.features.backbone import FeatureConfig
from uns_pose.layout import DataLayout
from uns_pose.reconstruct.prepare import kept_videos, prepare_category
from uns_pose.synthetic.generate import SampleConfig, make_sample


class PeakMemory:
    """Peak resident memory (bytes) of process ``pid`` and all its descendants, sampled every 0.2 s."""

    def __init__(self, pid: int):
        self.pid, self.peak, self._stop = pid, 0, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        try:
            root = psutil.Process(self.pid)
        except psutil.Error:
            return
        while not self._stop.is_set():
            total = 0
            try:
                tree = [root] + root.children(recursive=True)
            except psutil.Error:
                tree = []
            for p in tree:
                try:
                    total += p.memory_info().rss
                except psutil.Error:
                    pass
            self.peak = max(self.peak, total)
            self._stop.wait(0.2)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


@dataclass
class Run:
    videos: int
    executor: str
    pairs: str
    prepare_s: float
    meshes_s: float
    align_s: float
    pairs_solved: int
    acc30: float
    peak_gb: float

    @property
    def total_s(self) -> float:
        return self.prepare_s + self.meshes_s + self.align_s


def run_once(data: Path, out: Path, n: int, executor: ExecutorConfig, pairs: str, anchors: int) -> Run:
    """Prepare, neural meshes and align of ``data``'s car category into an empty ``out``, in a fresh
    process (so one configuration's memory is not another's), its process tree's peak memory sampled."""
    shutil.rmtree(out, ignore_errors=True)
    label = executor.executor + ("" if executor.executor == "local" else f" ({executor.num_cpus} CPU)")
    print(f"[{n} videos] {label}, pairs {pairs} ...", file=sys.stderr, flush=True)
    cmd = [sys.executable, __file__, "--one", str(data), str(out), executor.executor, str(executor.num_cpus or 0), pairs, str(anchors)]
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    with PeakMemory(child.pid) as memory:
        stdout, _ = child.communicate()
    if child.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit status {child.returncode}")
    times = json.loads(stdout.strip().splitlines()[-1])
    return Run(n, label, pairs, *times, memory.peak / 1e9)


def one_configuration(data: Path, out: Path, executor: ExecutorConfig, pairs: str, anchors: int) -> list:
    """(prepare s, meshes s, align s, pairs solved, Acc30) of one run (the ``--one`` child process)."""
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    config = AlignStageConfig(category="car", data=data, out=out, features=FeatureConfig(features="offline"), execution=executor,
                              pairs=pairs, anchors=anchors)
    t0 = time.perf_counter()
    report = prepare_category(config.prepare_config(), progress=False)
    t1 = time.perf_counter()
    load_neural_meshes(config, kept_videos(config, report), list(report.kept), progress=False)
    t2 = time.perf_counter()
    result = run_align(config, progress=False)  # prepare and meshes cached now: the pairs and the category
    t3 = time.perf_counter()
    sequences, _ = read_sample_labels(DataLayout(data).labels, "car")
    errors = alignment_errors(result.alignment.reference_from_source, result.alignment.reference, sequences)
    solved = len(list((out / "car" / "alignment" / "pairs").glob("*.json")))
    return [t1 - t0, t2 - t1, t3 - t2, solved, 100 * float(np.mean([e < 30 for e in errors.values()]))]


def fit_cost_model(runs: list[Run]) -> tuple[str, float, float, float]:
    """(the runs it is fitted to, seconds per video for prepare + meshes, seconds per pair, constant):
    least squares on align time = per_pair x pairs + constant over the Ray runs on 1 CPU (one
    core's throughput: Ray gives a 1-CPU task one thread), or the local runs without them; both
    terms kept non-negative (the category-level work grows faster than the pairs, which an
    unconstrained fit over two sizes turned into a negative constant)."""
    label = "ray (1 CPU)" if any(r.executor == "ray (1 CPU)" for r in runs) else "local"
    runs_of_executor = [r for r in runs if r.executor == label]
    per_video = float(np.median([(r.prepare_s + r.meshes_s) / r.videos for r in runs_of_executor]))
    A = np.array([[r.pairs_solved, 1.0] for r in runs_of_executor])
    per_pair, constant = nnls(A, np.array([r.align_s for r in runs_of_executor]))[0]
    return label, per_video, float(per_pair), float(constant)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[24, 48, 96])
    parser.add_argument("--all-up-to", type=int, default=48, help="time --pairs all only up to this many videos")
    parser.add_argument("--anchors", type=int, default=8)
    parser.add_argument("--frames", type=int, default=8, help="frames per generated video")
    parser.add_argument("--ray-cpus", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--work", type=Path, default=None, help="where the data and outputs go (default: a temporary folder)")
    parser.add_argument("--one", nargs=6, metavar=("DATA", "OUT", "EXECUTOR", "CPUS", "PAIRS", "ANCHORS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        data, out, executor, cpus, pairs, anchors = args.one
        config = ExecutorConfig(executor=executor, num_cpus=int(cpus) or None)
        print(json.dumps(one_configuration(Path(data), Path(out), config, pairs, int(anchors))))
        return
    work = args.work or Path(tempfile.mkdtemp(prefix="uns_pose_scale_"))
    runs: list[Run] = []
    for n in args.sizes:
        data = work / f"data_{n}"
        if not (data / "car" / "frame_annotations.jgz").is_file():
            t0 = time.perf_counter()
            make_sample(SampleConfig(out=data, categories=("car",), videos_per_category=n, failing_videos=False,
                                     frames_per_video=args.frames, wild_per_category=1, image_sizes=((96, 128),)))
            print(f"[{n} videos] generated in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        configs = [(ExecutorConfig(), "anchors")] + [(ExecutorConfig(executor="ray", num_cpus=c), "anchors") for c in args.ray_cpus]
        if n <= args.all_up_to:
            configs.append((ExecutorConfig(), "all"))
        for executor, pairs in configs:
            runs.append(run_once(data, work / "out", n, executor, pairs, args.anchors))
            r = runs[-1]
            print(f"  {r.total_s:.0f} s (prepare {r.prepare_s:.0f}, meshes {r.meshes_s:.0f}, align {r.align_s:.0f}), "
                  f"{r.pairs_solved} pairs, peak {r.peak_gb:.2f} GB, Acc30 {r.acc30:.1f}", file=sys.stderr, flush=True)
    print(f"\n## Scale: one generated category, {args.frames} frames of 128x96 per video, offline descriptors, "
          f"{os.cpu_count()} CPU cores here\n")
    print("| videos | executor | pairs | prepare (s) | neural meshes (s) | align (s) | total (s) | x local anchors | pairs solved | "
          "peak memory (GB) | Acc30 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in runs:
        base = next(b for b in runs if b.videos == r.videos and b.executor == "local" and b.pairs == "anchors")
        print(f"| {r.videos} | {r.executor} | {r.pairs} | {r.prepare_s:.1f} | {r.meshes_s:.1f} | {r.align_s:.1f} | {r.total_s:.1f} | "
              f"{r.total_s / base.total_s:.2f} | {r.pairs_solved} | {r.peak_gb:.2f} | {r.acc30:.1f} |")
    print_cost_model(runs, args.anchors)


def print_cost_model(runs: list[Run], k: int) -> None:
    """The fitted cost model and its projection to a 300-video category with ``k`` anchors."""
    label, per_video, per_pair, constant = fit_cost_model(runs)
    print(f"\nCost model (least squares over the {label} runs): {per_video:.2f} s per video (prepare + neural meshes), "
          f"{per_pair:.3f} s per pair, {constant:.1f} s per category in the driver.\n")
    print("Projection for a 300-video category at that rate per core, the videos and pairs spread evenly over the cores "
          "(the rate fitted to Ray tasks, their overhead included; the driver's constant not divided):\n")
    print("| pairs | pairs solved | 1 core (h) | one 16-core host (min) | 8 hosts x 16 cores (min) |")
    print("|---|---|---|---|---|")

    def with_anchors(n: int, hubs: int) -> int:  # the pairs with at least one of ``hubs`` anchors among n videos
        return hubs * (n - hubs) + hubs * (hubs - 1) // 2

    for name, count in (("all", 300 * 299 // 2), (f"anchors K = {k}, one round", with_anchors(300, k)),
                        (f"anchors K = {k}, two rounds (the default; at most)", with_anchors(300, 2 * k))):
        work_s = 300 * per_video + count * per_pair
        print(f"| {name} | {count} | {(work_s + constant) / 3600:.1f} | {(work_s / 16 + constant) / 60:.1f} | "
              f"{(work_s / 128 + constant) / 60:.1f} |")


if __name__ == "__main__":
    main()
