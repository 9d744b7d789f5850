"""Training samples for the learned feature network: video frames turned into in-the-wild images.

Each aligned frame is kept as a *context crop* (the object with a wide margin, its mask, the
crop's intrinsics and the frame's canonical camera). A sample places the object at a random scale
and off-centre position (the intrinsics follow the warp, so the canonical camera stays exact),
composites it onto another frame's background (that frame's own object blurred away) or a random
texture, pastes an occluder cut from another frame (optionally a piece of another instance's surface
elsewhere, as clutter), and jitters colour (any hue), grey level, blur and noise.
No flips: a mirror image is not a pose. Only masks, frames and the alignment's cameras are used.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from tqdm import tqdm

from uns_pose.data.types import Video
from uns_pose.geometry.crop import crop_around_mask, mask_box, resample, resample_uint8


@dataclass(frozen=True)
class AugmentConfig:
    """How frames become training images."""

    object_size: tuple[float, float] = (0.3, 0.95)
    """Side of the object's bounding box as a fraction of the image side (uniform)."""
    aspect: float = 0.0
    """Largest log-ratio of the horizontal to the vertical scale (uniform in +-aspect; 0: off, see
    docs/decisions.md): a stretched instance stands in for a wider or taller one (the intrinsics follow)."""
    off_centre: float = 0.8
    """How far the object's centre may move from the image centre, as a fraction of the room left."""
    keep_background: float = 0.2
    """Probability of keeping the frame's own background (else another frame's, or a texture)."""
    texture_background: float = 0.2
    """Probability that a replaced background is a random texture rather than another frame."""
    occluder: float = 0.5
    """Probability of pasting an occluder over part of the object."""
    occluder_size: tuple[float, float] = (0.2, 0.5)
    """Occluder side as a fraction of the object's side."""
    distractor: float = 0.0
    """Probability of pasting a *surface distractor* anywhere in the image, as clutter: a random
    quadrilateral cut from the inside of another instance's silhouette, rescaled — the category's
    colours and patterns without its outline, which backgrounds and occluders never hold (0: off;
    at 0.5 the mug's detector boxed clutter as often as without it, docs/decisions.md)."""
    distractor_size: tuple[float, float] = (0.3, 0.9)
    """The distractor's side as a fraction of the object's side (its source piece: 30-70 % of the
    other instance's box side)."""
    hue: float = 180.0
    """Largest hue rotation in degrees (uniform in +-hue; 180: any colour). A category's instances
    differ in colour and pattern, and with a dozen videos a network that may key on colour learns
    the instances instead of their parts."""
    random_convolution: float = 0.0
    """Probability of passing the image through a random convolution (RandConv, Xu et al. ICLR 2021):
    colour, contrast and fine texture change while the outlines stay (0: off, see docs/decisions.md)."""
    grayscale: float = 0.15
    blur: float = 0.25
    noise: float = 0.3


@dataclass
class ContextFrames:
    """N aligned frames as context crops (C x C px, object about half the side).

    Attributes:
        images: (N, C, C, 3) uint8; masks: (N, C, C) uint8 (0/255) object masks.
        K: (N, 3, 3) intrinsics of the crops; camera_from_canonical: (N, 4, 4) similarity.
        boxes: (N, 4) float object boxes (x0, y0, x1, y1) in crop pixels.
        sequences: (N,) the video of each frame.
    """

    images: np.ndarray
    masks: np.ndarray
    K: np.ndarray
    camera_from_canonical: np.ndarray
    boxes: np.ndarray
    sequences: list
    _backgrounds: dict = field(default_factory=dict, repr=False, compare=False)
    """:func:`object_free` of each frame once it was first asked for (it was 40 % of a sample's time)."""

    def __len__(self) -> int:
        return len(self.K)

    def select(self, index: np.ndarray) -> "ContextFrames":
        """The frames at ``index`` (int array)."""
        return ContextFrames(self.images[index], self.masks[index], self.K[index], self.camera_from_canonical[index],
                             self.boxes[index], [self.sequences[i] for i in index])

    def background(self, index: int) -> np.ndarray:
        """(C, C, 3) uint8 frame ``index`` with its object blurred away (:func:`object_free`), cached."""
        if index not in self._backgrounds:
            self._backgrounds[index] = object_free(self.images[index], self.masks[index])
        return self._backgrounds[index]


def build_context_frames(videos: list[Video], reference_from_source: dict[str, np.ndarray], frames_per_video: int = 30,
                         context_size: int = 256, margin: float = 2.0, progress: bool = True) -> ContextFrames:
    """Context crops of ``frames_per_video`` evenly spaced frames of every aligned video."""
    images, masks, Ks, cams, boxes, seqs = [], [], [], [], [], []
    for video in tqdm(videos, desc="training frames", unit="video", disable=not progress):
        world_from_canonical = np.linalg.inv(reference_from_source[video.sequence])
        for j in video.evenly_spaced_frames(frames_per_video):
            mask = video.mask(j)
            if (mask >= 0.5).sum() < 16:
                continue  # no object to learn from in this frame
            crop, crop_mask, K = crop_around_mask(video.image(j), mask, video.frames[j].K, context_size, margin)
            box = mask_box(crop_mask)
            if box is None:
                continue
            images.append(crop)
            masks.append((crop_mask >= 0.5).astype(np.uint8) * 255)
            Ks.append(K)
            cams.append(video.frames[j].camera_from_world @ world_from_canonical)
            boxes.append(box)
            seqs.append(video.sequence)
    return ContextFrames(np.stack(images), np.stack(masks), np.stack(Ks), np.stack(cams), np.stack(boxes), seqs)


def _other(frames: ContextFrames, index: int, rng: np.random.Generator) -> int:
    """A random frame of another video (any other frame when there is a single video)."""
    for _ in range(8):
        j = int(rng.integers(len(frames)))
        if frames.sequences[j] != frames.sequences[index]:
            return j
    return int(rng.integers(len(frames)))


def object_free(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 ``image`` with its object (``mask`` (H, W) 0/255) blurred into the surrounding
    background, so a background made from it holds no second instance of the category.

    Each object pixel takes the mean of the background pixels in a box about it, the box doubling
    until it holds some: one box size leaves the middle of an object wider than it black, a dark
    silhouette of the object in every background made from the frame."""
    keep = (mask < 128).astype(np.float32)
    if not keep.any():
        return np.full_like(image, 127)
    pixels = image.astype(np.float32)
    out, todo = pixels.copy(), keep == 0
    k = max(3, (image.shape[0] // 8) | 1)
    while todo.any():
        weight = cv2.blur(keep, (k, k))
        ready = todo & (weight > 0.05)
        out[ready] = cv2.blur(pixels * keep[..., None], (k, k))[ready] / weight[ready][:, None]
        todo &= ~ready
        k = 2 * k + 1
        if k > 4 * max(image.shape[:2]):  # a box wider than the image holds every background pixel
            out[todo] = pixels[keep > 0].mean(0)
            break
    return np.clip(out, 0, 255).astype(np.uint8)


def random_texture(size: int, rng: np.random.Generator) -> np.ndarray:
    """(size, size, 3) uint8 smooth random colour field with a little fine noise."""
    coarse = rng.uniform(0, 255, (int(rng.integers(2, 9)), int(rng.integers(2, 9)), 3)).astype(np.float32)
    field = cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC)
    return np.clip(field + rng.normal(0, rng.uniform(2, 20), field.shape), 0, 255).astype(np.uint8)


def _background(frames: ContextFrames, index: int, size: int, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    if rng.uniform() < config.texture_background:
        return random_texture(size, rng)
    j = _other(frames, index, rng)
    source = frames.background(j)
    C = source.shape[0]
    zoom = rng.uniform(1.0, 2.5)
    side = C / zoom
    x0, y0 = rng.uniform(0, C - side, 2)
    return resample_uint8(source, size / side, (-x0 * size / side, -y0 * size / side), size, reflect=True)


def random_convolution(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8 ``image`` through a random k x k x 3 -> 3 convolution (k in 1, 3, 5, weights
    N(0, 1 / (3 k^2))), each output channel rescaled to the input's mean and spread, blended with the
    input by a uniform weight."""
    k = int(rng.choice([1, 3, 5]))
    x = image.astype(np.float32) / 255.0
    weights = rng.normal(0, 1 / np.sqrt(3 * k * k), (3, 3, k, k)).astype(np.float32)  # (out, in, k, k)
    out = np.stack([sum(cv2.filter2D(x[..., c], -1, weights[o, c], borderType=cv2.BORDER_REFLECT) for c in range(3))
                    for o in range(3)], -1)
    out = (out - out.mean((0, 1))) / (out.std((0, 1)) + 1e-6) * x.std() + x.mean()
    alpha = rng.uniform()
    return np.clip(255 * (alpha * out + (1 - alpha) * x), 0, 255).astype(np.uint8)


def _photometric(image: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    if config.random_convolution > 0 and rng.uniform() < config.random_convolution:  # no draw when off: the stream stays
        image = random_convolution(image, rng)
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-config.hue, config.hue) / 2) % 180  # OpenCV's hue: 2 degrees a unit
    hsv[..., 1] *= rng.uniform(0.6, 1.4)
    out = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
    out = (out - 128) * rng.uniform(0.7, 1.3) + 128 + rng.uniform(-30, 30)
    if rng.uniform() < config.grayscale:
        out = np.repeat(out.mean(-1, keepdims=True), 3, -1)
    if rng.uniform() < config.blur:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.5, 1.5))
    if rng.uniform() < config.noise:
        out = out + rng.normal(0, rng.uniform(2, 8), out.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class Sample:
    """One training image: image (S, S, 3) uint8; visible (S, S) float32 — the object where it is not
    occluded (the vertex targets live there; everything else is clutter); K (3, 3) at S px;
    camera_from_canonical (4, 4)."""

    image: np.ndarray
    visible: np.ndarray
    K: np.ndarray
    camera_from_canonical: np.ndarray


def augment(frames: ContextFrames, index: int, size: int, rng: np.random.Generator, config: AugmentConfig = AugmentConfig()) -> Sample:
    """Frame ``index`` as an in-the-wild image of ``size`` x ``size`` px (see the module docstring)."""
    x0, y0, x1, y1 = frames.boxes[index]
    side = max(x1 - x0, y1 - y0, 1.0)
    target = rng.uniform(*config.object_size) * size
    s = target / side
    stretch = np.exp(rng.uniform(-config.aspect, config.aspect) / 2) if config.aspect > 0 else 1.0  # no draw when off
    sx, sy = s * stretch, s / stretch
    room = max(size - target, 0.0) / 2 * config.off_centre
    centre = size / 2 + rng.uniform(-room, room, 2)
    A = np.array([[sx, 0, centre[0] - sx * (x0 + x1) / 2], [0, sy, centre[1] - sy * (y0 + y1) / 2]])
    image = resample_uint8(frames.images[index], (sx, sy), A[:, 2], size)
    mask = resample(frames.masks[index].astype(np.float32) / 255, (sx, sy), A[:, 2], size)
    if rng.uniform() >= config.keep_background:
        soft = cv2.GaussianBlur(mask, (0, 0), 0.7)[..., None]
        image = (soft * image + (1 - soft) * _background(frames, index, size, rng, config)).astype(np.uint8)
    visible = mask.copy()
    if config.distractor > 0 and rng.uniform() < config.distractor:  # no draw when off: the stream stays
        image, pasted = _paste_distractor(frames, index, image, target, rng, config)
        visible[pasted] = 0
    if rng.uniform() < config.occluder:
        image, occluded = _paste_occluder(frames, index, image, (centre, target), rng, config)
        visible[occluded] = 0
    return Sample(_photometric(image, rng, config), visible, np.vstack([A, [0, 0, 1]]) @ frames.K[index],
                  frames.camera_from_canonical[index])


def _paste_occluder(frames: ContextFrames, index: int, image: np.ndarray, placed, rng: np.random.Generator,
                    config: AugmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """A rectangle cut from another frame over part of the object; returns the image and the (S, S)
    bool occluded area."""
    (cx, cy), target = placed
    size = image.shape[0]
    w, h = (rng.uniform(*config.occluder_size, 2) * target).astype(int) + 2
    x = int(np.clip(cx + rng.uniform(-0.5, 0.5) * target - w / 2, 0, size - 2))
    y = int(np.clip(cy + rng.uniform(-0.5, 0.5) * target - h / 2, 0, size - 2))
    w, h = min(w, size - x), min(h, size - y)
    source = frames.images[_other(frames, index, rng)]
    sx, sy = int(rng.integers(0, source.shape[1] - w + 1)), int(rng.integers(0, source.shape[0] - h + 1))
    out = image.copy()
    out[y : y + h, x : x + w] = source[sy : sy + h, sx : sx + w]
    occluded = np.zeros((size, size), bool)
    occluded[y : y + h, x : x + w] = True
    return out, occluded


def _paste_distractor(frames: ContextFrames, index: int, image: np.ndarray, target: float, rng: np.random.Generator,
                      config: AugmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """A piece of another frame's object (a random quadrilateral inside a square of 30-70 %
    of its box side, less what lies outside its mask), scaled to ``distractor_size`` x ``target``
    px and placed anywhere; returns the image and the (S, S) bool pasted area."""
    size = image.shape[0]
    j = _other(frames, index, rng)
    x0, y0, x1, y1 = frames.boxes[j]
    box_side = max(x1 - x0, y1 - y0, 1.0)
    piece = rng.uniform(0.3, 0.7) * box_side  # source px
    sx, sy = x0 + rng.uniform(0, max(x1 - x0 - piece, 0)), y0 + rng.uniform(0, max(y1 - y0 - piece, 0))
    side = rng.uniform(*config.distractor_size) * target  # output px
    ox, oy = rng.uniform(-0.25 * side, size - 0.75 * side, 2)  # up to a quarter off the edge
    scale = side / piece
    shift = (ox - scale * sx, oy - scale * sy)
    warped = resample_uint8(frames.images[j], scale, shift, size)
    inside = resample(frames.masks[j].astype(np.float32) / 255, scale, shift, size) > 0.5
    # One corner in each quarter of the square, in turn: a simple quadrilateral, not always convex.
    quarter = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)
    corners = (quarter * 0.5 + rng.uniform(0, 0.5, (4, 2))) * side + (ox, oy)
    quad = np.zeros((size, size), np.uint8)
    cv2.fillPoly(quad, [np.round(corners).astype(np.int32)], 1)
    pasted = inside & (quad > 0)
    out = image.copy()
    out[pasted] = warped[pasted]
    return out, pasted
