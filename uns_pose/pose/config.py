"""Configuration of the pose stage (paper §3.3)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from uns_pose.pose.augment import AugmentConfig


@dataclass(frozen=True)
class LearnedNetworkConfig:
    """The dense feature network learned from the aligned videos."""

    encoder: Literal["scratch", "efficientnet_lite0"] = "efficientnet_lite0"
    """Its encoder: ``efficientnet_lite0`` (EfficientNet-Lite0's first blocks from the ImageNet
    weights its PyPI package ships, fine-tuned end to end) or ``scratch`` (a small ResNet)."""

    frozen_blocks: int = 0
    """With the pretrained encoder, its stem and first blocks that keep ImageNet's weights and batch
    statistics (0: all train; 3: everything at stride 2 and 4, as Detectron2 freezes a ResNet's stem
    and first stage when it fine-tunes). 3 saves an eighth of a training step and kept the car's and
    the mug's accuracy, but cost the thin chair 10 of its 114 poses within 15 degrees (160 images, two
    seeds), so all train (docs/decisions.md). Ignored by the scratch encoder."""
    epochs: int | None = None
    """Passes over the training frames (each pass a fresh augmentation of every frame); None (the
    default): as many as show the network ``images`` augmented images (:meth:`epochs_for`). The
    measurements behind the budget are in docs/decisions.md."""
    images: int = 21_600
    """Augmented training images in all when ``epochs`` is None. A budget in images, not epochs, keeps
    a category of hundreds of videos as quick to train as one of a dozen, and gives one of few
    videos more passes (docs/decisions.md)."""
    batch_size: int = 16
    lr: float = 2e-3
    """Peak AdamW learning rate (linear warm-up, then cosine decay to 5 % of it)."""
    warmup_epochs: float = 1.0
    weight_decay: float = 1e-4
    dense_targets: bool = False
    """Every object cell of the output grid a target (the vertex of its visible face nearest the cell
    centre), not only the cells where vertices project. Off: no clear
    gain measured (docs/decisions.md)."""
    viewpoint_loss_weight: float = 1.0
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

    def batches_per_epoch(self, frames: int) -> int:
        """Optimiser steps in one pass over ``frames`` training frames (the last batch may be short)."""
        return -(-frames // self.batch_size)


@dataclass(frozen=True)
class FrozenHeadConfig:
    """The trained head on a frozen backbone (the paper's pose model; ``--train.network frozen``)."""

    epochs: int = 10
    batch_size: int = 8
    lr: float = 1e-4
    weight_decay: float = 1e-4


@dataclass(frozen=True)
class PresenceConfig:
    """The check that an image holds an object of the category (:mod:`uns_pose.pose.presence`)."""

    enabled: bool = True
    frames_per_video: int = 10
    """Frames of each training video in the appearance bank (evenly spaced)."""
    image_size: int = 224
    """Side of the crops the ImageNet CNN sees (its training size; at 128 px the object-removed
    frames separated less, docs/decisions.md)."""
    neighbours: int = 10
    """Bank frames a crop's similarity is averaged over (docs/decisions.md)."""
    removal_margin: float = 0.1
    """For the calibration's object-free frames the mask grows by this fraction of its box's larger
    side before the object is blurred away: a mask's edge misses some of the object, which the
    blur would spread into the hole (docs/decisions.md)."""


@dataclass(frozen=True)
class PoseTrainConfig:
    """Training the neural-mesh pose model from aligned videos."""

    image_size: int | None = None
    """Side of the square crops the pose network sees in training and inference; None: 128 for the
    learned network (a multiple of 16), 448 for a frozen DINOv2 (the paper's 64 x 64 features), 224
    for the frozen offline descriptors."""
    temperature: float = 0.07
    """vMF temperature of the training loss; the checkpoint carries it, and inference scores with it."""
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
    """The pose template is the reference's mesh with its faces split until no edge is longer than
    this fraction of its diameter (None: the alignment's coarse mesh, whose large faces leave most
    object cells without a vertex to learn; docs/decisions.md)."""
    seed: int = 0
    network: Literal["auto", "learned", "frozen"] = "auto"
    """The pixel features: ``learned`` (a dense network trained end to end from the videos),
    ``frozen`` (the paper's frozen backbone + a trained head), ``auto`` (frozen with DINOv2 weights,
    learned with the offline descriptors)."""
    learned: LearnedNetworkConfig = field(default_factory=LearnedNetworkConfig)
    frozen: FrozenHeadConfig = field(default_factory=FrozenHeadConfig)
    presence: PresenceConfig = field(default_factory=PresenceConfig)

    def crop_size(self, network: str, backbone_family: str = "") -> int:
        """``image_size``, or its default for ``network`` (``learned``/``frozen``) on a backbone of
        ``backbone_family`` (:func:`uns_pose.features.backbone.backbone_family`)."""
        if self.image_size is not None:
            return self.image_size
        return 128 if network == "learned" else 448 if backbone_family == "dinov2" else 224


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
    start often sits in the mirror basin of a near-symmetric object."""
    pnp_start: bool = True
    """Also refine from the pose ``cv2.solvePnPRansac`` finds on the predicted correspondences (each
    object cell's most similar vertex): the grid's starts can be 15 degrees and a wrong depth off,
    more than the refinement closes (docs/decisions.md)."""
    pnp_error: float = 1.0
    """RANSAC's inlier threshold in feature cells (4 px of the crop)."""
    refine_steps: int = 30
    """Adam steps in all: a quarter from each start, the rest from the best of them."""
    refine_lr: float = 2e-2
    refine_stride: int = 1
    """Render-and-compare during refinement on every ``stride``-th cell of the feature grid (2 = 4x fewer pixels)."""
    viewpoint_rank_weight: float = 0.02
    """Weight of the viewpoint head's azimuth log-probability added to the render-and-compare score
    when ranking poses (0: the score alone): small enough that only a confident head overrules the
    features between a pose and its front-back mirror (docs/decisions.md)."""
    score_viewpoint_weight: float = 0.05
    """Weight of the viewpoint head's log-probability of the chosen pose in the reported score (0: the
    render-and-compare score alone): the head, which sees the whole object, often disagrees with a
    pose in the mirror basin, which render-and-compare scores nearly as high (docs/decisions.md)."""
    detect_scales: tuple[float, ...] = (1.0,)
    """Input sides of the detector's first look at the whole image, as multiples of the pose crop's
    side; with more than one, a pixel is object only where every one of them calls it object.
    (1, 2) rejects clutter that looks object-like at one scale only and gained the mug 9 of 160
    images over two benchmark runs, but lost the car 3 and the thin chair 6 (its legs fall apart at
    256 px), for 0.02-0.04 s more an image: off (docs/decisions.md). A frozen DINOv2 at twice 448 px
    would cost four times its tokens."""
    min_foreground: float = 0.002
    """Below this foreground share of the image the object counts as absent (score -1)."""
    fused: bool = True
    """Run the network from an inference copy with its batch norms folded into its convolutions
    (:func:`uns_pose.features.imagenet.fused_for_inference`): the same function to float rounding,
    for less time an image (``benchmarks/trained.py --inference fused=False`` compares both on the
    same models)."""
