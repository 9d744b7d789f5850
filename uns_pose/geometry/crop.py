"""Square crops around an object, with the intrinsics of the crop: what the backbone sees in every
stage (neural meshes, pose training, pose inference)."""

from __future__ import annotations

import cv2
import numpy as np


def mask_box(mask: np.ndarray) -> np.ndarray | None:
    """(4,) float box (x0, y0, x1, y1) in pixels, exclusive ends, of ``mask >= 0.5`` (H, W) in [0, 1];
    None when the mask is empty."""
    ys, xs = np.nonzero(mask >= 0.5)
    if len(xs) == 0:
        return None
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], np.float64)


def crop_around_mask(
    image: np.ndarray, mask: np.ndarray, K: np.ndarray, size: int, margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Square crop centred on the bounding box of ``mask >= 0.5``, side ``margin`` x its larger
    side (the whole image when the mask is empty), resized to ``size`` x ``size`` (zeros outside).

    Args:
        image: (H, W, 3) uint8; mask: (H, W) in [0, 1]; K: (3, 3) pixel intrinsics of the image.
    Returns:
        the (size, size, 3) crop, its (size, size) float32 mask and the (3, 3) intrinsics of the crop.
    """
    box = mask_box(mask)
    if box is None:
        h, w = mask.shape
        cx, cy, side = w / 2, h / 2, max(h, w)
    else:
        x0, y0, x1, y1 = box
        cx, cy, side = (x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0) * margin
    s = size / side
    A = np.array([[s, 0, size / 2 - s * cx], [0, s, size / 2 - s * cy]])
    crop = cv2.warpAffine(image, A, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    crop_mask = cv2.warpAffine(mask.astype(np.float32), A, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return crop, crop_mask, np.vstack([A, [0, 0, 1]]) @ K


def box_mask(box: tuple[float, float, float, float], height: int, width: int) -> np.ndarray:
    """(H, W) float32 mask of a box (x0, y0, x1, y1) in pixels (at least one pixel wide and tall)."""
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    mask = np.zeros((height, width), np.float32)
    mask[max(y0, 0) : max(y1, y0 + 1), max(x0, 0) : max(x1, x0 + 1)] = 1
    return mask
