"""The subcommands: thin wrappers that resolve a config, call the stage and print its summary."""

from __future__ import annotations

import json
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import tyro

from uns_pose.align.stage import AlignStageConfig, format_alignment_table, run_align
from uns_pose.align.summary import alignment_from_summary
from uns_pose.devices import DeviceName
from uns_pose.errors import UnsPoseError
from uns_pose.io import atomic_write_json
from uns_pose.layout import CategoryLayout, DataLayout
from uns_pose.pose.stage import TrainStageConfig, absence_reason, run_train
from uns_pose.reconstruct.prepare import PrepareConfig, format_table, prepare_category
from uns_pose.reconstruct.sfm import SfmConfig, extract_video_frames, run_sfm, write_sfm_video
from uns_pose.synthetic.generate import SampleConfig, make_sample


@dataclass(frozen=True)
class MakeSample(SampleConfig):
    """Regenerate the synthetic sample data (CO3D layout + ground truth kept apart)."""

    def main(self) -> None:
        make_sample(self)
        print(f"wrote {', '.join(self.categories)} to {self.out}")


@dataclass(frozen=True)
class Prepare(PrepareConfig):
    """Filter videos, clean point clouds and build coarse meshes (cached, resumable)."""

    def main(self) -> None:
        report = prepare_category(self)
        atomic_write_json(self.layout.prepare_config, self)
        print(format_table(report))


@dataclass(frozen=True)
class Sfm:
    """Structure from motion on a folder of frames (or a video) into a CO3D-layout sequence."""

    frames_dir: tyro.conf.Positional[Path]
    """Folder of frames (read, or written when --video is given)."""
    out: Path = Path("captures")
    """CO3D-layout root to write into (``OUT/<category>/<sequence>``)."""
    category: str = "object"
    """Category name of the capture."""
    sequence: str | None = None
    """Sequence name (default: the frames folder's name)."""
    masks: Path | None = None
    """Folder of foreground masks named like the frames (``<stem>.png``); without it masks come
    from the convex hull of the sparse points near the orbit centre."""
    video: Path | None = None
    """A video file to extract frames from into FRAMES_DIR first."""
    max_frames: int = 100
    """Frames extracted from --video (evenly spaced)."""
    sfm: SfmConfig = field(default_factory=SfmConfig)

    def main(self) -> None:
        if self.video is not None:
            n = len(extract_video_frames(self.video, self.frames_dir, self.max_frames))
            print(f"extracted {n} frames from {self.video} into {self.frames_dir}")
        sequence = self.sequence or Path(self.frames_dir).resolve().name
        if not sequence.replace("_", "").replace("-", "").isalnum():
            raise UnsPoseError(f"sequence name {sequence!r}: expected letters, digits, '_' or '-'")
        with tempfile.TemporaryDirectory(prefix="uns_pose_sfm_") as work:
            result = run_sfm(self.frames_dir, self.sfm, masks_dir=self.masks, work_dir=Path(work))
        write_sfm_video(result, self.frames_dir, self.out, self.category, sequence, self.masks)
        total = len(result.image_names) + len(result.unregistered)
        print(
            f"registered {len(result.image_names)} of {total} frames, {len(result.points)} points"
            f" -> {Path(self.out) / self.category / sequence}"
        )
        if result.unregistered:
            print("unregistered (left out of the annotations): " + json.dumps(result.unregistered))


@dataclass(frozen=True)
class Align(AlignStageConfig):
    """Align a category's videos into one canonical frame (runs prepare if needed)."""

    def main(self) -> None:
        result = run_align(self)
        atomic_write_json(self.layout.align_config, self)
        print(format_alignment_table(result))


@dataclass(frozen=True)
class Evaluate:
    """Evaluate against labels: alignments (ZSP protocol) or single-image poses (sample, PASCAL3D+, ObjectNet3D)."""

    category: tuple[str, ...] = ("car",)
    """Categories to evaluate (each must have been aligned / trained)."""
    task: Literal["alignment", "pose"] = "alignment"
    """``alignment`` (the ZSP protocol) or ``pose`` (single images)."""
    dataset: Literal["sample", "pascal3d", "objectnet3d"] = "sample"
    """For ``pose``: ``sample`` (DATA's in-the-wild images), ``pascal3d`` or ``objectnet3d`` (needs --root)."""
    data: Path = Path("sample_data")
    """The data root the alignment was computed from."""
    out: Path = Path("outputs")
    """Where ``align`` / ``train`` wrote their results."""
    labels: Path | None = None
    """ZSP-format label folder (``<category>/<sequence>.json``); default ``DATA/labels`` (the sample's)."""
    root: Path | None = None
    """PASCAL3D+ / ObjectNet3D root (``Annotations/``, ``Images/``)."""
    reference_label: Path | None = None
    """For PASCAL3D+ / ObjectNet3D: the reference video's hand label (``tform_obj.pt``) or a sample-style
    json with ``world_from_canonical``, which maps the learned canonical frame to the dataset's."""
    references: int = 5
    """Random references reported as mean ± std beside the automatic one (alignment)."""
    seed: int = 0

    def main(self) -> None:
        if self.task == "alignment":
            self._alignment()
        elif self.task == "pose":
            self._pose()
        else:
            raise UnsPoseError(f"task {self.task!r}: expected 'alignment' or 'pose'")

    def _alignment(self) -> None:
        from uns_pose.data.labels import read_zsp_labels
        from uns_pose.eval.alignment import evaluate_category_alignment, format_evaluation

        labels_dir = self.labels or DataLayout(self.data).labels
        labels = read_zsp_labels(labels_dir)
        results = []
        for category in self.category:
            summary_path = CategoryLayout(self.out, category).alignment_summary
            if not summary_path.is_file():
                raise UnsPoseError(f"{summary_path}: no alignment; run python -m uns_pose align --category {category} first")
            if category not in labels:
                raise UnsPoseError(f"no labels for category {category!r} in {labels_dir}")
            alignment = alignment_from_summary(json.loads(summary_path.read_text()))
            results.append(
                evaluate_category_alignment(
                    category, alignment.reference, alignment.pairwise, labels[category], self.references, self.seed, alignment.consensus,
                    alignment.symmetry, alignment.reference_from_source,
                )
            )
        print(format_evaluation(results))

    def _pose(self) -> None:
        from uns_pose.data.labels import read_sample_labels
        from uns_pose.data.pascal3d import read_annotations
        from uns_pose.eval.pose import as_predict, evaluate_annotated, evaluate_wild, reference_from_label_file
        from uns_pose.pose.checkpoint import load_checkpoint
        from uns_pose.pose.stage import make_estimator

        if self.dataset != "sample" and (self.root is None or self.reference_label is None):
            raise UnsPoseError(f"--dataset {self.dataset} needs --root DIR and --reference-label PATH (the reference video's label)")
        print("| category | dataset | protocol | n | Acc30 | Acc15 | median (deg) |")
        print("|---|---|---|---|---|---|---|")
        for category in self.category:
            ckpt = load_checkpoint(CategoryLayout(self.out, category).pose_model)
            predict = as_predict(make_estimator(ckpt))
            if self.dataset == "sample":
                sequences, wild = read_sample_labels(DataLayout(self.data).labels, category)
                rows = [
                    (protocol, evaluate_wild(predict, wild, sequences[ckpt.template.reference], ckpt.template.center, protocol)[0])
                    for protocol in ("ours", "paper")
                ]
            else:
                learned_from_dataset = reference_from_label_file(self.reference_label)
                rows = [("GT box", evaluate_annotated(predict, read_annotations(self.root, [category]), learned_from_dataset)[0])]
            for protocol, r in rows:
                print(f"| {category} | {self.dataset} | {protocol} | {r.n} | {r.acc30:.1f} | {r.acc15:.1f} | {r.median:.1f} |")


@dataclass(frozen=True)
class Train(TrainStageConfig):
    """Train the single-image pose model of a category from its aligned videos (runs align if needed)."""

    def main(self) -> None:
        from uns_pose.pose.recording import RerunTrainLogger

        rrd = self.rerun_out or self.layout.train_recording
        logger = RerunTrainLogger(rrd)
        on_epoch = _sample_epoch_metrics(self) if DataLayout(self.data).wild_labels(self.category).is_dir() else None
        ckpt, path, heldout = run_train(self, logger=logger, on_epoch=on_epoch)
        logger.close()
        trained = ckpt.train_config
        print(f"trained {self.category} pose model ({ckpt.backbone} features, {ckpt.image_size} px, {trained['trained_epochs']} epochs "
              f"over {trained['training_frames']} frames) -> {path}")
        if heldout:
            print(f"held-out video {heldout['sequence']} (label-free check against its alignment cameras, image only): "
                  f"median {heldout['median_deg']:.1f} deg, Acc30 {heldout['acc30']:.0f} after epoch {heldout['epoch']}")
        print(f"rerun recording: {rrd}")


def _sample_epoch_metrics(config):
    """Per-epoch accuracy on the sample's labelled test images (evaluation code, logged only)."""
    from uns_pose.data.labels import read_sample_labels
    from uns_pose.eval.pose import as_predict, evaluate_wild
    from uns_pose.pose.stage import make_estimator

    sequences, wild = read_sample_labels(DataLayout(config.data).labels, config.category)

    def on_epoch(epoch, ckpt):
        if ckpt.template.reference not in sequences:
            return {}
        predict = as_predict(make_estimator(ckpt, config.features))
        report, _, _ = evaluate_wild(predict, wild[:8], sequences[ckpt.template.reference], ckpt.template.center)
        return {"acc30": report.acc30, "median_deg": report.median}

    return on_epoch


@dataclass(frozen=True)
class Predict:
    """Estimate the pose of the category's object in images: PREDICTIONS/<stem>.json and PREDICTIONS/<stem>_overlay.png."""

    images: tyro.conf.Positional[tuple[Path, ...]]
    """Image files."""
    category: str = "car"
    out: Path = Path("outputs")
    """Where ``train`` wrote the model (OUT/<category>/pose/model.pt), as for every other command."""
    predictions: Path = Path("predictions")
    """Where the json files and overlays go."""
    checkpoint: Path | None = None
    """A model file (default: OUT/<category>/pose/model.pt)."""
    K: tuple[float, float, float, float] | None = None
    """Intrinsics fx fy cx cy (default: principal point at the centre, 55 degree horizontal FOV)."""
    device: DeviceName = "auto"
    """Where the model runs: ``cpu``, ``cuda`` or ``auto`` (CUDA when present)."""

    def main(self) -> None:
        import numpy as np

        from uns_pose.features.backbone import FeatureConfig
        from uns_pose.pose.stage import predict_images

        if not self.images:
            raise UnsPoseError("no images given; expected one or more image files")
        K = None if self.K is None else np.array([[self.K[0], 0, self.K[2]], [0, self.K[1], self.K[3]], [0, 0, 1.0]])
        checkpoint = self.checkpoint or CategoryLayout(self.out, self.category).pose_model
        results = predict_images(list(self.images), checkpoint, self.predictions, K, FeatureConfig(device=self.device),
                                 category=self.category)
        for r in results:
            if "error" in r:
                print(f"error: {r['error']}", file=sys.stderr)
            else:
                found = "" if r.get("object_found", True) else f", no {self.category} found ({absence_reason(r)})"
                print(f"{r['image']}: score {r['score']:.3f}{found} -> {Path(self.predictions) / (Path(r['image']).stem + '.json')}")
        failed = sum("error" in r for r in results)
        if failed == len(results):
            raise UnsPoseError(f"{'the image' if failed == 1 else f'all {failed} images'} failed (listed above); nothing was written")
        if failed:
            raise UnsPoseError(f"{failed} of {len(results)} images failed (listed above); the others were written to {self.predictions}")
