"""Score the pose models ``train`` (or the viewer) saved, as a user gets them — no training here:
accuracy on the sample's wild images under our protocol (image + intrinsics only), the
"no <category> found" verdicts of ``predict`` at each model's own label-free threshold on the other
categories' wild images and on its own, and the time per image at batch 1 and 8. With
``--inference``, inference options (``PoseInferenceConfig`` fields) against the defaults on the same
models, on the sample's wild images and on fresh ones generated from ``--fresh-seeds``: an option is
measured without retraining.

    python benchmarks/trained.py --out OUT [--categories car chair mug] [--data sample_data]
        [--inference viewpoint_rank_weight=0.1 --inference detect_scales=1,2] [--fresh-seeds 1 2]

Reads ``OUT/<category>/pose/model.pt``; a category without one is skipped with a line.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import torch

from uns_pose.data.images import read_rgb
from uns_pose.data.labels import read_sample_labels
from uns_pose.devices import cpu_kernels
from uns_pose.eval.pose import as_predict, evaluate_wild, other_category_images, timing_split
from uns_pose.layout import CategoryLayout, DataLayout
from uns_pose.pose.checkpoint import load_checkpoint
from uns_pose.pose.config import PoseInferenceConfig
from uns_pose.pose.stage import make_estimator, predict_images
from uns_pose.synthetic.generate import make_fresh_wild

REPO = Path(__file__).resolve().parents[1]


def given_a_pose(record: dict) -> bool:
    """Whether ``predict`` gave the image a pose (an object found, above the model's threshold)."""
    return record.get("object_found", True) and record["score"] > -1


def inference_option(text: str) -> tuple[str, object]:
    """``name=value`` -> (name, value) for a :class:`PoseInferenceConfig` field, the value typed like
    the field's default (a tuple as comma-separated numbers)."""
    name, _, value = text.partition("=")
    defaults = {f.name: getattr(PoseInferenceConfig(), f.name) for f in fields(PoseInferenceConfig)}
    if name not in defaults or not value:
        raise argparse.ArgumentTypeError(f"--inference {text!r}: expected NAME=VALUE with NAME one of {', '.join(defaults)}")
    default = defaults[name]
    try:
        if isinstance(default, tuple):
            return name, tuple(float(v) for v in value.split(","))
        if isinstance(default, bool):
            return name, {"true": True, "false": False}[value.lower()]
        return name, type(default)(value)
    except (ValueError, KeyError):
        raise argparse.ArgumentTypeError(f"--inference {text!r}: expected a value like {default!r}") from None


def compare_options(estimators: dict, image_sets: dict[str, list], reference_label, template_center,
                    known: dict | None = None) -> dict:
    """Rotation errors (degrees) of each of ``estimators`` ({label: PoseEstimator}) on each image set
    ({name: wild labels}), the model's reference video labelled ``reference_label``:
    {label: {set name: (N,) errors}}. ``known``: errors already measured, in that shape (not measured again)."""
    out = {label: dict((known or {}).get(label, {})) for label in estimators}
    for name, wild in image_sets.items():
        for label, estimator in estimators.items():
            if name not in out[label]:
                out[label][name] = np.asarray(evaluate_wild(as_predict(estimator), wild, reference_label, template_center)[1])
    return out


def print_options(category: str, errors: dict, seconds: dict) -> None:
    """One row per option: Acc30 / Acc15 per image set, the images within 30 degrees in all, how
    many of them the option gains and loses against the defaults (the first row), and its seconds
    an image at batch 1 (``seconds``: {label: s}, measured one after the other in this run)."""
    labels = list(errors)
    sets = list(errors[labels[0]])
    base = np.concatenate([errors[labels[0]][s] for s in sets])
    print(f"\n## {category}: inference options on the saved model (Acc30 / Acc15)\n")
    print("| option | " + " | ".join(f"{s} ({len(errors[labels[0]][s])})" for s in sets) + " | within 30 deg | gained / lost | "
          "s / image, batch 1 |")
    print("|---|" + "---|" * (len(sets) + 3))
    for label in labels:
        cells = [f"{100 * np.mean(errors[label][s] <= 30):.1f} / {100 * np.mean(errors[label][s] <= 15):.1f}" for s in sets]
        every = np.concatenate([errors[label][s] for s in sets])
        change = "-" if label == labels[0] else f"{int(((base > 30) & (every <= 30)).sum())} / {int(((base <= 30) & (every > 30)).sum())}"
        print(f"| {label} | " + " | ".join(cells) + f" | {int((every <= 30).sum())} of {len(every)} | {change} | {seconds[label]:.3f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="the stage outputs holding OUT/<category>/pose/model.pt")
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--categories", nargs="+", default=["car", "chair", "mug"])
    parser.add_argument("--inference", type=inference_option, action="append", default=[], metavar="NAME=VALUE",
                        help="an inference option to score against the defaults (repeat for more; each is its own row)")
    parser.add_argument("--fresh-seeds", type=int, nargs="*", default=[1, 2],
                        help="generator seeds of the fresh wild images the options are also scored on (the sample is seed 0)")
    parser.add_argument("--fresh-wild", type=int, default=60, help="fresh wild images per category and seed")
    args = parser.parse_args()
    torch.set_num_threads(2)
    print(f"CPU kernels: {cpu_kernels()}")
    rows, option_errors, option_seconds = [], {}, {}
    fresh = tempfile.TemporaryDirectory() if args.inference else None
    if fresh is not None:
        for seed in args.fresh_seeds:
            make_fresh_wild(Path(fresh.name) / f"seed{seed}", seed, args.categories, args.fresh_wild)
    for category in args.categories:
        path = CategoryLayout(args.out, category).pose_model
        if not path.is_file():
            print(f"{category}: no model at {path}, skipped", file=sys.stderr)
            continue
        ckpt = load_checkpoint(path)
        estimator = make_estimator(ckpt)
        sequence_labels, wild = read_sample_labels(args.data / "labels", category)
        report, sample_errors, _ = evaluate_wild(as_predict(estimator), wild, sequence_labels[ckpt.template.reference],
                                                 ckpt.template.center)
        own = [w.image_path for w in wild]
        other = other_category_images(args.data, category)
        with tempfile.TemporaryDirectory() as tmp:
            own_records = predict_images(own, path, Path(tmp) / "own", category=category)
            other_records = predict_images(other, path, Path(tmp) / "other", category=category)
        images, Ks = [read_rgb(w.image_path) for w in wild[:8]], [w.K for w in wild[:8]]
        threshold = None if ckpt.presence is None else ckpt.presence.threshold
        seconds = {b: timing_split(estimator, images, Ks, b)["end to end"] for b in (1, 8)}
        rows.append((category, report, sum(map(given_a_pose, own_records)), len(own_records),
                     sum(not given_a_pose(r) for r in other_records), len(other_records), threshold, seconds))
        if args.inference:
            sets = {"sample": wild} | {f"seed {seed}": read_sample_labels(DataLayout(Path(fresh.name) / f"seed{seed}").labels, category)[1]
                                       for seed in args.fresh_seeds}
            options = {"defaults": estimator}
            for name, value in args.inference:
                options[f"{name}={value}"] = make_estimator(ckpt, config=replace(PoseInferenceConfig(), **{name: value}))
            option_errors[category] = compare_options(options, sets, sequence_labels[ckpt.template.reference], ckpt.template.center,
                                                      known={"defaults": {"sample": np.asarray(sample_errors)}})
            option_seconds[category] = {label: timing_split(option, images, Ks, 1)["end to end"] for label, option in options.items()}
        print(f"[{category}] done", file=sys.stderr, flush=True)
    print("\n## Trained models as saved (our protocol; `predict` at the model's own threshold)\n")
    print("| category | Acc30 | Acc15 | median (deg) | own images given a pose | object-free images called empty | threshold | "
          "s / image, batch 1 | batch 8 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for category, r, kept, n_own, empty, n_other, threshold, seconds in rows:
        limit = "-" if threshold is None else f"{threshold:.3f}"
        print(f"| {category} | {r.acc30:.1f} | {r.acc15:.1f} | {r.median:.1f} | {kept}/{n_own} ({100 * kept / n_own:.0f} %) | "
              f"{empty}/{n_other} ({100 * empty / n_other:.0f} %) | {limit} | {seconds[1]:.3f} | {seconds[8]:.3f} |")
    for category, errors in option_errors.items():
        print_options(category, errors, option_seconds[category])


if __name__ == "__main__":
    main()
