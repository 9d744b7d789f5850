"""The ``train`` and ``predict`` stages at the disk edge."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from uns_pose.align.stage import AlignStageConfig, AlignStageResult, run_align, settings_differences
from uns_pose.data.images import read_rgb, write_png
from uns_pose.devices import resolve_device
from uns_pose.errors import UnsPoseError
from uns_pose.execution import ExecutorConfig
from uns_pose.features.backbone import FeatureConfig, backbone_family, make_extractor
from uns_pose.geometry.cameras import default_intrinsics
from uns_pose.io import atomic_write_json, config_key, load_tensors, read_cache, read_json, save_tensors, to_jsonable
from uns_pose.pose.augment import build_context_frames
from uns_pose.pose.checkpoint import FORMAT as CHECKPOINT_FORMAT
from uns_pose.pose.checkpoint import PoseCheckpoint, learned_backbone, learned_encoder, load_checkpoint, save_checkpoint
from uns_pose.pose.config import PoseInferenceConfig, PoseTrainConfig
from uns_pose.pose.data import build_training_frames
from uns_pose.pose.inference import PoseEstimator, PosePrediction
from uns_pose.pose.overlay import draw_overlay
from uns_pose.pose.presence import AppearanceEmbedder, PresenceCheck, build_appearance_bank, holds_object
from uns_pose.pose.template import load_template
from uns_pose.pose.train import TrainLogger, train_learned_model, train_pose_model
from uns_pose.pose.validate import check_heldout, heldout_sequence, split_frames


@dataclass(frozen=True)
class TrainStageConfig(AlignStageConfig):
    """Train the single-image pose model of a category from its aligned videos (runs align if needed)."""

    train: PoseTrainConfig = field(default_factory=PoseTrainConfig)
    rerun_out: Path | None = None
    """Where the training recording goes (default: OUT/<category>/pose/train.rrd)."""


def pose_network(train: PoseTrainConfig, backbone: str) -> str:
    """``learned`` or ``frozen``: what ``train.network`` resolves to for the alignment's backbone."""
    if train.network != "auto":
        return train.network
    return "frozen" if backbone_family(backbone) == "dinov2" else "learned"


def prepare_training(config: TrainStageConfig, *, aligned: AlignStageResult | None = None, progress: bool = True):
    """Align (cached; pass ``aligned`` when the caller already did), then the template and the
    training frames: context crops for the learned network, or cached backbone features (and the
    backbone) for the frozen one.

    Returns (frames, template, extractor); extractor is None for the learned network."""
    aligned = aligned or run_align(config, progress=progress)
    alignment = aligned.alignment
    videos = aligned.aligned_videos
    template = load_template(Path(config.data), config.layout, config.train.template_edge)
    network = pose_network(config.train, aligned.backbone)
    size = config.train.crop_size(network, backbone_family(aligned.backbone))
    if network == "learned":
        frames = build_context_frames(videos, alignment.reference_from_source, config.train.frames_per_video,
                                      context_size=2 * size, progress=progress)
        return frames, template, None
    extractor = make_extractor(replace(config.features, features=aligned.backbone, image_size=size))
    frames = build_training_frames(videos, alignment.reference_from_source, extractor, config.train.frames_per_video,
                                   config.train.augment_variants, config.train.seed, progress=progress)
    return frames, template, extractor


def train_key(config: TrainStageConfig, alignment_key: str) -> str:
    """Cache key of a trained model: the training config, the alignment it was trained from and the
    checkpoint format (a half-done training of an older network is not resumed into a newer one)."""
    # Resolved paths: `sample_data` and `/abs/sample_data` are the same training run.
    same = replace(config, data=Path(config.data).resolve(), out=Path(config.out).resolve(), force=False, rerun_out=None,
                   execution=ExecutorConfig())
    return config_key(same, alignment_key, CHECKPOINT_FORMAT)


def run_train(config: TrainStageConfig, *, logger: TrainLogger | None = None, on_epoch=None, on_heldout=None,
              aligned: AlignStageResult | None = None, progress: bool = True) -> tuple[PoseCheckpoint, Path, dict | None]:
    """Train and save ``OUT/<category>/pose/model.pt``; ``on_epoch(epoch, checkpoint)`` may return
    metrics to log; ``on_heldout(epoch, frames, check, template)`` gets each check of the held-out
    video (its :class:`ContextFrames`, a :class:`uns_pose.pose.validate.HeldOutCheck`).

    Returns the checkpoint, its path and the last held-out check (sequence, epoch, median_deg,
    acc30) or None when no video was held out."""
    aligned = aligned or run_align(config, progress=progress)
    frames, template, extractor = prepare_training(config, aligned=aligned, progress=progress)
    if extractor is None:
        backbone, dim, use_stem, size = learned_backbone(config.train.learned.encoder), 0, False, config.train.crop_size("learned")
    else:
        backbone, dim, use_stem, size = extractor.name, extractor.dim, extractor.name == "offline", extractor.config.image_size

    learned = config.train.learned
    device = resolve_device(config.features.device)
    held_name = heldout_sequence(aligned.alignment) if extractor is None and learned.holdout else None
    frames, held = split_frames(frames, held_name)
    heldout = {}
    count = len(frames.K)  # training frames (both kinds of frames hold one K each)
    epochs = learned.epochs_for(count) if extractor is None else config.train.frozen.epochs
    margin = config.features.crop_margin

    def wrap(epoch, model):
        metrics = {}
        last = epoch + 1 == epochs
        if held is not None and ((epoch + 1) % learned.validate_every == 0 or last):
            check = check_heldout(PoseEstimator(model, template, image_size=size, crop_margin=margin, device=device,
                                                temperature=config.train.temperature), held)
            errors = check.errors
            if on_heldout is not None:
                on_heldout(epoch + 1, held, check, template)
            heldout.update(sequence=held_name, epoch=epoch + 1, median_deg=float(np.median(errors)),
                           acc30=float((errors < 30).mean() * 100))
            metrics = {"heldout_median_deg": heldout["median_deg"], "heldout_acc30": heldout["acc30"]}
        if on_epoch is not None:
            metrics.update(on_epoch(epoch, PoseCheckpoint(model=model, template=template, backbone=backbone, backbone_dim=dim,
                                                           use_stem=use_stem, image_size=size, category=config.category,
                                                           train_config={})) or {})
        return metrics

    layout = config.layout
    key = train_key(config, aligned.key)
    resume = read_cache(layout.train_state, load_tensors)
    if not isinstance(resume, dict) or resume.get("key") != key:
        resume = None  # another config's or alignment's run: start afresh
    if resume is not None:
        heldout.update(json.loads(resume["heldout"]))
        print(f"resuming the {config.category} pose model's training after epoch {resume['epoch']} ({layout.train_state})", flush=True)

    def save_state(state: dict) -> None:
        save_tensors(layout.train_state, {**state, "key": key, "heldout": json.dumps(heldout)})

    hooks = dict(logger=logger, on_epoch=wrap if on_epoch is not None or held is not None else None, progress=progress,
                 resume=resume, save_state=save_state, device=device)
    if extractor is None:
        model = train_learned_model(frames, template, config.train, **hooks)
    else:
        model = train_pose_model(frames, template, dim, use_stem, config.train, **hooks)
    presence = None
    if config.train.presence.enabled and AppearanceEmbedder.available():
        presence = build_appearance_bank(aligned.aligned_videos, AppearanceEmbedder(device), config.train.presence, margin,
                                         progress=progress)
    ckpt = PoseCheckpoint(model=model, template=template, backbone=backbone, backbone_dim=dim, use_stem=use_stem, image_size=size,
                          category=config.category, train_config={**to_jsonable(config.train), "trained_epochs": epochs,
                                                                  "training_frames": count, "crop_margin": margin},
                          presence=presence)
    save_checkpoint(layout.pose_model, ckpt)
    atomic_write_json(layout.train_record, {"key": key, "config": config, "heldout": heldout or None, "alignment_key": aligned.key})
    layout.train_state.unlink(missing_ok=True)
    return ckpt, layout.pose_model, heldout or None


def existing_model(config: TrainStageConfig, aligned: AlignStageResult) -> tuple[PoseCheckpoint, list[str]] | None:
    """The pose model already in ``OUT/<category>/pose/``, whatever settings trained it, and how they
    differ from ``config``'s (``--train.*`` options; "the alignment" when it was trained from
    another); None when there is none that loads (then only :func:`run_train` can make one)."""
    layout = config.layout
    ckpt = read_cache(layout.pose_model, load_checkpoint)
    if ckpt is None or ckpt.category != config.category:
        return None
    record = read_cache(layout.train_record, read_json)
    if not isinstance(record, dict) or "config" not in record:
        return ckpt, ["its training settings (not recorded)"]
    made, asked = record["config"], json.loads(json.dumps(to_jsonable(config)))
    differences = settings_differences({"train": made.get("train", {})}, {"train": asked["train"]})
    if record.get("alignment_key", aligned.key) != aligned.key:
        differences.append("an earlier alignment than the one shown")
    return ckpt, differences


def make_estimator(
    ckpt: PoseCheckpoint, features: FeatureConfig = FeatureConfig(), config: PoseInferenceConfig = PoseInferenceConfig()
) -> PoseEstimator:
    """The checkpoint's model with the backbone it was trained on (none for the learned network), on
    ``features.device``."""
    # What it was trained with: the crops' margin and the vMF temperature.
    device = resolve_device(features.device)
    presence = None if ckpt.presence is None else PresenceCheck(ckpt.presence, AppearanceEmbedder(device), ckpt.crop_margin)
    trained = dict(config=config, crop_margin=ckpt.crop_margin, device=device, temperature=ckpt.temperature, presence=presence)
    if learned_encoder(ckpt.backbone) is not None:
        return PoseEstimator(ckpt.model, ckpt.template, image_size=ckpt.image_size, **trained)
    extractor = make_extractor(replace(features, features=ckpt.backbone, image_size=ckpt.image_size, crop_margin=ckpt.crop_margin),
                               notify=lambda m: None)
    if extractor.name != ckpt.backbone:
        raise UnsPoseError(f"checkpoint was trained on {ckpt.backbone} features, but {extractor.name} is what loads here")
    return PoseEstimator(ckpt.model, ckpt.template, extractor=extractor, use_stem=ckpt.use_stem, **trained)


def predict_images(
    images: list[Path],
    checkpoint: Path,
    out: Path,
    K: np.ndarray | None = None,
    features: FeatureConfig = FeatureConfig(),
    config: PoseInferenceConfig = PoseInferenceConfig(),
    category: str | None = None,
    batch_size: int = 8,
) -> list[dict]:
    """Write ``OUT/<stem>.json`` (R, t object->camera, K, score) and ``OUT/<stem>_overlay.png`` per image;
    a checkpoint of another ``category`` than the one asked for is refused.

    Each image succeeds or fails on its own: the result per image (in order) is its record, or
    ``{"image": path, "error": message}`` when it cannot be read or is too small."""
    resolve_device(features.device)  # --device cuda without a GPU: refused before the checkpoint loads
    ckpt = load_checkpoint(checkpoint)
    if category is not None and ckpt.category != category:
        raise UnsPoseError(f"{checkpoint}: a pose model of {ckpt.category!r}, not of {category!r}; pass the {category} checkpoint")
    estimator = make_estimator(ckpt, features, config)
    results: dict[Path, dict] = {}
    for start in range(0, len(images), batch_size):
        readable = []
        for path in map(Path, images[start : start + batch_size]):
            try:
                readable.append((path, _read_test_image(path)))
            except UnsPoseError as exc:
                results[path] = {"image": str(path), "error": str(exc)}
        Ks = [default_intrinsics(*image.shape[:2]) if K is None else K for _, image in readable]
        for (path, image), prediction in zip(readable, estimator.estimate_many([im for _, im in readable], Ks)):
            record = {
                "image": str(path),
                "R": prediction.camera_from_object[:3, :3],
                "t": prediction.camera_from_object[:3, 3],
                "K": prediction.K,
                "score": prediction.score,
                "match_score": prediction.match_score,
                "box": prediction.box,
                "category": ckpt.category,
                "object_frame": f"canonical frame of {ckpt.category} (reference video {ckpt.template.reference})",
                "timings": prediction.timings,
                "viewpoint": prediction.viewpoint,
                **object_found(prediction, ckpt),
            }
            atomic_write_json(Path(out) / f"{path.stem}.json", record)
            write_png(Path(out) / f"{path.stem}_overlay.png", draw_overlay(image, prediction, ckpt.template))
            results[path] = json.loads(json.dumps(to_jsonable(record)))
    return [results[Path(path)] for path in images]


def object_found(prediction: PosePrediction, ckpt: PoseCheckpoint) -> dict:
    """``{"object_found": bool, "appearance": similarity, "appearance_threshold": threshold}`` by the
    checkpoint's appearance bank (:mod:`uns_pose.pose.presence`): no object where the detector found
    none or the crop looks less like the training objects than the threshold; ``{}`` for a model
    without a bank."""
    if ckpt.presence is None:
        return {}
    threshold = ckpt.presence.threshold
    return {"object_found": holds_object(prediction.appearance, threshold), "appearance": prediction.appearance,
            "appearance_threshold": threshold}


def absence_reason(record: dict) -> str:
    """Why a :func:`predict_images` record says "no object": a phrase for the CLI."""
    if record.get("appearance") is None:
        return "the model's features found no object"
    return f"it looks like the training frames {record['appearance']:.2f}, below {record['appearance_threshold']:.2f}"


def _read_test_image(path: Path) -> np.ndarray:
    image = read_rgb(path)
    h, w = image.shape[:2]
    if min(h, w) < 16:
        raise UnsPoseError(f"{path}: image is {h}x{w}; expected at least 16 px per side")
    return image
