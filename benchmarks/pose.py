"""Pose benchmark: accuracy on sample_data's in-the-wild images — the learned dense network, the
frozen backbone + head (the paper's design) and the regression baseline, under our protocol (image
+ intrinsics only) and the paper's (ground-truth box and translation) — training time and the
per-image time split (backbone / head / template matching / refinement, and end to end) at batch 1 and 8.

    python benchmarks/pose.py [--categories car chair mug] [--epochs 10] [--learned-epochs 30] [--out outputs]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from uns_pose.data.images import read_rgb
from uns_pose.data.labels import read_sample_labels
from uns_pose.eval.pose import as_predict, evaluate_wild, failure_auroc
from uns_pose.features.backbone import FeatureConfig
from uns_pose.geometry.crop import box_mask, crop_around_mask
from uns_pose.pose.config import LearnedNetworkConfig, PoseTrainConfig
from uns_pose.pose.inference import PoseEstimator, pose_scores
from uns_pose.pose.regression import train_regressor
from uns_pose.pose.stage import TrainStageConfig, prepare_training
from uns_pose.pose.train import train_learned_model, train_pose_model

REPO = Path(__file__).resolve().parents[1]


def regression_predict(regressor, estimator: PoseEstimator):
    """Rotation from the regressor on the same crop our detector finds (or the GT box)."""
    def predict(image, K, box=None, translation=None):
        if box is None:
            box = estimator.estimate(image, K).box  # shared detector: the baseline has none of its own
        if box is None:
            return np.eye(4), -1.0
        crop, _, _ = crop_around_mask(image, box_mask(box, *image.shape[:2]), K, estimator.size, estimator.config.crop_margin)
        with torch.no_grad():
            feats = estimator.extractor(crop[None], None)
            img = torch.from_numpy(crop[None]).permute(0, 3, 1, 2).float() / 255.0 if estimator.use_stem else None
            R = regressor(feats, img)[0].double().numpy()
        T = np.eye(4)
        T[:3, :3] = R
        return T, 0.0
    return predict


def timing_split(estimator: PoseEstimator, images: list[np.ndarray], Ks: list[np.ndarray], batch: int) -> dict:
    """Seconds per image for each part, images processed ``batch`` at a time (backbone and head batched)."""
    t = {"backbone": 0.0, "head": 0.0, "template matching": 0.0, "refinement": 0.0, "end to end": 0.0}
    crops = []
    for im, K in zip(images, Ks):
        m = np.ones(im.shape[:2], np.float32)
        crops.append(crop_around_mask(im, m, K, estimator.size, 1.0)[0])
    for i in range(0, len(crops), batch):
        chunk = np.stack(crops[i : i + batch])
        t0 = time.perf_counter()
        with torch.no_grad():
            feats = None if estimator.extractor is None else estimator.extractor(chunk, None)
            t["backbone"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            learned = estimator.extractor is None
            imgs = torch.from_numpy(chunk).permute(0, 3, 1, 2).float() / 255.0 if estimator.use_stem or learned else None
            out = estimator.model(feats, imgs)
            t["head"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            for F_map in out:
                pose_scores(F_map, estimator.rendered, estimator.coverage, estimator.background_f)
            t["template matching"] += time.perf_counter() - t0
    for im, K in zip(images, Ks):
        t0 = time.perf_counter()
        p = estimator.estimate(im, K)
        t["end to end"] += time.perf_counter() - t0
        t["refinement"] += p.timings.get("refine", 0.0)
    return {k: v / len(images) for k, v in t.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--out", type=Path, default=REPO / "outputs")
    parser.add_argument("--categories", nargs="+", default=["car", "chair", "mug"])
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--learned-epochs", type=int, default=30)
    parser.add_argument("--features", default="auto")
    args = parser.parse_args()
    torch.set_num_threads(2)
    rows, timings = [], {}
    for category in args.categories:
        train = PoseTrainConfig(epochs=args.epochs, network="frozen", learned=LearnedNetworkConfig(epochs=args.learned_epochs))
        config = TrainStageConfig(category=category, data=args.data, out=args.out, features=FeatureConfig(features=args.features),
                                  train=train)
        frames, template, extractor = prepare_training(config, progress=False)
        use_stem = extractor.name == "offline"
        t0 = time.perf_counter()
        model = train_pose_model(frames, template, extractor.dim, use_stem, config.train, progress=False)
        train_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        regressor = train_regressor(frames, extractor.dim, use_stem, config.train, progress=False)
        reg_s = time.perf_counter() - t0
        estimator = PoseEstimator(model, template, extractor, use_stem)
        learned_config = replace(config, train=replace(train, network="learned"))
        learned_frames, _, _ = prepare_training(learned_config, progress=False)
        t0 = time.perf_counter()
        learned_model = train_learned_model(learned_frames, template, learned_config.train, progress=False)
        learned_s = time.perf_counter() - t0
        learned = PoseEstimator(learned_model, template, None, False, image_size=train.learned.image_size)
        sequences, wild = read_sample_labels(args.data / "labels", category)
        ref_label = sequences[template.reference]

        input_name = f"{extractor.name} features" + (" + trainable CNN stem on the image" if use_stem else "")
        methods = (("learned dense network (neural mesh, render-and-compare)", as_predict(learned), learned_s, "the image"),
                   ("frozen backbone + head (neural mesh, render-and-compare)", as_predict(estimator), train_s, input_name),
                   ("regression baseline (6D head)", regression_predict(regressor, estimator), reg_s, input_name))
        for name, fn, seconds, inp in methods:
            for protocol in ("ours", "paper"):
                report, errors, scores = evaluate_wild(fn, wild, ref_label, template.center, protocol)
                rows.append((category, name, protocol, report, inp, seconds, failure_auroc(scores, errors)))
        images = [read_rgb(w.image_path) for w in wild[:8]]
        Ks = [w.K for w in wild[:8]]
        for label, est in (("learned", learned), ("frozen + head", estimator)):
            timings[(category, label)] = {b: timing_split(est, images, Ks, b) for b in (1, 8)}
    print("\n## Accuracy on sample_data in-the-wild images (20 per category)\n")
    print("protocol `ours`: image + intrinsics only (the model finds the object, estimates translation and scale); "
          "`paper`: ground-truth box and translation, as the official code.\n")
    print("score AUROC: how well a low score flags an error > 30 degrees (0.5 = chance).\n")
    print("| category | method | protocol | Acc30 | Acc15 | median (deg) | score AUROC | input | train (s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for c, name, protocol, r, inp, sec, auroc in rows:
        print(f"| {c} | {name} | {protocol} | {r.acc30:.1f} | {r.acc15:.1f} | {r.median:.1f} | {auroc:.2f} | {inp} | {sec:.0f} |")
    for name in sorted({r[1] for r in rows}):
        for protocol in ("ours", "paper"):
            sel = [r[3] for r in rows if r[1] == name and r[2] == protocol]
            print(f"| mean | {name} | {protocol} | {np.mean([s.acc30 for s in sel]):.1f} | {np.mean([s.acc15 for s in sel]):.1f} | "
                  f"{np.mean([s.median for s in sel]):.1f} | | | |")
    print("\n## Time per image (seconds, CPU, 8 test images), batch 1 and 8\n")
    print("| category | model | batch | backbone | head | template matching | refinement | beyond backbone | end to end (batch 1) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (c, label), by_batch in timings.items():
        for b, t in by_batch.items():
            print(f"| {c} | {label} | {b} | {t['backbone']:.3f} | {t['head']:.3f} | {t['template matching']:.3f} | {t['refinement']:.3f} | "
                  f"{t['head'] + t['template matching'] + t['refinement']:.3f} | {t['end to end']:.3f} |")


if __name__ == "__main__":
    main()
