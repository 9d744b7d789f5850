"""Training loop of the neural-mesh pose model (core: no files, no rerun; logging via a callback)."""

from __future__ import annotations

import json
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator, Protocol, TypeVar

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from uns_pose.devices import keep_freed_memory
from uns_pose.features.neural_mesh import sample_grid, visible_vertices
from uns_pose.geometry.rasterizer import rasterize
from uns_pose.geometry.transforms import grid_intrinsics, to_screen
from uns_pose.pose.config import PoseTrainConfig
from uns_pose.pose.data import TrainingFrames, warp, zoom_matrix
from uns_pose.pose.model import NeuralMeshPoseModel, vmf_loss
from uns_pose.pose.network import AZIMUTH_BINS, ELEVATION_BINS, output_grid, split_viewpoint
from uns_pose.pose.template import Template


class TrainLogger(Protocol):
    """What the loop reports; the CLI implements it with rerun (core code never imports rerun)."""

    def scalar(self, name: str, step: int, value: float) -> None: ...

    def sample(self, step: int, image: np.ndarray, uv: np.ndarray, vertex_ids: np.ndarray) -> None: ...

    def template(self, step: int, vertices: np.ndarray, faces: np.ndarray, vertex_features: np.ndarray) -> None: ...

    def progress(self, done: int, total: int, epoch: int, epochs: int) -> None:
        """After each batch: ``done`` of ``total`` batches, in epoch ``epoch`` (1-based) of ``epochs``."""


class NullLogger:
    def scalar(self, name, step, value):
        pass

    def sample(self, step, image, uv, vertex_ids):
        pass

    def template(self, step, vertices, faces, vertex_features):
        pass

    def progress(self, done, total, epoch, epochs):
        pass


class TeeLogger:
    """Every call forwarded to each of ``loggers`` (e.g. a recording and a progress bar)."""

    def __init__(self, *loggers: TrainLogger):
        self.loggers = loggers

    def scalar(self, name, step, value):
        for logger in self.loggers:
            logger.scalar(name, step, value)

    def sample(self, step, image, uv, vertex_ids):
        for logger in self.loggers:
            logger.sample(step, image, uv, vertex_ids)

    def template(self, step, vertices, faces, vertex_features):
        for logger in self.loggers:
            logger.template(step, vertices, faces, vertex_features)

    def progress(self, done, total, epoch, epochs):
        for logger in self.loggers:
            logger.progress(done, total, epoch, epochs)


@dataclass
class Batch:
    features: torch.Tensor | None  # (B, D, g, g); None for the learned network
    images: torch.Tensor  # (B, 3, S, S) in [0, 1]
    masks: torch.Tensor  # (B, 1, S, S) in [0, 1]; (B, S, S) from augmented_batch
    camera_from_canonical: torch.Tensor  # (B, 4, 4)
    K: torch.Tensor  # (B, 3, 3) at S px, zoom included

    def to(self, device: torch.device) -> "Batch":
        """The batch on ``device`` (built on the CPU from the frames; one copy per batch)."""
        return Batch(*(None if x is None else x.to(device, non_blocking=True)
                       for x in (self.features, self.images, self.masks, self.camera_from_canonical, self.K)))


def make_batch(frames: TrainingFrames, index: np.ndarray, rng: np.random.Generator, config: PoseTrainConfig) -> Batch:
    size = frames.images.shape[2]
    variant = rng.integers(0, frames.features.shape[1], len(index))
    zoom = rng.uniform(*config.zoom, len(index))
    z = torch.tensor(zoom, dtype=torch.float32)
    feats = warp(torch.from_numpy(frames.features[index, variant].astype(np.float32)), z)
    images = warp(torch.from_numpy(frames.images[index, variant]).permute(0, 3, 1, 2).float() / 255.0, z)
    masks = warp(torch.from_numpy(frames.masks[index]).float()[:, None] / 255.0, z)
    K = np.stack([zoom_matrix(zz, size) @ k for zz, k in zip(zoom, frames.K[index])])
    return Batch(feats, images, masks, torch.tensor(frames.camera_from_canonical[index], dtype=torch.float32),
                 torch.tensor(K, dtype=torch.float32))


def correspondences(template_vertices: torch.Tensor, faces: torch.Tensor, camera_from_canonical: torch.Tensor, K: torch.Tensor,
                    image_size: int, grid: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Visible template vertices and their (continuous) coordinates on the output grid.

    template_vertices (V, 3) canonical; camera_from_canonical (4, 4); K (3, 3) at ``image_size`` px."""
    cam = template_vertices @ camera_from_canonical[:3, :3].T + camera_from_canonical[:3, 3]
    return visible_vertices(cam, faces, grid_intrinsics(K, image_size, grid), grid)


def train_pose_model(frames: TrainingFrames, template: Template, backbone_dim: int, use_stem: bool,
                     config: PoseTrainConfig = PoseTrainConfig(), *, logger: TrainLogger | None = None,
                     on_epoch: Callable[[int, NeuralMeshPoseModel], dict] | None = None, progress: bool = True,
                     resume: dict | None = None, save_state: Callable[[dict], None] | None = None,
                     device: torch.device | str = "cpu") -> NeuralMeshPoseModel:
    """Train the head, vertex and background features with the vMF loss, on ``device``.

    ``save_state`` gets a :func:`training_state` after every epoch; pass the last one back as
    ``resume`` to go on from there (the result equals an uninterrupted run's)."""
    logger = logger or NullLogger()
    keep_freed_memory(device)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = NeuralMeshPoseModel(backbone_dim, len(template.vertices), use_stem=use_stem).to(device)
    head = config.frozen
    optimizer = torch.optim.Adam(model.parameters(), lr=head.lr, weight_decay=head.weight_decay)
    verts, faces, neighbours, queue = _template_tensors(template, config, model, device)
    size = frames.images.shape[2]
    n = len(frames.K)
    per_epoch = -(-n // head.batch_size)
    first, step, queue = restore_training(resume, model, optimizer, rng, queue)
    logger.template(step, template.vertices, template.faces, model.normalized_memory()[0].detach().cpu().numpy())
    for epoch in range(first, head.epochs):
        model.train()
        bar = _epoch_batches(rng, n, head.batch_size, epoch, head.epochs, progress)
        for i, index in enumerate(bar):
            batch = make_batch(frames, index, rng, config).to(verts.device)
            out = model(batch.features, batch.images if use_stem else None)  # (B, C, G, G)
            terms = pixel_targets(out, batch.camera_from_canonical, batch.K, batch.masks[:, 0], verts, faces, size,
                                  config.background_pixels, on_object_only=False)
            if step % 25 == 0:
                _log_sample(logger, model, step, batch.images[0], terms, size, out)
            queue, stepped = _contrastive_step(model, optimizer, terms, neighbours, queue, config, logger, step, bar)
            step += stepped
            logger.progress(epoch * per_epoch + i + 1, per_epoch * head.epochs, epoch + 1, head.epochs)
        _end_epoch(model, template, logger, step, epoch, on_epoch)
        if save_state is not None:
            save_state(training_state(epoch + 1, step, model, optimizer, rng, queue))
    return model.eval()


def training_state(epoch: int, step: int, model: NeuralMeshPoseModel, optimizer, rng: np.random.Generator, queue: torch.Tensor) -> dict:
    """Everything a run needs to go on after ``epoch`` epochs as if it had never stopped: weights
    and memories, optimiser moments, both random generators, the clutter queue, the counters
    (tensors on the CPU, numbers and strings only, for ``weights_only`` loading on any machine)."""
    return to_cpu({"epoch": epoch, "step": step, "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                   "numpy_rng": json.dumps(rng.bit_generator.state), "torch_rng": torch.get_rng_state(), "queue": queue.clone()})


def to_cpu(value):
    """``value`` with every tensor in it (nested dicts, lists, tuples) copied to the CPU."""
    if isinstance(value, torch.Tensor):
        return value.detach().cpu()
    if isinstance(value, dict):
        return {k: to_cpu(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(to_cpu(v) for v in value)
    return value


def _template_tensors(template: Template, config: PoseTrainConfig, model: NeuralMeshPoseModel, device) -> tuple:
    """(vertices (V, 3), faces (F, 3), neighbour mask (V, V), an empty clutter queue (0, C)) on ``device``."""
    verts = torch.tensor(template.vertices, dtype=torch.float32, device=device)
    faces = torch.tensor(template.faces, dtype=torch.long, device=device)
    neighbours = torch.from_numpy(template.neighbour_mask(config.neighbour_radius)).to(device)
    return verts, faces, neighbours, torch.zeros(0, model.head.out_dim, device=device)


def restore_training(state: dict | None, model: NeuralMeshPoseModel, optimizer, rng: np.random.Generator,
                     queue: torch.Tensor) -> tuple[int, int, torch.Tensor]:
    """Load a :func:`training_state` into the run's objects; returns (first epoch, optimiser steps,
    queue), or the start (0, 0, ``queue``) when ``state`` is None."""
    if state is None:
        return 0, 0, queue
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    rng.bit_generator.state = json.loads(state["numpy_rng"])
    torch.set_rng_state(state["torch_rng"])
    return int(state["epoch"]), int(state["step"]), state["queue"].to(queue.device)


def _epoch_batches(rng: np.random.Generator, n: int, batch_size: int, epoch: int, epochs: int, progress: bool):
    """One epoch's batches of frame indices, a fresh random order of ``range(n)``, behind a progress bar."""
    order = rng.permutation(n)
    batches = [order[i : i + batch_size] for i in range(0, n, batch_size)]
    return tqdm(batches, desc=f"epoch {epoch + 1}/{epochs}", unit="batch", disable=not progress, leave=False)


def azimuth_targets(azimuths: torch.Tensor, bins: int, spread_deg: float) -> torch.Tensor:
    """(B, bins) soft targets: a von Mises over the bin centres 2 pi i / bins around ``azimuths``
    (B,) radians, with kappa = 1 / spread^2."""
    centres = torch.arange(bins, dtype=azimuths.dtype, device=azimuths.device) * (2 * math.pi / bins)
    kappa = 1.0 / math.radians(spread_deg) ** 2
    return torch.softmax(kappa * torch.cos(azimuths[:, None] - centres), 1)


def elevation_targets(elevations: torch.Tensor, bins: int, spread_deg: float) -> torch.Tensor:
    """(B, bins) soft targets: a Gaussian of width ``spread_deg`` over the bin centres
    -pi/2 + pi i / (bins - 1) around ``elevations`` (B,) radians."""
    centres = torch.linspace(-math.pi / 2, math.pi / 2, bins, dtype=elevations.dtype, device=elevations.device)
    return torch.softmax(-0.5 * ((elevations[:, None] - centres) / math.radians(spread_deg)) ** 2, 1)


def viewpoint_targets(template: Template, camera_from_canonical: torch.Tensor, spread_deg: float) -> torch.Tensor:
    """(B, AZIMUTH_BINS + ELEVATION_BINS) soft targets of the viewpoint head for cameras (B, 4, 4)."""
    azimuths, elevations = (torch.tensor(a, dtype=torch.float32, device=camera_from_canonical.device)
                            for a in template.camera_viewpoints(camera_from_canonical.double().cpu().numpy()))
    return torch.cat([azimuth_targets(azimuths, AZIMUTH_BINS, spread_deg), elevation_targets(elevations, ELEVATION_BINS, spread_deg)], 1)


def viewpoint_loss(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of (B, bins) logits against (B, bins) soft targets, one softmax over the azimuth
    columns and one over the elevation columns (:func:`split_viewpoint`; an absent part adds 0)."""
    return sum(-(t * F.log_softmax(z, 1)).sum(1).mean() for z, t in zip(split_viewpoint(logits), split_viewpoint(targets)))


def _contrastive_step(model: NeuralMeshPoseModel, optimizer, terms, neighbours: torch.Tensor, queue: torch.Tensor,
                      config: PoseTrainConfig, logger: TrainLogger, step: int, bar,
                      extra: torch.Tensor | None = None) -> tuple[torch.Tensor, bool]:
    """One optimiser step on the vMF loss over a batch's :func:`pixel_targets`, the memories' momentum
    update and the clutter queue. Returns the queue (newest first) and whether a step was taken (no
    step when no vertex is visible in the batch)."""
    pix, targets, bg_pixels = torch.cat(terms[0]), torch.cat(terms[1]), torch.cat(terms[3])
    if not targets.numel():
        return queue, False
    vertex_f, background_f = model.normalized_memory()
    loss = vmf_loss(pix, targets, vertex_f, background_f, neighbours, config.temperature, queue, bg_pixels)
    if extra is not None:
        logger.scalar("train/viewpoint_loss", step, float(extra.detach()))
        loss = loss + extra
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    model.update_memory(pix, targets, bg_pixels)
    queue = torch.cat([bg_pixels.detach(), queue])[: config.background_queue]
    value = float(loss.detach())
    logger.scalar("train/loss", step, value)
    logger.scalar("train/lr", step, optimizer.param_groups[0]["lr"])
    bar.set_postfix(loss=f"{value:.3f}")
    return queue, True


def _end_epoch(model: NeuralMeshPoseModel, template: Template, logger: TrainLogger, step: int, epoch: int, on_epoch) -> None:
    """The template coloured by its features, then the caller's per-epoch metrics, logged."""
    model.eval()
    logger.template(step, template.vertices, template.faces, model.normalized_memory()[0].detach().cpu().numpy())
    if on_epoch is not None:
        for name, value in (on_epoch(epoch, model) or {}).items():
            logger.scalar(f"eval/{name}", epoch, value)


def _log_sample(logger: TrainLogger, model: NeuralMeshPoseModel, step: int, image: torch.Tensor, terms, size: int,
                out: torch.Tensor) -> None:
    """The batch's first image (3, S, S) in [0, 1] with its target vertices, coloured by the vertex
    each one's feature matches best (the rerun sample view); ``terms`` as :func:`pixel_targets` returns them."""
    pix, _, coords, _ = terms
    with torch.no_grad():
        predicted = (pix[0] @ model.normalized_memory()[0].T).argmax(1)
    pixels = (image.permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8)
    logger.sample(step, pixels, (coords[0] * size / out.shape[-1]).detach().cpu().numpy(), predicted.cpu().numpy())


def dense_targets(feature_map: torch.Tensor, cam_vertices: torch.Tensor, faces: torch.Tensor, K_grid: torch.Tensor,
                  keep: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every grid cell the template covers as a target: the vertex of the visible face nearest the
    cell centre (its largest barycentric weight).

    feature_map (C, G, G); cam_vertices (V, 3) camera coordinates; K_grid (3, 3) at the grid;
    keep (G, G) bool cells allowed (e.g. the unoccluded object) or None.
    Returns (P, C) features, (P,) vertex ids, (P, 2) cell-centre grid coordinates."""
    grid = feature_map.shape[-1]
    frags = rasterize(to_screen(cam_vertices, K_grid), faces, (grid, grid))
    on = frags.mask if keep is None else frags.mask & keep
    cells = torch.nonzero(on.reshape(-1)).squeeze(1)
    corner = frags.bary.detach().reshape(-1, 3)[cells].argmax(1)
    ids = faces[frags.face_index.reshape(-1)[cells], corner]
    uv = torch.stack([cells % grid, cells // grid], 1).to(feature_map.dtype) + 0.5
    return feature_map.reshape(feature_map.shape[0], -1)[:, cells].T, ids, uv


def pixel_targets(out: torch.Tensor, camera_from_canonical: torch.Tensor, K: torch.Tensor, masks: torch.Tensor, verts: torch.Tensor,
                  faces: torch.Tensor, image_size: int, background_pixels: int, *, on_object_only: bool,
                  dense: bool = False, visible: list | None = None) -> tuple[list, list, list, list]:
    """What the contrastive loss compares, per image of a batch.

    Args:
        out: (B, C, G, G) unit features; camera_from_canonical: (B, 4, 4); K: (B, 3, 3) at ``image_size`` px.
        masks: (B, S, S) in [0, 1], the object; clutter features are drawn only well outside it.
        on_object_only: a visible template vertex is a target only where its projection lands on the
            mask (for augmented images, whose masks leave out occluders); else every visible vertex is.
        visible: the batch's :func:`batch_correspondences` when they were computed ahead (else here).
    Returns:
        lists of length B of (P_b, C) pixel features, (P_b,) their vertex ids, (P_b, 2) their grid
        coordinates and (Pb_b, C) clutter features (empty where an image has none).
    """
    grid = out.shape[-1]
    pooled = F.adaptive_avg_pool2d(masks[:, None], grid)[:, 0]  # (B, G, G)
    # unbind, not out[b]: the backward of each out[b] writes a zero (B, C, G, G) tensor and adds it
    # up (13 ms of the mug's 0.4 s step, 2-core CPU); unbind's stacks the B slices once, same sums.
    maps = out.unbind(0)
    pix, targets, coords, clutter = [], [], [], []
    for b in range(len(out)):
        if dense:
            cam = verts @ camera_from_canonical[b, :3, :3].T + camera_from_canonical[b, :3, 3]
            f, ids, uv = dense_targets(maps[b], cam, faces, grid_intrinsics(K[b], image_size, grid),
                                       pooled[b] >= 0.5 if on_object_only else None)
            pix.append(f)
            targets.append(ids)
            coords.append(uv)
        else:
            seen, uv = (correspondences(verts, faces, camera_from_canonical[b], K[b], image_size, grid) if visible is None
                        else (x.to(out.device) for x in visible[b]))
            ids = torch.nonzero(seen).squeeze(1)
            if on_object_only and ids.numel():
                cells = uv[ids].long().clamp(0, grid - 1)
                ids = ids[pooled[b, cells[:, 1], cells[:, 0]] >= 0.5]
            pix.append(sample_grid(maps[b], uv[ids]))
            targets.append(ids)
            coords.append(uv[ids])
        free = torch.nonzero(pooled[b].reshape(-1) < 0.05).squeeze(1)
        # drawn by the CPU generator whatever the device: the same clutter pixels on every machine
        pick = free[torch.randperm(free.numel())[:background_pixels].to(free.device)] if free.numel() else free
        clutter.append(maps[b].reshape(out.shape[1], -1)[:, pick].T)
    return pix, targets, coords, clutter


def augmented_batch(frames, index: np.ndarray, rng: np.random.Generator, augment_config, size: int) -> Batch:
    """Frames ``index`` of :class:`uns_pose.pose.augment.ContextFrames` as freshly augmented training
    images of ``size`` px (``masks`` (B, S, S): the unoccluded object; no backbone features)."""
    from uns_pose.pose.augment import augment

    samples = [augment(frames, int(i), size, rng, augment_config) for i in index]
    images = torch.from_numpy(np.stack([s.image for s in samples])).permute(0, 3, 1, 2).float() / 255.0
    return Batch(None, images, torch.from_numpy(np.stack([s.visible for s in samples])),
                 torch.tensor(np.stack([s.camera_from_canonical for s in samples]), dtype=torch.float32),
                 torch.tensor(np.stack([s.K for s in samples]), dtype=torch.float32))


def batch_correspondences(batch: Batch, verts: torch.Tensor, faces: torch.Tensor, image_size: int, grid: int) -> list:
    """Per image of ``batch`` (on the CPU), :func:`correspondences`' (V,) visible and (V, 2) grid
    coordinates: they depend on the camera only, so they can be computed ahead of the network."""
    return [correspondences(verts, faces, cam, K, image_size, grid) for cam, K in zip(batch.camera_from_canonical, batch.K)]


Item = TypeVar("Item")
Made = TypeVar("Made")


def made_ahead(items: Iterable[Item], make: Callable[[Item], Made]) -> Iterator[Made]:
    """``make(item)`` for each of ``items`` in order, the next one made in a worker thread while the
    caller uses the current one: the augmentation (numpy and OpenCV, mostly outside the GIL) then
    overlaps the network's step on an accelerator. One worker, so ``make``'s random draws keep
    their order and the batches equal those made in line."""
    with ThreadPoolExecutor(1, thread_name_prefix="augment") as pool:
        pending = None
        for item in items:
            future = pool.submit(make, item)
            if pending is not None:
                yield pending.result()
            pending = future
        if pending is not None:
            yield pending.result()


def set_lr(optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr


def cosine_schedule(step: int, total: int, warmup: int, floor: float = 0.05) -> float:
    """Learning-rate factor: linear warm-up over ``warmup`` steps, then cosine decay to ``floor``."""
    if step < warmup:
        return (step + 1) / warmup
    t = (step - warmup) / max(total - warmup, 1)
    return float(floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(t, 1.0))))


def train_learned_model(frames, template: Template, config: PoseTrainConfig = PoseTrainConfig(), *, logger: TrainLogger | None = None,
                        on_epoch: Callable[[int, NeuralMeshPoseModel], dict] | None = None, progress: bool = True,
                        resume: dict | None = None, save_state: Callable[[dict], None] | None = None,
                        device: torch.device | str = "cpu") -> NeuralMeshPoseModel:
    """Train the dense feature network end to end, with the vertex and background memories, on
    augmented context frames (:class:`uns_pose.pose.augment.ContextFrames`), on ``device``;
    ``resume`` and ``save_state`` as in :func:`train_pose_model`."""
    learned = config.learned
    logger = logger or NullLogger()
    keep_freed_memory(device)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    # Channels-last convolutions: a training step 3-5 % faster at batch 16 on a 2-core CPU (with the one-product loss).
    model = NeuralMeshPoseModel(0, len(template.vertices), use_stem=False, learned=True, encoder=learned.encoder)
    model = model.to(device, memory_format=torch.channels_last)
    model.viewpoint_trained.fill_(learned.viewpoint_loss_weight > 0)
    if learned.encoder != "scratch":
        model.head.encoder.freeze(learned.frozen_blocks)
    trainable = [p for p in model.head.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=learned.lr, weight_decay=learned.weight_decay)
    verts, faces, neighbours, queue = _template_tensors(template, config, model, device)
    size, n = config.crop_size("learned"), len(frames)
    epochs, per_epoch = learned.epochs_for(n), learned.batches_per_epoch(n)
    total, warmup = per_epoch * epochs, max(1, int(per_epoch * learned.warmup_epochs))
    first, step, queue = restore_training(resume, model, optimizer, rng, queue)
    cpu_verts, cpu_faces, grid = verts.cpu(), faces.cpu(), output_grid(size)

    def make(index: np.ndarray) -> tuple[Batch, list | None]:
        """The augmented batch and, unless the targets are dense, its correspondences (both off the main thread)."""
        batch = augmented_batch(frames, index, rng, learned.augment, size)
        return batch, None if learned.dense_targets else batch_correspondences(batch, cpu_verts, cpu_faces, size, grid)

    logger.template(step, template.vertices, template.faces, model.normalized_memory()[0].detach().cpu().numpy())
    for epoch in range(first, epochs):
        model.train()
        bar = _epoch_batches(rng, n, learned.batch_size, epoch, epochs, progress)
        # On the CPU a worker thread would take a core from the network's threads (OpenMP's
        # threads then wait on each other: a step 0.94 s against 0.65 s in line, 2-core CPU).
        batches = map(make, bar) if verts.device.type == "cpu" else made_ahead(bar, make)
        for i, (batch, visible) in enumerate(batches):
            batch = batch.to(verts.device)
            set_lr(optimizer, learned.lr * cosine_schedule(step, total, warmup))
            out, logits = model.features_and_viewpoint(batch.images.contiguous(memory_format=torch.channels_last))
            terms = pixel_targets(out, batch.camera_from_canonical, batch.K, batch.masks, verts, faces, size, config.background_pixels,
                                  on_object_only=True, dense=learned.dense_targets, visible=visible)
            if step % 25 == 0:
                _log_sample(logger, model, step, batch.images[0], terms, size, out)
            extra = None
            if learned.viewpoint_loss_weight > 0:
                extra = learned.viewpoint_loss_weight * viewpoint_loss(
                    logits, viewpoint_targets(template, batch.camera_from_canonical, learned.viewpoint_spread_deg))
            queue, stepped = _contrastive_step(model, optimizer, terms, neighbours, queue, config, logger, step, bar, extra)
            step += stepped
            logger.progress(epoch * per_epoch + i + 1, total, epoch + 1, epochs)
        _end_epoch(model, template, logger, step, epoch, on_epoch)
        if save_state is not None:
            save_state(training_state(epoch + 1, step, model, optimizer, rng, queue))
    return model.eval()
