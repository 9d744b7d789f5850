"""Pose training started by the inspector: it runs on its own thread while the page is already
served, reports its progress (epoch, loss, held-out error) to whoever listens, and hands over a
:class:`viewer.pose_state.PoseState` when the model is saved. The training itself is
:func:`uns_pose.pose.stage.run_train` (the same code, cache and recording as ``train``)."""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from uns_pose.align.stage import AlignStageResult
from uns_pose.data.images import read_rgb
from uns_pose.errors import UnsPoseError
from uns_pose.pose.overlay import draw_pose
from uns_pose.pose.stage import TrainStageConfig, make_estimator, run_train
from uns_pose.pose.train import TeeLogger
from uns_pose.progress import format_seconds
from viewer.background import BackgroundJob
from viewer.pose_state import PREDICTED_COLOR, PoseState, image_files, load_pose_state

STRIP_HEIGHT = 128
"""Pixel height of the training panel's image strips."""


@dataclass(frozen=True)
class TrainingProgress:
    """What the page shows while the model trains."""

    fraction: float = 0.0
    """Batches done / all batches, in [0, 1]."""
    epoch: int = 0
    epochs: int = 0
    loss: float | None = None
    heldout_median_deg: float | None = None
    """Median error on the held-out video against its alignment cameras (label-free), when checked."""
    elapsed_s: float = 0.0
    heldout: tuple[int, str, np.ndarray] | None = None
    """(epoch, caption, (H, W, 3) uint8 strip) of the latest held-out check: a few of the held-out
    video's frames with the model's current pose drawn on them."""

    def describe(self) -> str:
        """One markdown line."""
        if self.epochs == 0:
            return "preparing the training frames…"
        text = f"epoch {self.epoch}/{self.epochs}"
        if self.loss is not None:
            text += f", loss {self.loss:.3f}"
        if self.heldout_median_deg is not None:
            text += f", held-out video median error {self.heldout_median_deg:.0f}° (against its alignment)"
        text += f", {format_seconds(self.elapsed_s)} so far"
        left = self.remaining_s()
        return text + ("" if left is None else f", about {format_seconds(left)} to go")

    def remaining_s(self) -> float | None:
        """Seconds left at the pace so far (None before 2 % of the batches: too early to say)."""
        if self.fraction < 0.02:
            return None
        return self.elapsed_s * (1.0 - self.fraction) / self.fraction


def image_strip(images: list[np.ndarray], height: int = STRIP_HEIGHT) -> np.ndarray:
    """(height, W, 3) uint8: ``images`` (each (H, W, 3) uint8) scaled to ``height`` and side by side, 4 px apart."""
    parts = []
    for image in images:
        scaled = cv2.resize(image, (max(1, round(image.shape[1] * height / image.shape[0])), height), interpolation=cv2.INTER_AREA)
        parts += [scaled, np.full((height, 4, 3), 255, np.uint8)]
    return np.concatenate(parts[:-1], 1) if parts else np.full((height, 1, 3), 255, np.uint8)


def heldout_strip(frames, check, template, count: int = 4) -> tuple[str, np.ndarray]:
    """(caption, strip) of the first ``count`` frames of a held-out check
    (:class:`uns_pose.pose.validate.HeldOutCheck`) with the predicted outline and axes."""
    shown = range(min(count, len(check.index)))
    drawn = [draw_pose(frames.images[check.index[j]], check.predictions[j].camera_from_object, frames.K[check.index[j]], template,
                       PREDICTED_COLOR) for j in shown]
    errors = ", ".join(f"{check.errors[j]:.0f}°" for j in shown)
    return f"errors {errors} against the alignment's cameras (green: the model's pose now)", image_strip(drawn)


def upcoming_images(images_dir: Path | None, count: int = 4) -> np.ndarray | None:
    """A strip of the first ``count`` test images the model will be run on, None when there are none."""
    images = []
    for path in image_files(images_dir)[:count]:
        try:
            images.append(read_rgb(path))
        except UnsPoseError:
            continue  # the pose view reports it when the model is ready
    return image_strip(images) if images else None


class _ProgressLogger:
    """The training loop's logger that turns its calls into :class:`TrainingProgress` updates."""

    def __init__(self, publish: Callable[[TrainingProgress], None]):
        self.publish, self.state, self.t0 = publish, TrainingProgress(), time.perf_counter()

    def _update(self, **changes) -> None:
        self.state = replace(self.state, elapsed_s=time.perf_counter() - self.t0, **changes)
        self.publish(self.state)

    def heldout(self, epoch: int, frames, check, template) -> None:
        """``run_train``'s ``on_heldout``: the check's frames with their poses, for the page."""
        caption, strip = heldout_strip(frames, check, template)
        sequence = frames.sequences[check.index[0]] if len(check.index) else ""
        self._update(heldout=(epoch, f"held-out video {sequence} after epoch {epoch}: {caption}", strip))

    def scalar(self, name, step, value):
        if name == "train/loss":
            self.state = replace(self.state, loss=float(value))  # shown with the next progress call
        elif name == "eval/heldout_median_deg":
            self._update(heldout_median_deg=float(value))

    def sample(self, step, image, uv, vertex_ids):
        pass

    def template(self, step, vertices, faces, vertex_features):
        pass

    def progress(self, done, total, epoch, epochs):
        self._update(fraction=done / max(total, 1), epoch=epoch, epochs=epochs)


class BackgroundTraining(BackgroundJob):
    """Train the pose model of ``config.category`` on a daemon thread (``start()``); listeners get
    every progress update, then exactly one of the finished :class:`PoseState` or an error line."""

    thread_name = "pose-training"
    stopped = "pose training stopped"

    def __init__(self, config: TrainStageConfig, aligned: AlignStageResult, images: Path | None, labels: Path | None,
                 sequence_labels: dict):
        super().__init__()
        self.config, self.aligned = config, aligned
        self.images, self.labels, self.sequence_labels = images, labels, sequence_labels
        self.progress = TrainingProgress()
        self.result: PoseState | None = None

    def _publish(self, progress: TrainingProgress) -> None:
        self.progress = progress
        super()._publish(progress)

    def _run(self) -> None:
        from uns_pose.pose.recording import RerunTrainLogger

        t0 = time.perf_counter()
        recording = RerunTrainLogger(self.config.rerun_out or self.config.layout.train_recording)
        page = _ProgressLogger(self._publish)
        try:
            ckpt, path, _ = run_train(self.config, aligned=self.aligned, logger=TeeLogger(recording, page), on_heldout=page.heldout,
                                      progress=False)
            self.result = load_pose_state(ckpt, make_estimator(ckpt, self.config.features), self.images, self.labels,
                                          self.sequence_labels)
            print(f"trained the {self.config.category} pose model in {time.perf_counter() - t0:.0f} s -> {path}", flush=True)
        except UnsPoseError as exc:
            self.error = f"error: {exc}"
        except Exception as exc:  # the page must learn that training died, not wait for ever
            traceback.print_exc()
            self.error = f"pose training failed ({type(exc).__name__}): {exc}"
        finally:
            recording.close()
        self._finish()
