import cv2
import numpy as np
import pytest
import torch

from uns_pose.geometry.cameras import project_points
from uns_pose.geometry.crop import mask_box
from uns_pose.geometry.transforms import look_at
from uns_pose.pose.augment import AugmentConfig, ContextFrames, augment, object_free, random_texture
from uns_pose.pose.network import DenseFeatureNet, output_grid


def _frames(n: int = 6, size: int = 96) -> ContextFrames:
    """Context crops of a bright disc on a textured background, two videos, with consistent cameras."""
    rng = np.random.default_rng(0)
    images, masks = [], []
    yy, xx = np.mgrid[:size, :size]
    for i in range(n):
        image = random_texture(size, rng)
        mask = ((xx - 48) ** 2 + (yy - 44) ** 2 < 20**2).astype(np.uint8) * 255
        image[mask > 0] = (250, 30, 30)
        images.append(image)
        masks.append(mask)
    K = np.array([[100.0, 0, 48], [0, 100.0, 48], [0, 0, 1]])
    cams = [look_at(np.array([4 * np.cos(a), 4 * np.sin(a), 1.0]), np.zeros(3)) for a in np.linspace(0, 3, n)]
    return ContextFrames(np.stack(images), np.stack(masks), np.stack([K] * n), np.stack(cams),
                         np.stack([mask_box(m / 255) for m in masks]), ["a"] * (n // 2) + ["b"] * (n - n // 2))


def test_augmented_intrinsics_follow_the_warp():
    frames = _frames()
    rng = np.random.default_rng(1)
    point = np.array([[0.1, -0.2, 0.3]])
    for i in range(len(frames)):
        sample = augment(frames, i, 64, rng)
        assert sample.image.shape == (64, 64, 3) and sample.image.dtype == np.uint8 and sample.visible.shape == (64, 64)
        before, _ = project_points(point, frames.camera_from_canonical[i], frames.K[i])
        after, _ = project_points(point, sample.camera_from_canonical, sample.K)
        scale = sample.K[0, 0] / frames.K[i, 0, 0]
        offset = sample.K[:2, 2] - scale * frames.K[i, :2, 2]
        np.testing.assert_allclose(after, scale * before + offset, atol=1e-9)  # a similarity of the image, K updated alike
        assert 0 < sample.visible.mean() < 1  # some object, some clutter


def test_aspect_jitter_stretches_the_image_and_the_intrinsics_alike():
    frames = _frames()
    rng = np.random.default_rng(3)
    config = AugmentConfig(keep_background=1.0, occluder=0.0, aspect=0.4)
    point = np.array([[0.1, -0.2, 0.3]])
    ratios = []
    for i in range(len(frames)):
        sample = augment(frames, i, 64, rng, config)
        ratio = (sample.K[0, 0] / sample.K[1, 1]) / (frames.K[i, 0, 0] / frames.K[i, 1, 1])
        ys, xs = np.nonzero(sample.visible > 0.5)  # the disc became an ellipse of the same aspect
        assert (np.ptp(xs) + 1) / (np.ptp(ys) + 1) == pytest.approx(ratio, rel=0.15)
        before, _ = project_points(point, frames.camera_from_canonical[i], frames.K[i])
        after, _ = project_points(point, sample.camera_from_canonical, sample.K)
        scale = np.diag(sample.K)[:2] / np.diag(frames.K[i])[:2]
        np.testing.assert_allclose(after, scale * before + sample.K[:2, 2] - scale * frames.K[i, :2, 2], atol=1e-9)
        ratios.append(ratio)
    assert np.exp(-0.4) <= min(ratios) < 0.95 < 1.05 < max(ratios) <= np.exp(0.4)


def test_object_keeps_its_pixels_and_size_and_position_vary():
    frames = _frames()
    rng = np.random.default_rng(2)
    plain = AugmentConfig(keep_background=1.0, occluder=0.0, grayscale=0.0, blur=0.0, noise=0.0, hue=20.0)
    sides, centres = [], []
    for _ in range(20):
        sample = augment(frames, 0, 64, rng, plain)
        ys, xs = np.nonzero(sample.visible > 0.9)
        sides.append(xs.max() - xs.min())
        centres.append((xs.mean(), ys.mean()))
        red = sample.image[sample.visible > 0.99]
        assert (red[:, 0].astype(int) - red[:, 1] > 60).mean() > 0.8  # photometric jitter keeps the object red
    assert np.ptp(sides) > 15 and np.ptp(np.array(centres)[:, 0]) > 8


def test_hue_rotation_turns_the_object_to_any_colour():
    frames = _frames()
    rng = np.random.default_rng(3)
    config = AugmentConfig(keep_background=1.0, occluder=0.0, grayscale=0.0, blur=0.0, noise=0.0, hue=180.0)
    hues = []
    for _ in range(40):
        sample = augment(frames, 0, 64, rng, config)
        hsv = cv2.cvtColor(sample.image, cv2.COLOR_RGB2HSV)[sample.visible > 0.99]
        assert np.median(hsv[:, 1]) > 100  # still a saturated colour, not washed out
        hues.append(2.0 * np.median(hsv[:, 0]))  # degrees
    # red (0 degrees) turned anywhere: every 60-degree sector of the colour circle is reached
    assert len(np.unique((np.array(hues) // 60).astype(int))) == 6


def test_occluders_hide_part_of_the_object_from_the_targets():
    frames = _frames()
    always = AugmentConfig(occluder=1.0, keep_background=1.0, object_size=(0.8, 0.8), off_centre=0.0)
    plain = AugmentConfig(occluder=0.0, keep_background=1.0, object_size=(0.8, 0.8), off_centre=0.0)
    occluded = augment(frames, 0, 64, np.random.default_rng(4), always).visible.sum()
    full = augment(frames, 0, 64, np.random.default_rng(4), plain).visible.sum()
    assert occluded < full


def test_object_free_removes_the_object():
    frames = _frames()
    clean = object_free(frames.images[0], frames.masks[0])
    inside = clean[frames.masks[0] > 0]
    assert (inside[:, 0].astype(int) - inside[:, 1] > 150).mean() < 0.05  # the red disc is gone
    assert (inside.astype(int).sum(1) < 30).mean() < 0.01  # and no black disc is left in its place
    np.testing.assert_array_equal(clean[frames.masks[0] == 0], frames.images[0][frames.masks[0] == 0])
    assert frames.background(0) is frames.background(0)  # computed once
    np.testing.assert_array_equal(frames.background(0), clean)


def test_dense_network_shapes_unit_features_and_gradients():
    net = DenseFeatureNet()
    x = torch.rand(2, 3, 64, 96)
    out, logits = net.features_and_viewpoint(x)
    assert out.shape == (2, 128, 16, 24) and output_grid(64) == 16 and logits.shape == (2, 25)
    torch.testing.assert_close(out.norm(dim=1), torch.ones(2, 16, 24))
    torch.testing.assert_close(net(x), out)
    (out[:, 0].sum() + logits.sum()).backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())
    with pytest.raises(ValueError, match="multiples of 16"):
        net(torch.rand(1, 3, 60, 60))


def test_a_surface_distractor_is_a_piece_of_another_instance_and_counts_as_clutter(monkeypatch):
    from uns_pose.pose import augment as augment_module

    frames = _frames()
    config = AugmentConfig(distractor=1.0, distractor_size=(0.6, 0.6))
    rng = np.random.default_rng(5)
    pasted, out = None, None
    for _ in range(10):  # a piece placed a quarter off the edge may miss the image; ten tries find one
        out, pasted = augment_module._paste_distractor(frames, 0, np.zeros((64, 64, 3), np.uint8), 40.0, rng, config)
        if pasted.any():
            break
    assert pasted.any()
    assert (out[~pasted] == 0).all()  # nothing else touched
    red = (np.abs(out[pasted].astype(int) - (250, 30, 30)) < 60).all(1)
    assert red.mean() > 0.9  # the other instance's surface...
    disc_area = np.pi * (20 * 24 / 40 / 0.3) ** 2  # ...a piece of it: the whole disc at the largest scale a piece can have
    assert pasted.sum() < 0.5 * disc_area

    paste, recorded = augment_module._paste_distractor, []

    def recording(*args):
        image, area = paste(*args)
        recorded.append(area)
        return image, area

    monkeypatch.setattr(augment_module, "_paste_distractor", recording)
    always = AugmentConfig(distractor=1.0, occluder=0.0, keep_background=1.0, object_size=(0.8, 0.8), off_centre=0.0)
    covered = 0
    for seed in range(6):
        sample = augment(frames, 0, 64, np.random.default_rng(seed), always)
        assert (sample.visible[recorded[-1]] == 0).all()  # no vertex target where the distractor lies
        covered += int(recorded[-1].any())
    assert covered >= 3
