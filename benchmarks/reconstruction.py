"""Reconstruction benchmark: time per stage for one video and for whole categories, mesh quality
(silhouette IoU of the mesh against the masks, no ground truth needed), and structure from motion
on the real frames in ../shared/data/real (ours vs pycolmap's defaults).

    python benchmarks/reconstruction.py [--data sample_data] [--categories car chair mug] [--no-sfm]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from uns_pose.data.co3d import read_category
from uns_pose.data.filters import FilterConfig, filter_video
from uns_pose.errors import UnsPoseError
from uns_pose.eval.sfm import relative_rotation_errors
from uns_pose.geometry.cameras import ndc_to_opencv
from uns_pose.geometry.rasterizer import rasterize
from uns_pose.reconstruct.config import ReconstructConfig
from uns_pose.reconstruct.mesh import reconstruct_mesh
from uns_pose.reconstruct.prepare import damaged_frames
from uns_pose.reconstruct.sfm import SfmConfig, run_sfm

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data" / "real"


def silhouette_iou(vertices, faces, video, masks) -> float:
    """Mean IoU between the mesh rendered into each frame and the frame's mask (>= 0.5)."""
    ious = []
    f = torch.tensor(faces)
    for j, frame in enumerate(video.frames):
        T, K = frame.camera_from_world, frame.K
        cam = vertices @ T[:3, :3].T + T[:3, 3]
        uv = cam @ K.T
        screen = torch.tensor(np.c_[uv[:, :2] / uv[:, 2:], cam[:, 2:]], dtype=torch.float32)
        rendered = rasterize(screen, f, frame.image_size).mask.numpy()
        m = masks[j] >= 0.5
        ious.append((rendered & m).sum() / max((rendered | m).sum(), 1))
    return float(np.mean(ious))


def time_video(video, filter_config, reconstruct_config) -> dict:
    t = {}
    t0 = time.perf_counter()
    damaged_frames(video)
    t["check frames"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    masks = [video.mask(i) for i in range(len(video))]
    t["load masks"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    verdict = filter_video(video, masks, filter_config)
    t["filter"] = time.perf_counter() - t0
    row = {"kept": verdict.kept, "times": t}
    if verdict.kept:
        t0 = time.perf_counter()
        points, _ = video.point_cloud()
        t["load points"] = time.perf_counter() - t0
        mesh = reconstruct_mesh(points, video.camera_from_world, video.K, masks, reconstruct_config, name=video.sequence)
        t.update({k.replace("_", " "): v for k, v in mesh.timings.items()})
        row.update(faces=len(mesh.faces), watertight=mesh.watertight, points=(mesh.points_in, mesh.points_kept),
                   iou=silhouette_iou(mesh.vertices, mesh.faces, video, masks))
    return row


def bench_categories(data: Path, categories: list[str]) -> None:
    stages = ["check frames", "load masks", "filter", "load points", "clean", "alpha shape", "decimate"]
    print("\n## Time per stage (seconds), one video (the first of each category) and the whole category\n")
    print(f"| {'category':<8} | {'scope':<18} | " + " | ".join(f"{s:>12}" for s in stages) + " | total |")
    print("|" + "---|" * (len(stages) + 3))
    quality = []
    for category in categories:
        t0 = time.perf_counter()
        videos = read_category(data, category).videos
        t_read = time.perf_counter() - t0
        rows = [time_video(v, FilterConfig(), ReconstructConfig()) for v in videos]
        first = rows[0]["times"]
        total = {s: sum(r["times"].get(s, 0.0) for r in rows) for s in stages}
        print(
            f"| {category:<8} | {'1 video':<18} | "
            + " | ".join(f"{first.get(s, 0):12.3f}" for s in stages)
            + f" | {sum(first.values()):.2f} |"
        )
        print(
            f"| {category:<8} | {f'{len(rows)} videos':<18} | "
            + " | ".join(f"{total[s]:12.3f}" for s in stages)
            + f" | {sum(total.values()) + t_read:.2f} |"
        )
        kept = [r for r in rows if r["kept"]]
        quality.append(
            (
                category,
                len(rows),
                len(kept),
                np.mean([r["iou"] for r in kept]),
                min(r["iou"] for r in kept),
                max(r["faces"] for r in kept),
                all(r["watertight"] for r in kept),
                np.mean([r["points"][1] / r["points"][0] for r in kept]),
            )
        )
    print("\n## Meshes (kept videos): silhouette IoU of the mesh vs the masks over all frames\n")
    print("| category | videos | kept | mean IoU | min IoU | max faces | all watertight | kept point share |")
    print("|---|---|---|---|---|---|---|---|")
    for c, n, k, iou, min_iou, faces, wt, share in quality:
        print(f"| {c} | {n} | {k} | {iou:.3f} | {min_iou:.3f} | {faces} | {wt} | {share:.2f} |")


def bench_sfm() -> None:
    if not SHARED.is_dir():
        print(f"\n(no real data at {SHARED}; SfM skipped)")
        return
    apple = SHARED / "co3d_apple_110_13051_23361"
    data = np.load(apple / "gt_cameras.npz")
    names = sorted(p.name for p in apple.glob("*.jpg"))
    gt = np.stack([ndc_to_opencv(R, T, f, np.zeros(2), 100, 100)[0] for R, T, f in zip(data["gtR"], data["gtT"], data["gtFL"])])
    defaults = SfmConfig(
        single_camera=False,
        max_image_size=-1,
        guided_matching=False,
        init_min_num_inliers=100,
        abs_pose_min_num_inliers=30,
        abs_pose_min_inlier_ratio=0.25,
        init_min_tri_angle=16.0,
    )
    print("\n## Structure from motion, CO3D apple 110_13051_23361 (20 frames, GT cameras)\n")
    print("| config | registered | median rel. rotation error (deg) | max (deg) | points | time (s) |")
    print("|---|---|---|---|---|---|")
    for label, config in (("pycolmap defaults (exhaustive)", defaults), ("uns_pose SfmConfig()", SfmConfig())):
        t0 = time.perf_counter()
        result = run_sfm(apple, config)
        seconds = time.perf_counter() - t0
        errors = relative_rotation_errors(result.camera_from_world, gt[[names.index(n) for n in result.image_names]])
        print(
            f"| {label} | {len(result.image_names)}/20 | {np.median(errors):.2f} | {errors.max():.2f} | "
            f"{len(result.points)} | {seconds:.1f} |"
        )
    print("\n## Structure from motion, real CO3D frames (10 per sequence, no GT cameras)\n")
    print("| sequence | config | registered | points | time (s) |")
    print("|---|---|---|---|---|")
    for seq in sorted((SHARED / "co3d_frames").glob("*/*")):
        for label, config in (("SfmConfig()", SfmConfig()), ("SfmConfig(max_ratio=0.9)", SfmConfig(max_ratio=0.9))):
            t0 = time.perf_counter()
            try:
                result = run_sfm(seq / "images", config)
                registered, points = len(result.image_names), len(result.points)
            except UnsPoseError:  # no model at all: report, do not stop the table
                registered, points = 0, 0
            print(f"| {seq.parent.name}/{seq.name} | {label} | {registered}/10 | {points} | {time.perf_counter() - t0:.1f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--categories", nargs="+", default=["car", "chair", "mug"])
    parser.add_argument("--no-sfm", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(2)
    bench_categories(args.data, args.categories)
    if not args.no_sfm:
        bench_sfm()


if __name__ == "__main__":
    main()
