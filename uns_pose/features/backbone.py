"""Choosing and running a dense feature backbone: DINOv2 (official weights), an ImageNet-trained
CNN whose weights a PyPI wheel ships (:mod:`uns_pose.features.imagenet`), or the offline descriptors.

``auto`` takes the first that can be had, in that order, and says which in one notice line."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import numpy as np
import torch

from uns_pose.devices import DeviceName, resolve_device
from uns_pose.errors import UnsPoseError
from uns_pose.features.dinov2 import DinoV2, find_weights, load_dinov2, weights_sources
from uns_pose.features.imagenet import PREFERENCE, SHIPPED, ImagenetBackbone, installed_architecture, load_imagenet
from uns_pose.features.offline import DIM as OFFLINE_DIM
from uns_pose.features.offline import offline_descriptors
from uns_pose.progress import notice

Backbone = Literal["auto", "dinov2_s", "dinov2_b", "dinov2_s_reg", "dinov2_b_reg", "imagenet", "imagenet_efficientnet_lite0",
                   "imagenet_mobilenetv2", "offline"]
BACKBONES: tuple[str, ...] = get_args(Backbone)


def backbone_family(name: str) -> str:
    """``dinov2``, ``imagenet`` or ``offline``: the kind of a backbone (as :class:`FeatureExtractor` names it)."""
    return "dinov2" if name.startswith("dinov2") else "imagenet" if name.startswith("imagenet") else "offline"


@dataclass(frozen=True)
class FeatureConfig:
    """Dense features for neural meshes."""

    features: Backbone = "auto"
    """``dinov2_s``/``_b`` (``_reg``: with registers); ``imagenet`` (``imagenet_mobilenetv2``, ``imagenet_efficientnet_lite0``:
    ImageNet CNNs whose weights ship in PyPI wheels); ``offline`` (hand-crafted descriptors); ``auto``: DINOv2-S where
    its weights can be had, else the CNN where its package is installed, else offline."""
    weights: Path | None = None
    """An official DINOv2 checkpoint (``dinov2_vits14_pretrain.pth``, ``dinov2_vits14_reg4_pretrain.pth``, ...); else the
    torch hub cache or the official URL."""
    image_size: int = 448
    """Side of the square crop around the object fed to the backbone (a multiple of 14)."""
    crop_margin: float = 1.2
    """Crop side = this x the larger side of the object's box: the neural meshes' frames and the pose
    model's, in training and in inference (its checkpoint carries it)."""
    cnn_strides: tuple[int, ...] | None = None
    """With an ImageNet CNN: the strides of the stages (8, 16, 32) joined into the dense map, each L2-normalised
    (default: the architecture's measured choice, ``uns_pose.features.imagenet.DENSE_DEFAULTS``)."""
    cnn_grid_stride: int | None = None
    """With an ImageNet CNN: the stride whose map is the S/14 grid (the crop is resized to this x S/14; default: as above)."""
    batch_size: int | None = None
    """Frames per backbone batch (None: 1 on the CPU, 16 on CUDA). On the CPU one frame's activations
    stay in cache: fused MobileNetV2 took 46 ms a 448 px crop at 1, 52 at 2, 79 at 4 (``benchmarks/speed.py``)."""
    bf16: Literal["auto", "on", "off"] = "auto"
    """bfloat16 autocast of the DINOv2 backbone on CPU: ``auto`` where the CPU computes bf16 natively
    (AVX512-BF16 / AMX, as oneDNN reports; benchmarks/RESULTS.md); on CUDA it always runs in bf16."""
    device: DeviceName = "auto"
    """Where every stage's tensors live — the backbone, the pair solving, pose training and inference:
    ``cpu``, ``cuda`` or ``auto`` (CUDA when present; ``cuda`` without one is refused)."""


def cpu_bf16(setting: str) -> bool:
    """Whether the backbone runs in bf16 on the CPU for ``--bf16 auto|on|off``."""
    if setting not in ("auto", "on", "off"):
        raise UnsPoseError(f"bf16 {setting!r}: expected auto, on or off")
    if setting == "auto":
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return setting == "on"


class FeatureExtractor:
    """Callable dense extractor: ``(B, 3, S, S)`` crops in [0, 1] (+ masks) -> ``(B, D, S/14, S/14)``."""

    def __init__(self, name: str, model: DinoV2 | ImagenetBackbone | None, config: FeatureConfig):
        self.name = name
        self.model = model
        self.config = config
        self.device = resolve_device(config.device)
        if model is not None:
            self.model = model.to(self.device)
        # bf16 on the CPU for the vision transformer only (its matmuls gain; the CNN's depthwise convolutions do not)
        self.bf16 = self.device.type == "cuda" or (isinstance(model, DinoV2) and cpu_bf16(config.bf16))
        self.dim = model.embed_dim if model is not None else OFFLINE_DIM
        self.batch_size = config.batch_size or (16 if self.device.type == "cuda" else 1)

    @torch.no_grad()
    def __call__(self, images: np.ndarray, masks: np.ndarray | None) -> torch.Tensor:
        """images: (B, S, S, 3) uint8; masks: (B, S, S) float or None. Returns (B, D, g, g) float32 on CPU."""
        if self.model is None:
            return torch.stack([offline_descriptors(im, None if masks is None else m) for im, m in
                                zip(images, masks if masks is not None else [None] * len(images))])
        x = torch.from_numpy(np.ascontiguousarray(images)).to(self.device).permute(0, 3, 1, 2).float() / 255.0
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            out = self.model.patch_features(x)
        return out.float().cpu()


_NOTIFIED: set[str] = set()


def make_extractor(config: FeatureConfig = FeatureConfig(), *, notify=lambda msg: notice(msg, file=sys.stderr)) -> FeatureExtractor:
    """Build the configured extractor; ``auto`` falls back to the offline backend with a notice."""
    if config.features not in BACKBONES:
        raise UnsPoseError(f"features {config.features!r}: expected one of {', '.join(BACKBONES)}")
    if config.features == "offline":
        return FeatureExtractor("offline", None, config)
    if backbone_family(config.features) == "imagenet":
        arch = (installed_architecture() or PREFERENCE[0]) if config.features == "imagenet" else config.features.removeprefix("imagenet_")
        return _imagenet_extractor(arch, config, config.weights)
    arch = "dinov2_s" if config.features == "auto" else config.features
    source = find_weights(arch, config.weights)
    if source is not None:
        return FeatureExtractor(arch, load_dinov2(arch, source), config)
    if config.features != "auto":
        raise UnsPoseError(f"no {arch} weights: pass --weights PATH or put the official checkpoint in {torch.hub.get_dir()}/checkpoints")
    cached, url = weights_sources(arch)
    offline = " (UNS_POSE_OFFLINE is set)" if os.environ.get("UNS_POSE_OFFLINE") else ""
    looked = f"notice: no {arch} weights: looked for {cached}, then {url}{offline or ' (not reachable)'}; "
    arch = installed_architecture()
    if arch is not None:
        _notify_once(looked + f"using the ImageNet-trained {arch} shipped by {SHIPPED[arch].distribution}", notify)
        return _imagenet_extractor(arch, config)
    installs = " or ".join(SHIPPED[a].install for a in PREFERENCE)
    _notify_once(looked + f"no ImageNet CNN either ({installs}); using the offline dense descriptors, whose accuracy is well below "
                 "DINOv2's", notify)
    return FeatureExtractor("offline", None, config)


def _imagenet_extractor(arch: str, config: FeatureConfig, weights: Path | None = None) -> FeatureExtractor:
    return FeatureExtractor(f"imagenet_{arch}", load_imagenet(arch, weights, config.cnn_strides, config.cnn_grid_stride), config)


def _notify_once(message: str, notify) -> None:
    if message not in _NOTIFIED:  # once per process: every stage builds its own extractor
        _NOTIFIED.add(message)
        notify(message)
