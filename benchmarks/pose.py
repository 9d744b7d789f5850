"""Pose benchmark: accuracy on sample_data's in-the-wild images — the learned dense network (with
and without its viewpoint prior at inference, with its detector's first pass at two scales, and
trained on the alignment's coarse mesh instead of the subdivided template), the frozen backbone +
head (the paper's design) and the regression baseline, under our protocol (image + intrinsics only)
and the paper's (ground-truth box and translation) — training time (also as a multiple of the bare
network's steps, timed in the same run) and the per-image time split (backbone / head / template
matching / refinement, and end to end) at batch 1 and 8.

Twenty images per category leave one image at 5 points of Acc30, and two trainings that differ in
one default often land within that; so every method is also scored, under our protocol, on
``--fresh-wild`` more wild images made by the sample's generator with another seed (new instances,
scenes and viewpoints, the same canonical frames; nothing of them is seen in training), a
category's the same whichever others run beside it.

    python benchmarks/pose.py [--categories car chair mug] [--epochs 10] [--learned-epochs N] [--fresh-wild 60] [--out outputs]
        [--rows all|learned|encoders] [--encoders scratch efficientnet_lite0] [--images N] [--seed 0] [--keep-models DIR]

``--rows learned`` trains only the default model (about a third of the time) and skips the frozen
head, the regression baselines and the coarse-template ablation. ``--rows encoders`` trains the
learned network once per ``--encoders`` entry (from scratch; from a shipped ImageNet CNN, fine-tuned
end to end) at the same image budget, beside the frozen backbone + head on the ``--features``
(the pretrained CNN under ``auto`` without DINOv2 weights). ``--seed`` trains with another seed:
the spread over seeds is what one training's figures can be trusted to.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from uns_pose.align.stage import run_align
from uns_pose.data.images import read_rgb
from uns_pose.data.labels import read_sample_labels
from uns_pose.devices import cpu_kernels
from uns_pose.eval.pose import as_predict, evaluate_wild, failure_auroc, other_category_images, timing_split
from uns_pose.features.backbone import FeatureConfig
from uns_pose.geometry.cameras import default_intrinsics
from uns_pose.geometry.crop import box_mask, crop_around_mask
from uns_pose.layout import DataLayout
from uns_pose.pose.checkpoint import PoseCheckpoint, learned_backbone, save_checkpoint
from uns_pose.pose.config import FrozenHeadConfig, LearnedNetworkConfig, PoseInferenceConfig, PoseTrainConfig
from uns_pose.pose.inference import PoseEstimator
from uns_pose.pose.model import NeuralMeshPoseModel
from uns_pose.pose.presence import AppearanceEmbedder, PresenceCheck, build_appearance_bank
from uns_pose.pose.regression import LearnedRotationRegressor, train_learned_regressor, train_regressor
from uns_pose.pose.stage import TrainStageConfig, prepare_training
from uns_pose.pose.template import load_template
from uns_pose.pose.train import train_learned_model, train_pose_model
from uns_pose.pose.validate import separation_auroc
from uns_pose.synthetic.generate import make_fresh_wild

REPO = Path(__file__).resolve().parents[1]


def regression_predict(regressor, estimator: PoseEstimator):
    """Rotation from the regressor on the same crop our detector finds (or the GT box); a
    :class:`LearnedRotationRegressor` takes the crop itself, the frozen one the backbone's features."""
    def predict(image, K, box=None, translation=None):
        if box is None:
            box = estimator.locate(image, K)  # shared detector: the baseline has none of its own
        if box is None:
            return np.eye(4), -1.0
        crop, _, _ = crop_around_mask(image, box_mask(box, *image.shape[:2]), K, estimator.size, estimator.crop_margin)
        with torch.no_grad():
            img = torch.from_numpy(crop[None]).permute(0, 3, 1, 2).float() / 255.0
            if isinstance(regressor, LearnedRotationRegressor):
                R = regressor(img)[0].double().numpy()
            else:
                R = regressor(estimator.extractor(crop[None], None), img if estimator.use_stem else None)[0].double().numpy()
        T = np.eye(4)
        T[:3, :3] = R
        return T, 0.0
    return predict


def bare_step_seconds(learned: LearnedNetworkConfig, size: int, vertices: int, repeats: int = 8) -> float:
    """Median seconds of the learned network's forward + backward alone on one random batch (the
    default encoder, ``learned.batch_size`` crops of ``size`` px): the machine's speed, so a training
    time can be read as a multiple of the steps it must take whatever the machine."""
    model = NeuralMeshPoseModel(0, vertices, use_stem=False, learned=True, encoder=learned.encoder).to(memory_format=torch.channels_last)
    images = torch.rand(learned.batch_size, 3, size, size).contiguous(memory_format=torch.channels_last)
    seconds = []
    for i in range(repeats + 2):
        t0 = time.perf_counter()
        features, logits = model.features_and_viewpoint(images)
        (features.sum() + logits.sum()).backward()
        if i >= 2:  # the first steps allocate
            seconds.append(time.perf_counter() - t0)
    return float(np.median(seconds))


def shell_predict_seconds(checkpoint: Path, image: Path, out: Path) -> float:
    """Wall time of ``python -m uns_pose predict`` on one image, as a user runs it (imports included)."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "uns_pose", "predict", str(image), "--checkpoint", str(checkpoint), "--category",
                    checkpoint.parent.parent.name, "--predictions", str(out)], check=True, capture_output=True)
    return time.perf_counter() - t0


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--out", type=Path, default=REPO / "outputs")
    parser.add_argument("--categories", nargs="+", default=["car", "chair", "mug"])
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--learned-epochs", type=int, default=None,
                        help="passes over the frames (default: the images budget, LearnedNetworkConfig.images)")
    parser.add_argument("--features", default="auto")
    parser.add_argument("--fresh-wild", type=int, default=60, help="extra generated wild images per category (0: none)")
    parser.add_argument("--rows", choices=("all", "learned", "encoders"), default="all",
                        help="learned: the default model and its inference ablations only; encoders: the learned network per --encoders, "
                             "and the frozen head")
    parser.add_argument("--encoders", nargs="+", default=["scratch", "efficientnet_lite0"],
                        help="the learned network's encoders compared under --rows encoders (the first is also the one timed and "
                             "used for the object-free check)")
    parser.add_argument("--images", type=int, default=None,
                        help="the learned network's image budget (default: LearnedNetworkConfig.images)")
    parser.add_argument("--frozen-blocks", type=int, default=LearnedNetworkConfig.frozen_blocks,
                        help="the pretrained encoder's blocks kept as shipped (LearnedNetworkConfig.frozen_blocks; 0: all train)")
    parser.add_argument("--keep-models", type=Path, default=None, metavar="DIR",
                        help="keep each category's default model as DIR/<category>/pose/model.pt (for predict --checkpoint, "
                             "or to probe inference options on it without training again)")
    parser.add_argument("--seed", type=int, default=PoseTrainConfig.seed,
                        help="the trainings' seed (PoseTrainConfig.seed): another one measures how much one training's "
                             "figures owe to chance")
    args = parser.parse_args()
    torch.set_num_threads(2)
    print(f"CPU kernels: {cpu_kernels()}; training seed {args.seed}; frozen encoder blocks {args.frozen_blocks}")
    rows, timings, shell, absent, training = [], {}, {}, [], []
    everything = args.rows == "all"
    with_frozen = args.rows in ("all", "encoders")
    encoders = args.encoders if args.rows == "encoders" else [LearnedNetworkConfig().encoder]
    fresh_dir = tempfile.TemporaryDirectory() if args.fresh_wild else None
    if fresh_dir is not None:  # seed 1: the sample is seed 0
        make_fresh_wild(Path(fresh_dir.name), 1, args.categories, args.fresh_wild)
    for category in args.categories:
        budget = {} if args.images is None else {"images": args.images}
        train = PoseTrainConfig(frozen=FrozenHeadConfig(epochs=args.epochs), network="frozen", seed=args.seed,
                                learned=LearnedNetworkConfig(epochs=args.learned_epochs, encoder=encoders[0],
                                                             frozen_blocks=args.frozen_blocks, **budget))
        config = TrainStageConfig(category=category, data=args.data, out=args.out, features=FeatureConfig(features=args.features),
                                  train=train)
        if with_frozen:
            frames, template, extractor = prepare_training(config, progress=False)
            use_stem = extractor.name == "offline"
            t0 = time.perf_counter()
            model = train_pose_model(frames, template, extractor.dim, use_stem, config.train, progress=False)
            train_s = time.perf_counter() - t0
            estimator = PoseEstimator(model, template, extractor=extractor, use_stem=use_stem)
        if everything:
            t0 = time.perf_counter()
            regressor = train_regressor(frames, extractor.dim, use_stem, config.train, progress=False)
            reg_s = time.perf_counter() - t0
        learned_config = replace(config, train=replace(train, network="learned"))
        learned_frames, template, _ = prepare_training(learned_config, progress=False)
        t0 = time.perf_counter()
        learned_model = train_learned_model(learned_frames, template, learned_config.train, progress=False)
        learned_s = time.perf_counter() - t0
        budget, n = learned_config.train.learned, len(learned_frames)
        steps = budget.epochs_for(n) * budget.batches_per_epoch(n)
        bare = bare_step_seconds(budget, train.crop_size("learned"), len(template.vertices))
        training.append((category, encoders[0], n, steps, learned_s, bare))
        learned = PoseEstimator(learned_model, template, image_size=train.crop_size("learned"))
        if everything:
            t0 = time.perf_counter()
            learned_regressor = train_learned_regressor(learned_frames, learned_config.train, progress=False)
            learned_reg_s = time.perf_counter() - t0
            coarse_template = load_template(args.data, config.layout, None)
            t0 = time.perf_counter()
            coarse_model = train_learned_model(learned_frames, coarse_template, learned_config.train, progress=False)
            coarse_s = time.perf_counter() - t0
            coarse = PoseEstimator(coarse_model, coarse_template, image_size=train.crop_size("learned"))
        sequences, wild = read_sample_labels(DataLayout(args.data).labels, category)
        fresh = read_sample_labels(DataLayout(fresh_dir.name).labels, category)[1] if fresh_dir is not None else []
        ref_label = sequences[template.reference]

        without_head = PoseInferenceConfig(viewpoint_rank_weight=0.0, score_viewpoint_weight=0.0)
        no_prior = PoseEstimator(learned_model, template, config=without_head, image_size=train.crop_size("learned"))
        two_scales = PoseEstimator(learned_model, template, config=PoseInferenceConfig(detect_scales=(1.0, 2.0)),
                                   image_size=train.crop_size("learned"))
        encoder_name = f"the image, {encoders[0]} encoder"
        methods = [("learned dense network (neural mesh, render-and-compare)", as_predict(learned), learned_s, encoder_name, template),
                   ("learned dense network, viewpoint prior off (ablation)", as_predict(no_prior), learned_s, encoder_name, template),
                   ("learned dense network, detector at two scales (option)", as_predict(two_scales), learned_s, encoder_name, template)]
        other_timed = []
        for other_encoder in encoders[1:]:
            other_config = replace(learned_config, train=replace(learned_config.train,
                                                                 learned=replace(train.learned, encoder=other_encoder)))
            t0 = time.perf_counter()
            other_model = train_learned_model(learned_frames, template, other_config.train, progress=False)
            other_s = time.perf_counter() - t0
            other = PoseEstimator(other_model, template, image_size=train.crop_size("learned"))
            methods.append((f"learned dense network, {other_encoder} encoder", as_predict(other), other_s,
                            f"the image, {other_encoder} encoder", template))
            other_timed.append((f"learned, {other_encoder} encoder", other))
        if with_frozen:
            input_name = f"{extractor.name} features" + (" + trainable CNN stem on the image" if use_stem else "")
            methods.append(("frozen backbone + head (neural mesh, render-and-compare)", as_predict(estimator), train_s, input_name,
                            template))
        if everything:
            methods += [("learned dense network, the alignment's mesh as template (ablation)", as_predict(coarse), coarse_s, "the image",
                         coarse_template),
                        ("regression baseline (6D head)", regression_predict(regressor, estimator), reg_s, input_name, template),
                        ("regression baseline (6D head on the learned network)", regression_predict(learned_regressor, learned),
                         learned_reg_s, "the image", template)]
        for name, fn, seconds, inp, method_template in methods:
            for label, protocol, images in (("ours", "ours", wild), ("paper", "paper", wild),
                                            (f"ours, {len(fresh)} fresh images", "ours", fresh)):
                if not images:
                    continue
                report, errors, scores = evaluate_wild(fn, images, ref_label, method_template.center, protocol)
                rows.append((category, name, label, report, inp, seconds, failure_auroc(scores, errors)))
                # As it goes, so a long run stopped half-way still says what it measured.
                print(f"[{category}] {name}, {label}: Acc30 {report.acc30:.1f}, Acc15 {report.acc15:.1f}, median {report.median:.1f}, "
                      f"train {seconds:.0f} s", file=sys.stderr, flush=True)
        # The presence check `train` builds label-free (this benchmark trains on every video, so its bank holds all of them).
        aligned = run_align(learned_config, progress=False)
        embedder = AppearanceEmbedder()
        bank = build_appearance_bank(aligned.aligned_videos, embedder, train.presence, FeatureConfig.crop_margin, progress=False)
        checked = PoseEstimator(learned_model, template, image_size=train.crop_size("learned"),
                                presence=PresenceCheck(bank, embedder, FeatureConfig.crop_margin))
        images = [read_rgb(w.image_path) for w in wild[:8]]
        Ks = [w.K for w in wild[:8]]
        timed = [("learned, with the presence check (as `predict`)", checked), ("learned", learned),
                 ("learned, detector at two scales", two_scales)] + other_timed \
            + ([("learned, the alignment's mesh", coarse)] if everything else []) + ([("frozen + head", estimator)] if with_frozen else [])
        for label, est in timed:
            timings[(category, label)] = {b: timing_split(est, images, Ks, b) for b in (1, 8)}
            print(f"[{category}] {label}: end to end {timings[(category, label)][1]['end to end']:.3f} s per image at batch 1, "
                  f"{timings[(category, label)][8]['end to end']:.3f} at batch 8", file=sys.stderr, flush=True)
        with tempfile.TemporaryDirectory() as tmp:
            ckpt = (args.keep_models or Path(tmp)) / category / "pose" / "model.pt"
            save_checkpoint(ckpt, PoseCheckpoint(model=learned_model, template=template, backbone=learned_backbone(encoders[0]),
                                                 backbone_dim=0, use_stem=False, image_size=train.crop_size("learned"), category=category,
                                                 train_config={}, presence=bank))
            shell[category] = shell_predict_seconds(ckpt, wild[0].image_path, Path(tmp) / "predictions")
        own = checked.estimate_many([read_rgb(w.image_path) for w in wild], [w.K for w in wild])
        strangers = [read_rgb(q) for q in other_category_images(args.data, category)]
        other = checked.estimate_many(strangers, [default_intrinsics(*im.shape[:2]) for im in strangers])
        for signal, value, threshold in (("appearance (the presence check)", lambda p: -1.0 if p.appearance is None else p.appearance,
                                          bank.threshold), ("pose score (ablation)", lambda p: p.score, None)):
            own_v, other_v = np.array([value(p) for p in own]), np.array([value(p) for p in other])
            empty = "-" if threshold is None else f"{100 * np.mean(other_v < threshold):.0f} %"
            missed = "-" if threshold is None else f"{100 * np.mean(own_v < threshold):.0f} %"
            absent.append((category, signal, len(other), separation_auroc(list(own_v), list(other_v)), np.mean(other_v < own_v.min()),
                           "-" if threshold is None else f"{threshold:.3f}", empty, missed,
                           "-" if threshold is None else f"{bank.auroc:.2f}"))
            print(f"[{category}] object-free, {signal}: AUROC {absent[-1][3]:.2f}, called empty {empty}, own called empty {missed}",
                  file=sys.stderr, flush=True)
    print("\n## Accuracy on sample_data in-the-wild images (20 per category)\n")
    print("protocol `ours`: image + intrinsics only (the model finds the object, estimates translation and scale); "
          "`paper`: ground-truth box and translation, as the official code; `ours, N fresh images`: our protocol on "
          "N more wild images from `make-sample --seed 1`.\n")
    print("score AUROC: how well a low score flags an error > 30 degrees (0.5 = chance).\n")
    print("| category | method | protocol | Acc30 | Acc15 | median (deg) | score AUROC | input | train (s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for c, name, protocol, r, inp, sec, auroc in rows:
        print(f"| {c} | {name} | {protocol} | {r.acc30:.1f} | {r.acc15:.1f} | {r.median:.1f} | {auroc:.2f} | {inp} | {sec:.0f} |")
    for name in sorted({r[1] for r in rows}):
        for protocol in sorted({r[2] for r in rows}):
            sel = [r[3] for r in rows if r[1] == name and r[2] == protocol]
            print(f"| mean | {name} | {protocol} | {np.mean([s.acc30 for s in sel]):.1f} | {np.mean([s.acc15 for s in sel]):.1f} | "
                  f"{np.mean([s.median for s in sel]):.1f} | | | |")
    print("\n## Training time against the network's bare step (the default model)\n")
    print("bare step: the network's forward + backward alone on one batch of random crops, measured right after the training "
          "in the same run; the ratio is the training's seconds over steps x bare step (1 = nothing but the network), which "
          "compares across machines where the seconds do not.\n")
    print("| category | encoder | frames | steps | train (s) | bare step (s) | steps x bare step (s) | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for c, encoder, n, steps, seconds, bare in training:
        print(f"| {c} | {encoder} | {n} | {steps} | {seconds:.0f} | {bare:.3f} | {steps * bare:.0f} | {seconds / (steps * bare):.2f} |")
    print("\n## Time per image (seconds, CPU, 8 test images), the network on 1 or 8 images at a time\n")
    print("detect: both detection passes of the network; features: the pose crop through the network (frozen: backbone + head); "
          "presence: the appearance check on the detected box (ImageNet CNN + bank); "
          "end to end: image in, pose out, model loaded.\n")
    print("| category | model | batch | detect | features | presence | template matching | refinement | end to end |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (c, label), by_batch in timings.items():
        for b, t in by_batch.items():
            print(f"| {c} | {label} | {b} | {t['detect']:.3f} | {t['features']:.3f} | {t['presence']:.3f} | {t['template_matching']:.3f} | "
                  f"{t['refine']:.3f} | {t['end to end']:.3f} |")
    print("\n## Images without the object (the other categories' wild images), learned model\n")
    print("AUROC: the probability that one of the category's images scores above one without its object; below all: the "
          "share of object-free images that score below every image of the category; threshold: where `train`'s label-free "
          "calibration says \"no object\" (training frames against another video's bank frames, and the same frames with the "
          "object blurred away), with the share of object-free images called empty there and of the category's images wrongly "
          "called empty.\n")
    print("| category | signal | object-free images | AUROC | below all | threshold | object-free called empty | own called empty | "
          "calibration AUROC |")
    print("|---|---|---|---|---|---|---|---|---|")
    for c, signal, n, auroc, below, threshold, empty, missed, calib_auroc in absent:
        print(f"| {c} | {signal} | {n} | {auroc:.2f} | {100 * below:.0f} % | {threshold} | {empty} | {missed} | {calib_auroc} |")
    print("\n## `python -m uns_pose predict` on one image, from the shell (learned model; imports, checkpoint, pose grid included)\n")
    print("| category | seconds |")
    print("|---|---|")
    for c, seconds in shell.items():
        print(f"| {c} | {seconds:.1f} |")


if __name__ == "__main__":
    main()
