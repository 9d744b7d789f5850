"""Offline dense descriptors on the DINOv2 patch grid, for machines without DINOv2 weights.

Per 14x14 patch: CIE-Lab colour (patch and 3x3-patch neighbourhood), a magnitude-weighted
histogram of 8 gradient orientations (patch and neighbourhood, L2-normalised; each pixel's
gradient shared between its two nearest directions, see :func:`orientation_histogram`), and silhouette
context from the mask — normalised height inside the mask's bounding box, distance to the
contour, mask value — cues that stay stable while the camera orbits. Accuracy is well below
DINOv2's; the pipeline says so when it falls back to them.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch
import torch.nn.functional as F

PATCH = 14
DIM = 25


ORIENTATIONS = 8
_CENTRES = [math.pi * (2 * k + 1 - ORIENTATIONS) / ORIENTATIONS for k in range(ORIENTATIONS)]
_DIRECTIONS = [(math.cos(a), math.sin(a)) for a in _CENTRES]
"""The unit directions of the bins' centres, -157.5 + 45 k degrees (k = 0..7), as (cos, sin)."""
_COS_HALF_WIDTH = math.cos(2 * math.pi / ORIENTATIONS)


def orientation_histogram(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """(8, H, W) float32 magnitude-weighted soft orientation histogram of a gradient (H, W) each.

    A pixel's magnitude is shared between the directions within 45 degrees of its gradient, each
    weighted by max(0, cos(angle to it) - cos 45), the weights summing to one: a continuous
    function of the gradient. A hard bin is not: a rendered or man-made image has many gradients
    at exactly 0, 45 or 90 degrees, on the bins' edges, where the last bit of ``arctan2`` (which
    differs between numpy's AVX-512 and AVX2 kernels) decided the bin, and the video's features
    with it. Only products, sums, a square root and a division are used, all exactly rounded by
    IEEE 754 on every SIMD path, so the histogram is bit for bit the same on every CPU.
    """
    gx, gy = gx.astype(np.float32), gy.astype(np.float32)
    magnitude = np.sqrt(gx * gx + gy * gy)
    moving = magnitude > 0
    ux = np.where(moving, gx / np.where(moving, magnitude, 1), 0).astype(np.float32)
    uy = np.where(moving, gy / np.where(moving, magnitude, 1), 0).astype(np.float32)
    weights = np.stack([np.maximum(ux * np.float32(c) + uy * np.float32(s) - np.float32(_COS_HALF_WIDTH), 0) for c, s in _DIRECTIONS])
    total = weights.sum(0)  # >= cos 22.5 - cos 45 > 0 for a moving pixel: one centre lies within 22.5 degrees
    return (weights * np.where(moving, magnitude / np.where(moving, total, 1), 0)).astype(np.float32)


def _pool(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(C, S, S) -> patch means (C, g, g) and their 3x3 neighbourhood means (C, g, g)."""
    patch = F.avg_pool2d(x[None], PATCH)[0]
    return patch, F.avg_pool2d(patch[None], 3, stride=1, padding=1, count_include_pad=False)[0]


def offline_descriptors(image: np.ndarray, mask: np.ndarray | None) -> torch.Tensor:
    """Descriptors (25, S/14, S/14) of one square crop.

    Args:
        image: (S, S, 3) uint8 RGB, S a multiple of 14.
        mask: (S, S) float in [0, 1] or None (then the context cues are zero).
    """
    lab = cv2.cvtColor(image, cv2.COLOR_RGB2LAB).astype(np.float32) / 255.0
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    hist = orientation_histogram(gx, gy)
    colour, colour_nb = _pool(torch.from_numpy(lab).permute(2, 0, 1))
    grad, grad_nb = _pool(torch.from_numpy(hist))
    grad = grad / grad.norm(dim=0, keepdim=True).clamp(min=1e-6)
    grad_nb = grad_nb / grad_nb.norm(dim=0, keepdim=True).clamp(min=1e-6)
    g = image.shape[0] // PATCH
    context = torch.zeros(3, g, g)
    if mask is not None and (mask >= 0.5).any():
        fg = (mask >= 0.5).astype(np.uint8)
        rows = np.flatnonzero(fg.any(1))
        top, bottom = rows[0], rows[-1] + 1
        radius = np.sqrt(fg.sum() / np.pi)
        dist = cv2.distanceTransform(fg, cv2.DIST_L2, 3) / max(radius, 1.0)
        ys = (np.arange(image.shape[0], dtype=np.float32) - top) / max(bottom - top, 1)
        height = np.broadcast_to(ys[:, None], fg.shape).astype(np.float32) * fg
        maps = torch.from_numpy(np.stack([height, dist.astype(np.float32), mask.astype(np.float32)]))
        context = F.avg_pool2d(maps[None], PATCH)[0]
    return torch.cat([colour * 2.0, colour_nb * 2.0, grad, grad_nb, context * 2.0])
