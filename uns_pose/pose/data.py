"""Training samples for the pose model from aligned videos.

Each frame's canonical camera is its video camera composed with the video's canonical transform:
``camera_from_canonical = camera_from_world @ inv(reference_from_source)`` (a similarity; its scale
only rescales depth). Frames are cropped around the object mask like the features of the
alignment stage; the frozen backbone runs once per frame and appearance variant, and the result is
kept so an epoch costs only the head.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from tqdm import tqdm

from uns_pose.data.types import Video
from uns_pose.features.backbone import FeatureExtractor
from uns_pose.geometry.crop import crop_around_mask


@dataclass
class TrainingFrames:
    """Cached training data of N frames and A appearance variants.

    Attributes:
        features: (N, A, D, g, g) float16 frozen-backbone features.
        images: (N, A, S, S, 3) uint8 crops (the trainable stem sees the same variant).
        masks: (N, S, S) uint8 object masks of the crops (0/255).
        camera_from_canonical: (N, 4, 4) similarity; K: (N, 3, 3) intrinsics of the crops (S px).
        sequences: (N,) video of each frame.
    """

    features: np.ndarray
    images: np.ndarray
    masks: np.ndarray
    camera_from_canonical: np.ndarray
    K: np.ndarray
    sequences: list


def appearance_variants(image: np.ndarray, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    """The original, a colour-jittered copy (brightness, contrast, saturation, hue) and a grayscale copy."""
    out = [image]
    if count > 1:
        hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV).astype(np.float32)
        hsv[..., 0] = (hsv[..., 0] + rng.uniform(-8, 8)) % 180
        hsv[..., 1] *= rng.uniform(0.6, 1.4)
        jittered = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
        jittered = (jittered - 128) * rng.uniform(0.7, 1.3) + 128 + rng.uniform(-25, 25)
        out.append(np.clip(jittered, 0, 255).astype(np.uint8))
    if count > 2:
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        out.append(np.repeat(gray[..., None], 3, axis=2))
    return out[:count]


def build_training_frames(videos: list[Video], reference_from_source: dict[str, np.ndarray], extractor: FeatureExtractor,
                          frames_per_video: int = 30, variants: int = 3, seed: int = 0, progress: bool = True) -> TrainingFrames:
    """Crop, augment and run the backbone once for every used frame of every aligned video."""
    rng = np.random.default_rng(seed)
    size = extractor.config.image_size
    feats, images, masks, cams, Ks, seqs = [], [], [], [], [], []
    for video in tqdm(videos, desc="backbone features", unit="video", disable=not progress):
        canonical_from_world = reference_from_source[video.sequence]
        world_from_canonical = np.linalg.inv(canonical_from_world)
        for j in video.evenly_spaced_frames(frames_per_video):
            crop, crop_mask, K = crop_around_mask(video.image(j), video.mask(j), video.frames[j].K, size, extractor.config.crop_margin)
            var = appearance_variants(crop, variants, rng)
            # No mask: a test image has none, so the mask-derived cues of the offline descriptor stay off.
            f = extractor(np.stack(var), None)
            feats.append(f.numpy().astype(np.float16))
            images.append(np.stack(var))
            masks.append((crop_mask >= 0.5).astype(np.uint8) * 255)
            cams.append(video.frames[j].camera_from_world @ world_from_canonical)
            Ks.append(K)
            seqs.append(video.sequence)
    return TrainingFrames(np.stack(feats), np.stack(images), np.stack(masks), np.stack(cams), np.stack(Ks), seqs)


def zoom_matrix(zoom: float, size: float) -> np.ndarray:
    """(3, 3) pixel map of a zoom by ``zoom`` about the centre of a ``size`` x ``size`` image."""
    c = size / 2
    return np.array([[zoom, 0, (1 - zoom) * c], [0, zoom, (1 - zoom) * c], [0, 0, 1.0]])


def warp(tensor: torch.Tensor, zoom: torch.Tensor) -> torch.Tensor:
    """Zoom (B, C, H, W) maps about their centres by (B,) factors (bilinear, zeros outside)."""
    theta = torch.zeros(len(zoom), 2, 3, dtype=tensor.dtype)
    theta[:, 0, 0] = 1 / zoom
    theta[:, 1, 1] = 1 / zoom
    grid = torch.nn.functional.affine_grid(theta, list(tensor.shape), align_corners=False)
    return torch.nn.functional.grid_sample(tensor, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
