"""Configuration of the pose stage (paper §3.3)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from uns_pose.pose.augment import AugmentConfig


@dataclass(frozen=True)
class LearnedNetworkConfig:
    """The dense feature network learned from the aligned videos."""

    encoder: Literal["scratch", "efficientnet_lite0"] = "scratch"
    """Its encoder: ``scratch`` (a small ResNet) or ``efficientnet_lite0`` (EfficientNet-Lite0's first
    blocks from the ImageNet weights its PyPI package ships, fine-tuned end to end)."""

    epochs: int | None = None
    """Passes over the training frames (each pass a fresh augmentation of every frame); None (the
    default): as many as show the network ``images`` augmented images (:meth:`epochs_for`). Measured on
    the sample's chair (subdivided template, one video held out, seed 0): 30 / 45 epochs gave wild
    Acc30 40 / 40, Acc15 20 / 35, median 60 / 42 degrees, training frames' median 12.4 / 9.9, in
    4 / 6 minutes on a 2-core CPU (the issue's budget is 10). Later, with the any-hue augmentation
    and the viewpoint head, chair with 45 / 90 epochs (seed 0, one training each): Acc30 / Acc15 on
    the sample's 20 wild images 60 / 45 -> 80 / 55, on 60 fresh ones (``make-sample --seed 1``)
    63 / 37 -> 75 / 42, held-out video Acc30 67 -> 100 (median 16.5 -> 9.6 degrees): the images
    seen, not the optimiser steps, count — batch 8 at 45 epochs (twice the steps) gave 65 / 40 and
    58 / 28. With the decoder's cheaper smoothing convolution (a step 20 % faster), 60 epochs take
    about the time 45 took and gave chair 60 / 55 and 77 / 45 (held-out 100, 8.7 degrees)."""
    images: int = 21_600
    """Augmented training images in all when ``epochs`` is None: 60 passes over the 360 frames of a
    sample category (12 videos x 30), as measured for ``epochs``. A budget in images rather than in
    epochs keeps the training time of a category with hundreds of videos that of the sample's (the
    passes fall, each one over more instances), and gives a category of few videos more passes."""
    batch_size: int = 16
    lr: float = 2e-3
    """Peak AdamW learning rate (linear warm-up, then cosine decay to 5 % of it)."""
    warmup_epochs: float = 1.0
    weight_decay: float = 1e-4
    image_size: int = 128
    """Side of the square training and inference crops (a multiple of 16); features at a quarter of it."""
    dense_targets: bool = False
    """Every object cell of the output grid a target (the vertex of its visible face nearest the cell
    centre), not only the cells where vertices project. Off: on the sample's car (30 epochs, before
    the viewpoint head) it gave wild Acc30 35 against 45, held-out video 67 against 33 — no clear gain."""
    viewpoint_weight: float = 1.0
    """Weight of the viewpoint head's loss (cross-entropy of the camera's azimuth about up against a
    von Mises over its bins, plus that of its elevation against a Gaussian); 0 turns it off."""
    viewpoint_spread_deg: float = 20.0
    """Angular spread of the soft targets (the von Mises' 1 / sqrt(kappa), the Gaussian's sigma)."""
    holdout: bool = True
    """Hold the most consistent non-reference video out of training and report the pose error on its
    frames against its alignment cameras (label-free model selection; needs >= 3 aligned videos)."""
    validate_every: int = 5
    """Epochs between two held-out evaluations (and after the last)."""
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def epochs_for(self, frames: int) -> int:
        """Passes over ``frames`` training frames: ``epochs``, or ``images / frames`` rounded (at least 1)."""
        return self.epochs if self.epochs is not None else max(1, round(self.images / max(frames, 1)))


@dataclass(frozen=True)
class PoseTrainConfig:
    """Training the neural-mesh pose model from aligned videos."""

    epochs: int = 10
    batch_size: int = 8
    lr: float = 1e-4
    weight_decay: float = 1e-4
    temperature: float = 0.07
    """vMF temperature."""
    frames_per_video: int = 30
    """Frames used per aligned video (evenly spaced)."""
    zoom: tuple[float, float] = (0.8, 1.2)
    """Random zoom range (applied to the cached features and the image alike)."""
    augment_variants: int = 3
    """Cached appearance variants per frame: original, colour-jittered, grayscale."""
    background_queue: int = 2560
    """Clutter features kept from earlier batches as extra negatives."""
    background_pixels: int = 64
    """Background pixels sampled per image for the background term."""
    neighbour_radius: float = 0.06
    """Vertices closer than this fraction of the template diameter are not negatives of each other."""
    template_edge: float | None = 0.1
    """The pose template is the reference video's mesh with its faces split until no edge is longer
    than this fraction of its diameter (None: the mesh as the alignment built it — at most 500 faces,
    edges up to 0.4-0.6 of the diameter, 78-252 vertices on the sample — which leaves most of the
    object's cells without a vertex to learn and blurs the rendered features over large faces).
    Measured on the sample (learned network, 30 epochs, seed 0, image only, one video held out):
    chair wild Acc30 35 / 40 / 50 with None / 0.1 / 0.06 (held-out video 42 / 75 / 58), car 70 /
    80 / 65 (held-out 100 / 100 / 100); inference on chair 0.165 / 0.207 / 0.248 s per image on a
    2-core CPU, training 0.40 / 0.35 / 0.47 s per batch. 0.1 gives 609-912 vertices."""
    seed: int = 0
    network: Literal["auto", "learned", "frozen"] = "auto"
    """The pixel features: ``learned`` (a dense network trained end to end from the videos),
    ``frozen`` (the paper's frozen backbone + a trained head), ``auto`` (frozen with DINOv2 weights,
    learned with the offline descriptors)."""
    learned: LearnedNetworkConfig = field(default_factory=LearnedNetworkConfig)


@dataclass(frozen=True)
class PoseInferenceConfig:
    """Render-and-compare inference."""

    azimuths: int = 12
    elevations: tuple[float, ...] = (-30.0, 0.0, 30.0, 60.0)
    """Degrees above the canonical frame's horizon (its up is estimated from the reference video's cameras)."""
    in_plane: tuple[float, ...] = (-30.0, 0.0, 30.0)
    """Degrees of camera roll."""
    refine_candidates: int = 2
    """Refine this many best grid poses (at least 45 degrees apart) and keep the best: a single
    start often sits in the mirror basin of a near-symmetric object. With the PnP start beside them
    a third grid pose never won on the sample's car and chair wild images (the same 40 poses with
    2 and 3), and it cost 30 ms per image."""
    pnp_start: bool = True
    """Also refine from the pose ``cv2.solvePnPRansac`` finds on the correspondences the features
    predict (each object cell's most similar vertex), with the template free in position and depth.
    The grid's starts are up to 15 degrees and a wrong depth off, which 30 steps do not always close:
    on the sample's car (one model, 30 epochs) it took wild Acc15 from 40 to 60 and the median
    error from 18 to 11 degrees (100 steps without it: 70 and 11, at 3x the refinement time); chair's
    misses are wrong boxes and turns, which it leaves as they were (Acc30 40 -> 45). It costs 25 ms
    per image on a 2-core CPU: 11 ms for the solve (EPnP in 200 RANSAC rounds; AP3P took 5 ms and
    gave car / chair Acc15 45 / 55 against 50 / 50), the rest the start's share of the refinement."""
    pnp_error: float = 1.0
    """RANSAC's inlier threshold in feature cells (4 px of the crop); 1 / 1.5 / 2.5 / 4 cells gave car
    Acc15 60 / 55 / 55 / 45."""
    refine_steps: int = 30
    """Adam steps in all: a quarter from each start, the rest from the best of them. With the PnP
    start, 30 / 50 / 70 / 90 gave the sample's car wild Acc15 50 / 65 / 60 / 60 and chair 50 / 45 /
    45 / 45 (one model each, seed 0) at about 2 ms a step on a 2-core CPU."""
    refine_lr: float = 2e-2
    refine_stride: int = 1
    """Render-and-compare during refinement on every ``stride``-th cell of the feature grid (2 = 4x fewer pixels)."""
    crop_margin: float = 1.2
    """Crop side = this x the detected object's bounding box."""
    temperature: float = 0.07
    """vMF temperature of the foreground likelihood (as in training)."""
    viewpoint_weight: float = 0.02
    """Weight of the learned network's azimuth log-probability added to the render-and-compare score
    when ranking grid poses and refined candidates (0: the score alone). Scores of a pose and its
    front-back mirror differ by about 0.02 where the features cannot tell them apart, a confident
    head's log-probabilities by 2-5, so 0.02 lets a confident head decide and an unsure one not.
    Measured on the sample's car with one model (azimuth head only, 30 epochs): 0 / 0.02 / 0.05 / 0.2
    gave held-out-video Acc30 92 / 100 / 100 / 100 and training-frame Acc30 88 / 100 / 96 / 92
    (label-free checks); with the elevation bins, chair 0 / 0.02 / 0.05: held-out 17 / 42 / 42,
    training frames 62 / 88 / 92."""
    score_viewpoint_weight: float = 0.05
    """Weight of the viewpoint head's log-probability of the chosen pose's azimuth and elevation in
    the reported score (0: the render-and-compare score alone). The render-and-compare score of a
    pose in the mirror basin is nearly that of the right one, while the head, which sees the whole
    object, often disagrees with the wrong pose; and an image without the object gets a flat head.
    Measured on the sample's 20 and 60 fresh wild images (``make-sample --seed 1``) with one model
    each, the AUROC of the score against errors over 30 degrees: chair 0.69 / 0.76 / 0.78 / 0.79 /
    0.79 with weight 0 / 0.02 / 0.05 / 0.1 / 0.2, car 0.77 / 0.83 / 0.86 / 0.84 / 0.83; the head's
    log-probability alone gave 0.78 and 0.77."""
    min_foreground: float = 0.002
    """Below this foreground share of the image the object counts as absent (score -1)."""
