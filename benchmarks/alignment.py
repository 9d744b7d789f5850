"""Alignment benchmark: ours (automatic variant and reference), the ablations, and two geometric
peers on the same meshes, per sample category, plus the re-run latency and peak memory.

    python benchmarks/alignment.py [--data sample_data] [--out outputs] [--categories car chair mug] [--features offline auto] [--thin 6]
        [--unseen bottle table bicycle] [--unseen-videos 8]

``--features`` takes several backbones: every category is benchmarked with each, one after the
other, in the same run (the default, ``offline auto``, puts the hand-crafted descriptors beside
what ``auto`` resolves to here: DINOv2 where its weights are, else the shipped ImageNet CNN).

``--unseen`` generates categories the sample does not have (``make-sample --seed 7``, 8 videos
each: a bottle, the same under any turn about up; a rectangular table, under a half turn; a thin
bicycle) and benchmarks them the same way: the symmetry estimate must find their order, and their
accuracy is symmetry-aware where the estimate is right.

First, filter rule a on every category's videos, the paper's pixel count beside the object's span
(the default), including ``--thin`` generated bicycles (thin, well framed) and one far bicycle.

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
import tempfile
import time
from dataclasses import replace
from itertools import combinations
from pathlib import Path

import numpy as np
import torch

from uns_pose.align.category import DEFAULT_VARIANTS, align_category
from uns_pose.align.config import AlignConfig
from uns_pose.align.distances import pair_terms
from uns_pose.align.graph import choose_reference
from uns_pose.align.peers import open3d_fpfh_ransac_icp, principal_axes_icp
from uns_pose.align.ransac import PairSolver, correspondence_logits, make_hypotheses, principal_axes_seeds, score_hypotheses, weighted_loss
from uns_pose.align.repair import RepairConfig
from uns_pose.align.solvers import build_solvers, pairwise_transforms
from uns_pose.align.stage import AlignStageConfig, anchors_by_coverage, load_neural_meshes, up_axes, variant_rule
from uns_pose.data.co3d import read_category, write_annotations
from uns_pose.data.filters import FilterConfig, filter_video
from uns_pose.data.labels import read_zsp_labels
from uns_pose.devices import cpu_kernels
from uns_pose.eval.alignment import AccuracyReport, alignment_errors, errors_for_reference
from uns_pose.features.backbone import FeatureConfig
from uns_pose.geometry.nearest import nearest_by_cdist, nearest_under_similarities
from uns_pose.layout import DataLayout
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


def auroc(scores: dict, errors: dict, wrong_deg: float = 30.0) -> str:
    """AUROC of the failure score against "true error > wrong_deg" ("n/a" without both kinds of video)."""
    wrong = [scores[s] for s in errors if errors[s] > wrong_deg]
    right = [scores[s] for s in errors if errors[s] <= wrong_deg]
    if not wrong or not right:
        return "n/a"
    return f"{np.mean([(w > r) + 0.5 * (w == r) for w in wrong for r in right]):.2f}"


def filter_rows(root: Path, category: str) -> str:
    """One table row: the videos kept by rule a as the paper counts pixels and as the span measures it."""
    kept, rejected = {}, {}
    for rule in ("pixels", "span"):
        verdicts = [filter_video(v, [v.mask(i) for i in range(len(v))], FilterConfig(size_rule=rule))
                    for v in read_category(root, category).videos]
        kept[rule] = sum(v.kept for v in verdicts)
        rejected[rule] = ", ".join(v.sequence for v in verdicts if not v.kept) or "-"
    total = len(read_category(root, category).videos)
    return f"| {category} | {total} | {kept['pixels']} | {rejected['pixels']} | {kept['span']} | {rejected['span']} |"


def filter_table(args) -> None:
    from uns_pose.synthetic.generate import SampleConfig, make_video

    print("## filter rule a: the paper's pixel count vs the object's span (default)\n")
    print("| category | videos | kept (pixels >= 10 %) | rejected | kept (span >= 30 %) | rejected |\n|---|---|---|---|---|---|")
    for category in args.categories:
        print(filter_rows(args.data, category))
    if args.thin:
        with tempfile.TemporaryDirectory(prefix="uns_pose_thin_") as root:
            config = SampleConfig(frames_per_video=30)
            videos = [make_video(Path(root), "bicycle", f"bicycle_{i:03d}", "good", np.random.default_rng(100 + i), config)[0]
                      for i in range(args.thin)]
            videos.append(make_video(Path(root), "bicycle", "bicycle_far", "far", np.random.default_rng(99), config)[0])
            write_annotations(Path(root), "bicycle", videos, merge=False)
            print(filter_rows(Path(root), "bicycle") + " (generated: thin and well framed, plus one far)")


def bench_category(category, args, features: str, data: Path | None = None):
    data = args.data if data is None else data
    config = AlignStageConfig(category=category, data=data, out=args.out, features=FeatureConfig(features=features))
    report = prepare_category(config.prepare_config(), progress=False)
    videos = kept_videos(config, report)
    files, failed, backbone = load_neural_meshes(config, videos, report.kept, progress=False)
    meshes = list(files.values())
    names = [m.sequence for m in meshes]
    ups = up_axes(videos, names)
    labels = read_zsp_labels(DataLayout(data).labels)[category]
    print(f"\n## {category}: {len(meshes)} videos, features {backbone}\n")
    print("| method | Acc30 | Acc15 | Acc10 | median (deg) | Acc30 all refs | reference | ms / pair |")
    print("|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    solvers = build_solvers(meshes, AlignConfig(), progress=False)
    build = (time.perf_counter() - t0) / len(solvers)
    t0 = time.perf_counter()
    align_config, candidates = variant_rule(AlignConfig(), backbone, True)
    ours = align_category(meshes, align_config, variants=candidates, solvers=solvers, progress=False, up=ups)
    auto, every = accuracy(ours.pairwise, names, labels, ours.reference)
    tau = "inf" if math.isinf(ours.tau) else f"{ours.tau:g}"
    print(
        row(
            f"**ours** (alpha={ours.alpha:g}, tau={tau}; auto reference; the consensus of paths, before the repair)",
            auto,
            every,
            build + (time.perf_counter() - t0) / len(solvers),
            ours.reference,
        )
    )
    auto, every = accuracy(ours.pairwise, names, labels, ours.reference, consensus=False)
    print(row("ours without the consensus of paths (direct pairs)", auto, every, build, ours.reference))
    suggested = align_category(meshes, align_config, variants=candidates, solvers=solvers, progress=False, up=ups,
                               repair=RepairConfig(adopt=False))
    for label, result in (("ours (transforms; the repair adopted, the default)", ours),
                          ("ours with --repair.no-adopt (the repair only suggests)", suggested)):
        acc = AccuracyReport.from_errors(alignment_errors(result.reference_from_source, result.reference, labels).values())
        print(f"| {label} | {acc.acc30:.1f} | {acc.acc15:.1f} | {acc.acc10:.1f} | {acc.median:.1f} | | {result.reference} | |")
    for anchors, rounds in ((4, 2), (8, 2), (4, 1), (8, 1)):
        picked = anchors_by_coverage(report, names, anchors)
        result = align_category(meshes, align_config, variants=candidates, solvers=solvers, progress=False, up=ups, anchors=picked,
                                anchor_rounds=rounds)
        transforms = result.reference_from_source
        acc = AccuracyReport.from_errors(alignment_errors(transforms, result.reference, labels).values())
        symmetric = AccuracyReport.from_errors(alignment_errors(transforms, result.reference, labels, result.symmetry).values())
        print(f"| ours with --pairs anchors --anchors {anchors}{' --anchor-rounds 1' if rounds == 1 else ''} "
              f"({len(result.pairwise) // 2} of {len(solvers)} pairs; symmetry-aware Acc30 {symmetric.acc30:.1f}) | "
              f"{acc.acc30:.1f} | {acc.acc15:.1f} | {acc.acc10:.1f} | {acc.median:.1f} | | {result.reference} | |")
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
    peer_ms = {}
    for label, fn in (("peer: principal axes + ICP", principal_axes_icp), ("peer: Open3D FPFH + RANSAC + ICP", open3d_fpfh_ransac_icp)):
        try:
            pairwise, per_pair = peer_pairwise(meshes, fn)
        except ImportError:
            print(f"| {label} | not installed (pip install -e '.[bench]') | | | | | | |")
            continue
        peer_ms[label] = 1000 * per_pair
        ref, _ = choose_reference(pairwise, names)
        auto, every = accuracy(pairwise, names, labels, ref)
        print(row(label, auto, every, per_pair, ref))
    pair_cost_table(meshes, solvers, peer_ms)
    flagged = sorted(ours.failure_score, key=lambda s: -ours.failure_score[s])[:3]
    errors = errors_for_reference(ours.pairwise, names, ours.reference, labels)
    print(
        "highest failure scores (deg) and their true errors (deg): "
        + ", ".join(f"{s}: {ours.failure_score[s]:.0f} / {errors.get(s, float('nan')):.0f}" for s in flagged)
    )
    scored = {s: e for s, e in errors.items() if s != ours.reference}
    print(f"failure flag quality: AUROC of the failure score against true error > 30 deg = {auroc(ours.failure_score, scored)} "
          f"({sum(e > 30 for e in scored.values())} of {len(scored)} videos > 30 deg)")
    was = {s: alignment_errors({s: r.before}, ours.reference, labels).get(s, math.nan) for s, r in ours.repairs.items()}
    best = {s: alignment_errors({s: r.after}, ours.reference, labels).get(s, math.nan) for s, r in ours.repairs.items()}
    for reason, heading in (("flagged", f"repair: threshold {ours.repair_threshold:.1f} deg (median + 3 MAD of the scores modulo "
                                             "symmetry); flagged"),
                            ("ambiguous turn", "turns the category loss prefers (checked where the symmetry order is 2 or 4)")):
        print(f"{heading}: " + (", ".join(f"{s} (true error {was[s]:.0f} deg; best candidate {r.candidate}, true error {best[s]:.0f} deg)"
                                          for s, r in ours.repairs.items() if r.reason == reason) or "none"))
    symmetric = alignment_errors(ours.reference_from_source, ours.reference, labels, ours.symmetry)
    sym_acc = AccuracyReport.from_errors(symmetric.values())
    print(f"symmetry (label-free): {ours.symmetry.describe()}; symmetry-aware Acc30 {sym_acc.acc30:.1f}, Acc15 {sym_acc.acc15:.1f}, "
          f"median {sym_acc.median:.1f} deg; AUROC of the failure score modulo symmetry against the symmetry-aware error > 30 deg = "
          f"{auroc(ours.failure_score_symmetric, symmetric)}; highest scores modulo symmetry / symmetry-aware errors: "
          + ", ".join(f"{s}: {ours.failure_score_symmetric[s]:.0f} / {symmetric[s]:.0f}"
                      for s in sorted(symmetric, key=lambda s: -ours.failure_score_symmetric[s])[:3]))


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000 * float(np.median(times))


def pair_cost_table(meshes, solvers, peer_ms: dict, pairs: int = 10) -> None:
    """A fresh pair's cost split, the kernel beside the torch.cdist way, and the cached alpha/tau
    re-score beside the bare gather + weighted sum it cannot beat, on the first ``pairs`` pairs."""
    by_name = {m.sequence: m for m in meshes}
    timed_pairs = list(solvers)[:pairs]
    print(f"\npair cost, median over {len(timed_pairs)} pairs (ms; 1 and 2 threads, this run):\n")
    print("| step | 1 thread | 2 threads |\n|---|---|---|")
    rows = {}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        cost = {k: [] for k in ("pair terms", "hypotheses (sample, Umeyama, seeds, neighbours)", "seeds: 24 starts x 15 ICP rounds",
                                "neighbours: numba kernel",
                                "neighbours: torch.cdist + min (before)", "fresh pair in all", "re-score 1024 hypotheses (alpha, tau)",
                                "re-score: full softmax (before)", "bare gather + weighted sum (floor)")}
        for source, reference in timed_pairs:
            solver = solvers[(source, reference)]
            terms, hyps = solver.terms, solver.hypotheses
            cost["pair terms"].append(_median_ms(lambda: pair_terms(by_name[source], by_name[reference]), 3))
            cost["hypotheses (sample, Umeyama, seeds, neighbours)"].append(_median_ms(lambda: make_hypotheses(terms, solver.config), 3))
            cost["seeds: 24 starts x 15 ICP rounds"].append(_median_ms(lambda: principal_axes_seeds(terms.source, terms.reference,
                                                                                                  mode="octahedral"), 3))
            moved = (hyps.rotation, hyps.translation, hyps.scale, terms.source, terms.reference)
            psi = (terms.psi_source.clamp(min=0), terms.psi_reference.clamp(min=0))
            cost["neighbours: numba kernel"].append(_median_ms(lambda: nearest_under_similarities(*moved, *psi), 3))
            cost["neighbours: torch.cdist + min (before)"].append(_median_ms(lambda: nearest_by_cdist(*moved, *psi), 3))
            cost["fresh pair in all"].append(_median_ms(lambda: PairSolver(by_name[source], by_name[reference], solver.config), 3))
            cost["re-score 1024 hypotheses (alpha, tau)"].append(_median_ms(lambda: score_hypotheses(terms, hyps, 0.2, 0.01), 20))
            geo = torch.cat([hyps.dist_source, hyps.dist_reference], 1)
            app = torch.cat([hyps.app_source, hyps.app_reference], 1)
            cost["re-score: full softmax (before)"].append(_median_ms(
                lambda: weighted_loss(terms, correspondence_logits(terms, hyps.nn_source, hyps.nn_reference, 0.01), geo, app, 0.2), 20))
            cs, cr = terms.cyclic_source, terms.cyclic_reference
            flat_s, flat_r = hyps.nn_source.reshape(-1), hyps.nn_reference.reshape(-1)
            cost["bare gather + weighted sum (floor)"].append(_median_ms(
                lambda: (cr.index_select(0, flat_s).view_as(hyps.dist_source) * hyps.dist_source).sum(1)
                + (cs.index_select(0, flat_r).view_as(hyps.dist_reference) * hyps.dist_reference).sum(1), 20))
        for key, values in cost.items():
            rows.setdefault(key, []).append(float(np.median(values)))
    torch.set_num_threads(2)
    for key, (one, two) in rows.items():
        print(f"| {key} | {one:.1f} | {two:.1f} |")
    for label, ms in peer_ms.items():
        print(f"| {label} (whole pair, its own threads) | | {ms:.1f} |")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--out", type=Path, default=REPO / "outputs")
    parser.add_argument("--categories", nargs="+", default=["car", "chair", "mug"])
    parser.add_argument("--features", nargs="+", default=["offline", "auto"])
    parser.add_argument("--thin", type=int, default=6, help="generated thin, well-framed videos in the filter table (0: none)")
    parser.add_argument("--unseen", nargs="*", default=["bottle", "table", "bicycle"],
                        help="generated categories the sample does not have, benchmarked like it (none: skip)")
    parser.add_argument("--unseen-videos", type=int, default=8)
    args = parser.parse_args()
    torch.set_num_threads(2)
    print(f"CPU kernels: {cpu_kernels()}")
    filter_table(args)
    for category in args.categories:
        for features in args.features:
            bench_category(category, args, features)
    if args.unseen:
        from uns_pose.synthetic.generate import SampleConfig, make_sample

        with tempfile.TemporaryDirectory(prefix="uns_pose_unseen_") as root:
            make_sample(SampleConfig(out=Path(root), seed=7, categories=tuple(args.unseen), videos_per_category=args.unseen_videos,
                                     failing_videos=False, wild_per_category=0))
            for category in args.unseen:
                for features in args.features:
                    bench_category(category, args, features, Path(root))
    print(f"\npeak memory (max RSS of this process): {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
