"""Alignment benchmark: ours (automatic variant and reference), the ablations, and two geometric
peers on the same meshes, per sample category, plus the re-run latency and peak memory.

    python benchmarks/alignment.py [--data sample_data] [--out outputs] [--categories car chair mug] [--features offline]

Accuracy follows the ZSP protocol (rotation error, scale removed) against sample_data/labels,
with the reference each method picks by cycle consistency ("auto") and averaged over all
references ("all refs"); every method, peers included, gets the same category-level step (the
consensus of paths through the other videos) unless a row says otherwise. Labels are read here
only to score.
"""

from __future__ import annotations

import argparse
import math
import resource
import time
from dataclasses import replace
from itertools import combinations
from pathlib import Path

import numpy as np
import torch

from uns_pose.align.category import DEFAULT_VARIANTS, align_category, build_solvers, choose_reference, pairwise_transforms
from uns_pose.align.config import AlignConfig
from uns_pose.align.peers import open3d_fpfh_ransac_icp, principal_axes_icp
from uns_pose.align.stage import AlignStageConfig, load_neural_meshes, variant_rule
from uns_pose.data.labels import read_zsp_labels
from uns_pose.eval.alignment import AccuracyReport, errors_for_reference
from uns_pose.features.backbone import FeatureConfig
from uns_pose.reconstruct.prepare import kept_videos, prepare_category

REPO = Path(__file__).resolve().parents[1]


def accuracy(pairwise, names, labels, reference, consensus=True):
    """Every method gets the same category-level procedure (consensus of paths unless switched off)."""
    auto = AccuracyReport.from_errors(errors_for_reference(pairwise, names, reference, labels, consensus).values())
    every = [AccuracyReport.from_errors(errors_for_reference(pairwise, names, r, labels, consensus).values()).acc30 for r in names]
    return auto, float(np.mean(every))


def row(name, auto, all_refs, seconds_per_pair, reference):
    return (f"| {name} | {auto.acc30:.1f} | {auto.acc15:.1f} | {auto.acc10:.1f} | {auto.median:.1f} | {all_refs:.1f} | "
            f"{reference} | {seconds_per_pair * 1000:.0f} |")


def peer_pairwise(meshes, fn):
    pairwise = {}
    t0 = time.perf_counter()
    for a, b in combinations(meshes, 2):
        T = fn(a.vertices, b.vertices)  # b <- a
        pairwise[(b.sequence, a.sequence)] = T
        pairwise[(a.sequence, b.sequence)] = np.linalg.inv(T)
    return pairwise, (time.perf_counter() - t0) / max(len(pairwise) // 2, 1)


def bench_category(category, args):
    config = AlignStageConfig(category=category, data=args.data, out=args.out, features=FeatureConfig(features=args.features))
    report = prepare_category(config.prepare_config(), progress=False)
    meshes, failed, backbone = load_neural_meshes(config, kept_videos(config, report), report.kept, progress=False)
    names = [m.sequence for m in meshes]
    labels = read_zsp_labels(args.data / "labels")[category]
    print(f"\n## {category}: {len(meshes)} videos, features {backbone}\n")
    print("| method | Acc30 | Acc15 | Acc10 | median (deg) | Acc30 all refs | reference | ms / pair |")
    print("|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    solvers = build_solvers(meshes, AlignConfig(), progress=False)
    build = (time.perf_counter() - t0) / len(solvers)
    t0 = time.perf_counter()
    align_config, candidates = variant_rule(AlignConfig(), backbone, True)
    ours = align_category(meshes, align_config, variants=candidates, solvers=solvers, progress=False)
    auto, every = accuracy(ours.pairwise, names, labels, ours.reference)
    tau = "inf" if math.isinf(ours.tau) else f"{ours.tau:g}"
    print(
        row(
            f"**ours** (alpha={ours.alpha:g}, tau={tau}; auto reference)",
            auto,
            every,
            build + (time.perf_counter() - t0) / len(solvers),
            ours.reference,
        )
    )
    auto, every = accuracy(ours.pairwise, names, labels, ours.reference, consensus=False)
    print(row("ours without the consensus of paths (direct pairs)", auto, every, build, ours.reference))
    t0 = time.perf_counter()
    picked = align_category(meshes, AlignConfig(), variants=DEFAULT_VARIANTS, solvers=solvers, progress=False)
    auto, every = accuracy(picked.pairwise, names, labels, picked.reference)
    tau_p = "inf" if math.isinf(picked.tau) else f"{picked.tau:g}"
    print(
        row(
            f"variant picked by cycle consistency (alpha={picked.alpha:g}, tau={tau_p})",
            auto,
            every,
            build + (time.perf_counter() - t0) / len(solvers),
            picked.reference,
        )
    )
    variants = [
        ("paper weights (alpha=0.2, tau=0.01)", 0.2, 0.01, False),
        ("alpha=0.2, tau=0.1", 0.2, 0.1, False),
        ("uniform weights (alpha=0.2, tau=inf)", 0.2, math.inf, False),
        ("alpha=0 (geometry only), tau=inf", 0.0, math.inf, False),
        ("alpha=1 (appearance only), tau=inf", 1.0, math.inf, False),
        ("alpha=0 (geometry only), tau=0.01", 0.0, 0.01, False),
        ("alpha=1 (appearance only), tau=0.01", 1.0, 0.01, False),
        (f"ours + refinement (alpha={ours.alpha:g}, tau={tau})", ours.alpha, ours.tau, True),
    ]
    for label, alpha, tau_v, refine in variants:
        t0 = time.perf_counter()
        pairwise, _ = pairwise_transforms(solvers, alpha, tau_v, refine)
        ref, _ = choose_reference(pairwise, names)
        auto, every = accuracy(pairwise, names, labels, ref)
        print(row(label, auto, every, build + (time.perf_counter() - t0) / len(solvers), ref))
    for label, cfg in (
        ("ours with min-min vertex distance", replace(align_config, vertex_distance="min_min")),
        ("ours with 4 principal-axes flips only", replace(align_config, geometric_hypotheses="flips")),
        ("ours without geometric hypotheses", replace(align_config, geometric_hypotheses="none")),
    ):
        t0 = time.perf_counter()
        result = align_category(meshes, cfg, variants=candidates, progress=False)
        auto, every = accuracy(result.pairwise, names, labels, result.reference)
        print(row(label, auto, every, (time.perf_counter() - t0) / len(solvers), result.reference))
    for label, fn in (("peer: principal axes + ICP", principal_axes_icp), ("peer: Open3D FPFH + RANSAC + ICP", open3d_fpfh_ransac_icp)):
        try:
            pairwise, per_pair = peer_pairwise(meshes, fn)
        except ImportError:
            print(f"| {label} | not installed (pip install -e '.[bench]') | | | | | | |")
            continue
        ref, _ = choose_reference(pairwise, names)
        auto, every = accuracy(pairwise, names, labels, ref)
        print(row(label, auto, every, per_pair, ref))
    # Live re-run after an alpha/tau change, features and hypotheses cached.
    solver = next(iter(solvers.values()))
    times = []
    for i in range(20):
        t0 = time.perf_counter()
        solver.solve(alpha=0.1 + 0.01 * i, tau=0.05 + 0.01 * i)
        times.append(time.perf_counter() - t0)
    print(
        f"\nre-run after an alpha/tau change ({len(solver.hypotheses.rotation)} hypotheses, cached features): "
        f"median of 20 = {1000 * np.median(times):.1f} ms; building a pair's solver: {1000 * build:.0f} ms"
    )
    flagged = sorted(ours.failure_score, key=lambda s: -ours.failure_score[s])[:3]
    errors = errors_for_reference(ours.pairwise, names, ours.reference, labels)
    print(
        "highest failure scores (deg) and their true errors (deg): "
        + ", ".join(f"{s}: {ours.failure_score[s]:.0f} / {errors.get(s, float('nan')):.0f}" for s in flagged)
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--out", type=Path, default=REPO / "outputs")
    parser.add_argument("--categories", nargs="+", default=["car", "chair", "mug"])
    parser.add_argument("--features", default="auto")
    args = parser.parse_args()
    torch.set_num_threads(2)
    for category in args.categories:
        bench_category(category, args)
    print(f"\npeak memory (max RSS of this process): {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
