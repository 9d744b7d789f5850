"""Score the pose models ``train`` (or the viewer) saved, as a user gets them — no training here:
accuracy on the sample's wild images under our protocol (image + intrinsics only), the
"no <category> found" verdicts of ``predict`` at each model's own label-free threshold on the other
categories' wild images and on its own, and the time per image at batch 1 and 8.

    python benchmarks/trained.py --out OUT [--categories car chair mug] [--data sample_data]

Reads ``OUT/<category>/pose/model.pt``; a category without one is skipped with a line.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch

from uns_pose.data.images import read_rgb
from uns_pose.data.labels import read_sample_labels
from uns_pose.devices import cpu_kernels
from uns_pose.eval.pose import as_predict, evaluate_wild, other_category_images, timing_split
from uns_pose.layout import CategoryLayout
from uns_pose.pose.checkpoint import load_checkpoint
from uns_pose.pose.stage import make_estimator, predict_images

REPO = Path(__file__).resolve().parents[1]


def given_a_pose(record: dict) -> bool:
    """Whether ``predict`` gave the image a pose (an object found, above the model's threshold)."""
    return record.get("object_found", True) and record["score"] > -1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="the stage outputs holding OUT/<category>/pose/model.pt")
    parser.add_argument("--data", type=Path, default=REPO / "sample_data")
    parser.add_argument("--categories", nargs="+", default=["car", "chair", "mug"])
    args = parser.parse_args()
    torch.set_num_threads(2)
    print(f"CPU kernels: {cpu_kernels()}")
    rows = []
    for category in args.categories:
        path = CategoryLayout(args.out, category).pose_model
        if not path.is_file():
            print(f"{category}: no model at {path}, skipped", file=sys.stderr)
            continue
        ckpt = load_checkpoint(path)
        estimator = make_estimator(ckpt)
        sequence_labels, wild = read_sample_labels(args.data / "labels", category)
        report, _, _ = evaluate_wild(as_predict(estimator), wild, sequence_labels[ckpt.template.reference], ckpt.template.center)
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
        print(f"[{category}] done", file=sys.stderr, flush=True)
    print("\n## Trained models as saved (our protocol; `predict` at the model's own threshold)\n")
    print("| category | Acc30 | Acc15 | median (deg) | own images given a pose | object-free images called empty | threshold | "
          "s / image, batch 1 | batch 8 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for category, r, kept, n_own, empty, n_other, threshold, seconds in rows:
        limit = "-" if threshold is None else f"{threshold:.3f}"
        print(f"| {category} | {r.acc30:.1f} | {r.acc15:.1f} | {r.median:.1f} | {kept}/{n_own} ({100 * kept / n_own:.0f} %) | "
              f"{empty}/{n_other} ({100 * empty / n_other:.0f} %) | {limit} | {seconds[1]:.3f} | {seconds[8]:.3f} |")


if __name__ == "__main__":
    main()
