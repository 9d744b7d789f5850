"""Square crops around an object, with the intrinsics of the crop: what the backbone sees in every
stage (neural meshes, pose training, pose inference).

The crops are resampled here, not by OpenCV: ``cv2.warpAffine`` rounds its coordinates and weights
to fixed-point tables that change between releases (4.x against 5.0: up to 2 grey levels on 1.2 %
of a crop's pixels; 5.1 against 5.0: 1.5e-5 on 1.6 % of a float mask's), and the sample's
near-tied alignment decisions turned with them. Plain float32 bilinear interpolation gives the same
crop under every OpenCV."""

from __future__ import annotations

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
    return resample_uint8(image, s, A[:, 2], size), resample(mask.astype(np.float32), s, A[:, 2], size), np.vstack([A, [0, 0, 1]]) @ K


def _taps(n_out: int, scale: float, shift: float, n_in: int, reflect: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Along one axis, output pixel u reads input x = (u - shift) / scale between its two
    neighbours: their indices (n_out,) each and float32 weights. A neighbour outside the input
    weighs 0, or with ``reflect`` is read mirrored about the edge pixel (OpenCV's BORDER_REFLECT)."""
    x = (np.arange(n_out) - shift) / scale
    low = np.floor(x).astype(np.int64)
    frac = (x - low).astype(np.float32)

    def tap(index: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if reflect:
            index = np.mod(index, 2 * n_in)
            return np.where(index < n_in, index, 2 * n_in - 1 - index), weight
        return np.clip(index, 0, n_in - 1), weight * ((index >= 0) & (index < n_in))

    (i_low, w_low), (i_high, w_high) = tap(low, 1 - frac), tap(low + 1, frac)
    return i_low, i_high, w_low, w_high


def resample(image: np.ndarray, scale: float | tuple[float, float], shift, size: int | tuple[int, int], *,
             reflect: bool = False, fill: float = 0.0) -> np.ndarray:
    """(H', W'[, C]) float32 bilinear resampling of ``image`` (H, W[, C]) under the map input (x, y)
    -> output (sx x + shift[0], sy y + shift[1]) (``scale`` one s or (sx, sy); ``size`` one side or
    (W', H')), pixel centres at integer coordinates (OpenCV's convention); outside the input ``fill``
    (OpenCV's BORDER_CONSTANT) or, with ``reflect``, the input mirrored (BORDER_REFLECT)."""
    sx, sy = (scale, scale) if np.isscalar(scale) else scale
    width, height = (size, size) if np.isscalar(size) else size
    h, w = image.shape[:2]
    y0, y1, wy0, wy1 = _taps(height, sy, float(shift[1]), h, reflect)
    x0, x1, wx0, wx1 = _taps(width, sx, float(shift[0]), w, reflect)
    # Only the window the taps read is converted to float (a crop of a large frame reads a part of it).
    top, left = min(y0.min(), y1.min()), min(x0.min(), x1.min())
    src = image[top : max(y0.max(), y1.max()) + 1, left : max(x0.max(), x1.max()) + 1].astype(np.float32)
    y0, y1, x0, x1 = y0 - top, y1 - top, x0 - left, x1 - left
    if fill:
        src -= np.float32(fill)  # a border of 0 in the shifted values is ``fill`` in the image's
    extra = (None,) * (image.ndim - 2)
    rows = src[y0] * wy0[(slice(None), None, *extra)] + src[y1] * wy1[(slice(None), None, *extra)]
    out = rows[:, x0] * wx0[(None, slice(None), *extra)] + rows[:, x1] * wx1[(None, slice(None), *extra)]
    return out + np.float32(fill) if fill else out


def resample_uint8(image: np.ndarray, scale, shift, size, *, reflect: bool = False) -> np.ndarray:
    """:func:`resample` of a uint8 image, rounded back to uint8."""
    return np.clip(np.rint(resample(image, scale, shift, size, reflect=reflect)), 0, 255).astype(np.uint8)


def box_mask(box: tuple[float, float, float, float], height: int, width: int) -> np.ndarray:
    """(H, W) float32 mask of a box (x0, y0, x1, y1) in pixels (at least one pixel wide and tall)."""
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    mask = np.zeros((height, width), np.float32)
    mask[max(y0, 0) : max(y1, y0 + 1), max(x0, 0) : max(x1, x0 + 1)] = 1
    return mask
