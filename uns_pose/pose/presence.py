"""Is there an object of the category in the image? A label-free check on what the pose model found.

The pose score cannot say: a car model scores a chair nearly as high as a car (its features were
trained to tell a car's parts apart, never a car from a chair). An ImageNet-trained CNN, frozen,
can: its pooled embedding of a crop places crops of one kind of object together. The check keeps
that embedding for evenly spaced frames of every training video (the *bank*) and, for a new crop,
reads the mean cosine similarity of its ``neighbours`` nearest frames of the bank.

Calibration, without labels: each bank frame is scored against the *other* videos' frames (a new
instance of the category, as a test image shows one) and the same frames with their object blurred
away (:func:`uns_pose.pose.augment.object_free`) against the whole bank; the threshold sits where the
two kinds of error sum least (:func:`uns_pose.pose.validate.absence_threshold`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from uns_pose.data.types import Video
from uns_pose.features.imagenet import EfficientNetLite0, fused_for_inference, load_shipped_state_dict, shipped_weights_path
from uns_pose.geometry.crop import box_mask, crop_around_mask, mask_box
from uns_pose.pose.augment import object_free
from uns_pose.pose.config import PresenceConfig
from uns_pose.pose.validate import absence_threshold, separation_auroc


class AppearanceEmbedder:
    """EfficientNet-Lite0 with the ImageNet weights its wheel ships, frozen: (B, S, S, 3) uint8 crops
    -> (B, 1280) unit embeddings (the classifier's input, average-pooled)."""

    def __init__(self, device: torch.device | str = "cpu"):
        self.device = torch.device(device)
        network = EfficientNetLite0()
        network.load_state_dict(load_shipped_state_dict("efficientnet_lite0"), strict=True)
        self.network = fused_for_inference(network).to(self.device)  # frozen: its batch norms folded once

    @staticmethod
    def available() -> bool:
        """Whether the weights' package is installed."""
        return shipped_weights_path("efficientnet_lite0") is not None

    @torch.no_grad()
    def __call__(self, crops: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(np.ascontiguousarray(crops)).to(self.device).permute(0, 3, 1, 2).float() / 255.0
        return F.normalize(self.network.embedding(x), dim=1).cpu().numpy()


@dataclass(frozen=True, kw_only=True)
class AppearanceBank:
    """The training frames' embeddings and where their similarity says "no object".

    Attributes:
        embeddings: (N, D) float32 unit embeddings of the bank's crops.
        sequences: (N,) the video of each.
        threshold: the similarity below which a crop holds no object of the category.
        present, absent: the calibration similarities (another video's frames; frames with the object removed).
        auroc: how well the similarity separates them (1: perfectly).
        config: the :class:`PresenceConfig` it was built with (crop side, neighbours).
    """

    embeddings: np.ndarray
    sequences: tuple[str, ...]
    threshold: float
    present: tuple[float, ...]
    absent: tuple[float, ...]
    auroc: float
    config: PresenceConfig

    def similarity(self, embeddings: np.ndarray) -> np.ndarray:
        """(B,) :func:`nearest_similarity` of ``embeddings`` (B, D) to the bank."""
        return nearest_similarity(embeddings, self.embeddings, self.config.neighbours)

    def to_payload(self) -> dict:
        """Tensors, numbers and strings (a checkpoint's ``presence`` entry)."""
        return {"embeddings": torch.from_numpy(self.embeddings.astype(np.float16)), "sequences": list(self.sequences),
                "threshold": self.threshold, "present": list(self.present), "absent": list(self.absent), "auroc": self.auroc,
                "config": asdict(self.config)}

    @classmethod
    def from_payload(cls, payload: dict) -> AppearanceBank:
        return cls(embeddings=payload["embeddings"].float().numpy(), sequences=tuple(payload["sequences"]),
                   threshold=float(payload["threshold"]), present=tuple(payload["present"]), absent=tuple(payload["absent"]),
                   auroc=float(payload["auroc"]), config=PresenceConfig(**payload["config"]))


def holds_object(appearance: float | None, threshold: float) -> bool:
    """Whether a crop of similarity ``appearance`` (None: nothing was detected) shows the category
    by a bank's ``threshold``."""
    return appearance is not None and appearance >= threshold


def nearest_similarity(queries: np.ndarray, bank: np.ndarray, neighbours: int, exclude: np.ndarray | None = None) -> np.ndarray:
    """(B,) mean cosine similarity of each of ``queries`` (B, D) to its ``neighbours`` nearest rows
    of ``bank`` (N, D), both unit; ``exclude`` (B, N) bool: rows that do not count for that query."""
    sim = queries @ bank.T  # (B, N)
    if exclude is not None:
        sim = np.where(exclude, -np.inf, sim)
    return np.sort(sim, axis=1)[:, -min(neighbours, sim.shape[1]):].mean(axis=1)


def build_appearance_bank(videos: list[Video], embedder: AppearanceEmbedder, config: PresenceConfig, crop_margin: float,
                          progress: bool = True) -> AppearanceBank | None:
    """:class:`AppearanceBank` of ``config.frames_per_video`` evenly spaced frames of each video,
    cropped about the object's mask box with ``crop_margin`` as the pose model's crops are (and the
    same frames with the object, its mask grown by ``config.removal_margin``, blurred away); None
    with fewer than two videos (no other instance to calibrate against)."""
    present_parts, absent_parts, sequences = [], [], []
    for video in tqdm(videos, desc="appearance bank", unit="video", disable=not progress):
        crops, backgrounds = [], []
        for j in video.evenly_spaced_frames(config.frames_per_video):
            mask = video.mask(j)
            if (mask >= 0.5).sum() < 16:
                continue
            image, K = video.image(j), video.frames[j].K
            crops.append(crop_around_mask(image, mask, K, config.image_size, crop_margin)[0])
            free = object_free(image, grown_mask(mask, config.removal_margin))
            backgrounds.append(crop_around_mask(free, mask, K, config.image_size, crop_margin)[0])
        if crops:
            present_parts.append(embedder(np.stack(crops)))
            absent_parts.append(embedder(np.stack(backgrounds)))
            sequences += [video.sequence] * len(crops)
    if len(set(sequences)) < 2:
        return None
    # Rounded as the checkpoint stores them, so that calibration and inference read the same bank.
    embeddings = np.concatenate(present_parts).astype(np.float16).astype(np.float32)
    seq = np.array(sequences)
    present = nearest_similarity(embeddings, embeddings, config.neighbours, exclude=seq[:, None] == seq[None, :])  # other videos
    absent = nearest_similarity(np.concatenate(absent_parts), embeddings, config.neighbours)
    return AppearanceBank(embeddings=embeddings, sequences=tuple(sequences), threshold=absence_threshold(present, absent),
                          present=tuple(map(float, present)), absent=tuple(map(float, absent)),
                          auroc=separation_auroc(list(present), list(absent)), config=config)


def grown_mask(mask: np.ndarray, fraction: float) -> np.ndarray:
    """(H, W) uint8 0/255: ``mask >= 0.5`` (H, W) dilated by a disc of ``fraction`` x its box's larger side."""
    binary = (mask >= 0.5).astype(np.uint8) * 255
    box = mask_box(mask)
    radius = 0 if box is None else int(round(fraction * max(box[2] - box[0], box[3] - box[1])))
    if radius <= 0:
        return binary
    return cv2.dilate(binary, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1)))


class PresenceCheck:
    """An :class:`AppearanceBank` with its embedder: similarity of the crops about found boxes."""

    def __init__(self, bank: AppearanceBank, embedder: AppearanceEmbedder, crop_margin: float):
        self.bank, self.embedder, self.crop_margin = bank, embedder, crop_margin

    def similarity(self, images: list[np.ndarray], Ks: list[np.ndarray], boxes: list[tuple]) -> np.ndarray:
        """(B,) :meth:`AppearanceBank.similarity` of the crop about each box (x0, y0, x1, y1) of
        each image (H, W, 3) uint8 with intrinsics K (3, 3)."""
        size = self.bank.config.image_size
        crops = [crop_around_mask(im, box_mask(box, *im.shape[:2]), K, size, self.crop_margin)[0]
                 for im, K, box in zip(images, Ks, boxes)]
        return self.bank.similarity(self.embedder(np.stack(crops)))
