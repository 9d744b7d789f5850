import cv2
import numpy as np
import pytest

from uns_pose.geometry.crop import crop_around_mask, resample, resample_uint8


def _bilinear_at(image: np.ndarray, x: float, y: float, outside) -> np.ndarray:
    """The textbook bilinear value at (x, y), pixel centres at integers; ``outside(i, j)`` reads a pixel off the image."""
    h, w = image.shape[:2]
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - x0, y - y0

    def px(i, j):
        return image[j, i].astype(np.float64) if 0 <= i < w and 0 <= j < h else outside(i, j)

    return ((1 - fy) * ((1 - fx) * px(x0, y0) + fx * px(x0 + 1, y0))
            + fy * ((1 - fx) * px(x0, y0 + 1) + fx * px(x0 + 1, y0 + 1)))


def test_resample_is_bilinear_interpolation_with_a_constant_border():
    rng = np.random.default_rng(0)
    image = rng.random((9, 13, 3)).astype(np.float32)
    scale, shift = (1.7, 2.3), (-3.25, 1.5)
    out = resample(image, scale, shift, (20, 24), fill=-1.0)
    assert out.shape == (24, 20, 3) and out.dtype == np.float32
    for v in range(24):
        for u in range(20):
            x, y = (u - shift[0]) / scale[0], (v - shift[1]) / scale[1]
            expected = _bilinear_at(image, x, y, lambda i, j: np.full(3, -1.0))
            np.testing.assert_allclose(out[v, u], expected, atol=1e-5)


def test_resample_reflects_about_the_edge_pixel():
    image = np.arange(5, dtype=np.float32)[None].repeat(3, 0)  # columns 0 1 2 3 4
    out = resample(image, 1.0, (3.0, 0.0), (11, 3), reflect=True)  # output u reads input x = u - 3
    # OpenCV's BORDER_REFLECT: ... 2 1 0 | 0 1 2 3 4 | 4 3 ...
    np.testing.assert_array_equal(out[0], [2, 1, 0, 0, 1, 2, 3, 4, 4, 3, 2])


@pytest.mark.parametrize("scale, shift", [(1.7, (-30.3, 12.8)), (0.6, (40.1, -5.5)), (2.0, (-100.0, -80.0))])
def test_crops_match_opencv_within_its_fixed_point_rounding(scale, shift):
    """The same crops as cv2.warpAffine's INTER_LINEAR up to its 1/32-pixel coordinate tables: at
    most one grey level on a few pixels (the reason the crops are resampled here: those tables
    change between OpenCV releases, and with them the sample's near-tied alignment decisions)."""
    rng = np.random.default_rng(1)
    image = (rng.random((192, 256, 3)) * 255).astype(np.uint8)
    A = np.array([[scale, 0, shift[0]], [0, scale, shift[1]]])
    for reflect, border in ((False, cv2.BORDER_CONSTANT), (True, cv2.BORDER_REFLECT)):
        theirs = cv2.warpAffine(image, A, (200, 200), flags=cv2.INTER_LINEAR, borderMode=border).astype(int)
        difference = np.abs(theirs - resample_uint8(image, scale, shift, 200, reflect=reflect))
        assert difference.max() <= 1 and (difference > 0).mean() < 0.05
    mask = rng.random((192, 256)).astype(np.float32)
    theirs = cv2.warpAffine(mask, A, (200, 200), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    np.testing.assert_allclose(resample(mask, scale, shift, 200), theirs, atol=1e-4)


def test_a_crop_keeps_its_intrinsics_exact():
    """A point projected with the image's K lands, in the crop, where the crop's K projects it."""
    image = np.zeros((120, 160, 3), np.uint8)
    mask = np.zeros((120, 160), np.float32)
    mask[40:80, 60:110] = 1
    image[57:60, 83:86] = 255  # a bright 3 x 3 spot centred on pixel (84, 58)
    K = np.array([[150.0, 0, 80], [0, 150, 60], [0, 0, 1]])
    point = np.linalg.solve(K, [84.0, 58.0, 1.0]) * 2.0
    crop, crop_mask, K_crop = crop_around_mask(image, mask, K, 96, 1.2)
    u, v, w = K_crop @ point
    ys, xs = np.nonzero(crop[..., 0] > 128)
    assert abs(xs.mean() - u / w) < 0.6 and abs(ys.mean() - v / w) < 0.6
    assert crop.dtype == np.uint8 and crop_mask.dtype == np.float32 and crop_mask.max() == pytest.approx(1.0)
