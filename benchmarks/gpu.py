"""Device benchmark: the backbone, a pair's solve and re-score, on CPU and (when present) CUDA in one
run, plus the CPU settings that matter for the backbone (threads, batch size, bf16).

    python benchmarks/gpu.py [--data sample_data] [--category car] [--repeats 3]

Weights are random (timings do not depend on them; none are downloaded). Backbone rows: seconds
per 448x448 crop, median of ``--repeats`` batches after one warm-up. bf16 rows also give the
largest 1 - cosine similarity between the bf16 and fp32 patch features of the same crops (0 = equal).
Pair rows: building one pair's solver (terms + 1024 hypotheses) and re-scoring all hypotheses
for a new alpha/tau, on two of the category's neural meshes (built offline, cached in OUT).
Pose rows: one epoch of the learned network on ``--pose-frames`` aligned frames, and one image's
pose from the image alone on the category's wild images (the model of that epoch: a timing, not
an accuracy).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from uns_pose.align.config import AlignConfig
from uns_pose.align.ransac import PairSolver
from uns_pose.align.stage import AlignStageConfig, load_neural_meshes
from uns_pose.data.images import read_rgb
from uns_pose.data.labels import read_sample_labels
from uns_pose.features.backbone import FeatureConfig, FeatureExtractor
from uns_pose.features.dinov2 import DinoV2
from uns_pose.layout import DataLayout
from uns_pose.pose.config import LearnedNetworkConfig, PoseTrainConfig
from uns_pose.pose.inference import PoseEstimator
from uns_pose.pose.stage import TrainStageConfig, prepare_training
from uns_pose.pose.train import train_learned_model
from uns_pose.reconstruct.prepare import kept_videos, prepare_category

REPO = Path(__file__).resolve().parents[1]


def timed(fn, repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls after one warm-up (CUDA synchronised)."""
    fn()
    times = []
    for _ in range(repeats):
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def backbone_rows(devices: list[str], repeats: int) -> None:
    print("| backbone (448 px) | device | batch | threads | dtype | s / crop | max 1 - cosine vs fp32 |\n|---|---|---|---|---|---|---|")
    for arch in ("dinov2_s", "dinov2_b"):
        torch.manual_seed(0)
        model = DinoV2(arch).eval()
        for p in model.parameters():
            torch.nn.init.normal_(p, std=0.02)
        for device in devices:
            net = model.to(device)
            settings = [(8, torch.get_num_threads(), False), (8, torch.get_num_threads(), True)] if device == "cuda" else [
                (1, 1, False), (1, torch.get_num_threads(), False), (4, torch.get_num_threads(), False),
                (8, torch.get_num_threads(), False), (1, torch.get_num_threads(), True), (8, torch.get_num_threads(), True)]
            for batch, threads, bf16 in settings:
                torch.set_num_threads(threads)
                x = torch.rand(batch, 3, 448, 448, device=device)

                def run(x=x, bf16=bf16):
                    with torch.no_grad(), torch.autocast(device, dtype=torch.bfloat16, enabled=bf16):
                        return net.patch_features(x).float()

                seconds = timed(run, repeats) / batch
                cosine = "-"
                if bf16:
                    with torch.no_grad():
                        ref = net.patch_features(x)
                    cosine = f"{float(1 - torch.nn.functional.cosine_similarity(run(), ref, dim=1).min()):.1e}"
                print(f"| {arch} | {device} | {batch} | {threads if device == 'cpu' else '-'} | {'bf16' if bf16 else 'fp32'} | "
                      f"{seconds:.3f} | {cosine} |")
            extractor_rows(arch, net, device, repeats)
        model.to("cpu")


def extractor_rows(arch: str, net: DinoV2, device: str, repeats: int) -> None:
    """What a frame costs through the feature extractor (uint8 crops in, CPU float32 features out,
    bf16 as ``--bf16 auto`` resolves here) beside the bare forward pass at the same settings."""
    extractor = FeatureExtractor(arch, net, FeatureConfig(features=arch, device=device))
    for batch in (1, 8):
        crops = np.random.default_rng(0).integers(0, 256, (batch, 448, 448, 3), dtype=np.uint8)
        x = torch.from_numpy(crops).to(device).permute(0, 3, 1, 2).float() / 255.0

        def bare(x=x):
            with torch.no_grad(), torch.autocast(device, dtype=torch.bfloat16, enabled=extractor.bf16):
                return net.patch_features(x)

        through = timed(lambda crops=crops: extractor(crops, None), repeats) / batch
        alone = timed(bare, repeats) / batch
        print(f"| {arch} through the extractor (--bf16 auto: {'bf16' if extractor.bf16 else 'fp32'}) | {device} | {batch} | "
              f"{torch.get_num_threads() if device == 'cpu' else '-'} | uint8 in | {through:.3f} | overhead vs bare forward "
              f"{100 * (through / alone - 1):+.0f} % |")


def pair_rows(args, devices: list[str]) -> None:
    config = AlignStageConfig(category=args.category, data=args.data, out=args.out, features=FeatureConfig(features="offline"))
    report = prepare_category(config.prepare_config(), progress=False)
    files, _, _ = load_neural_meshes(config, kept_videos(config, report), report.kept[:2], progress=False)
    meshes = list(files.values())
    print("\n| pair (offline neural meshes) | device | s |\n|---|---|---|")
    for device in devices:
        build = timed(lambda: PairSolver(meshes[0], meshes[1], AlignConfig(), device), args.repeats)
        solver = PairSolver(meshes[0], meshes[1], AlignConfig(), device)
        rescore = timed(lambda: solver.solve(alpha=0.3, tau=0.05), args.repeats)
        print(f"| build the pair's solver ({len(solver.hypotheses.rotation)} hypotheses) | {device} | {build:.3f} |")
        print(f"| re-score every hypothesis for a new alpha/tau | {device} | {rescore:.4f} |")


def pose_rows(args, devices: list[str]) -> None:
    """One epoch of the learned network on ``--pose-frames`` of the category's aligned frames, and
    the per-image estimate (image in, pose out) on its wild images, per device."""
    learned = LearnedNetworkConfig(epochs=1, holdout=False)
    config = TrainStageConfig(category=args.category, data=args.data, out=args.out, features=FeatureConfig(features="offline"),
                              train=PoseTrainConfig(network="learned", learned=learned))
    frames, template, _ = prepare_training(config, progress=False)
    frames = frames.select(np.arange(min(args.pose_frames, len(frames))))
    _, wild = read_sample_labels(DataLayout(args.data).labels, args.category)
    images = [(read_rgb(w.image_path), w.K) for w in wild[:5]]
    print(f"\n| pose model (learned network, {PoseTrainConfig().crop_size('learned')} px) | device | s |\n|---|---|---|")
    for device in devices:
        t0 = time.perf_counter()
        model = train_learned_model(frames, template, config.train, progress=False, device=device)
        if device == "cuda":
            torch.cuda.synchronize()
        epoch = time.perf_counter() - t0
        estimator = PoseEstimator(model, template, image_size=PoseTrainConfig().crop_size("learned"), device=device)
        per_image = timed(lambda: [estimator.estimate(image, K) for image, K in images], args.repeats) / len(images)
        print(f"| one training epoch over {len(frames)} frames | {device} | {epoch:.1f} |")
        print(f"| one image's pose, end to end (detect, features, grid, refine) | {device} | {per_image:.3f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--out", type=Path, default=Path("/tmp/uns_pose_gpu_bench"))
    parser.add_argument("--category", default="car")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--pose-frames", type=int, default=64, help="aligned frames in the timed training epoch")
    args = parser.parse_args()
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    print(f"devices: {', '.join(devices)}; torch {torch.__version__}, {torch.get_num_threads()} CPU threads"
          + (f", {torch.cuda.get_device_name()}" if "cuda" in devices else "; no CUDA here: CPU rows only") + "\n")
    backbone_rows(devices, args.repeats)
    pair_rows(args, devices)
    pose_rows(args, devices)


if __name__ == "__main__":
    main()
