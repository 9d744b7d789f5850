"""A dense feature network learned from the aligned videos, for machines without foundation-model
weights (NeMo fine-tunes its whole backbone, as this one does).

An encoder to stride 16 — a small ResNet from scratch, or EfficientNet-Lite0's first eleven blocks
initialised from its ImageNet weights (:mod:`uns_pose.features.imagenet`) — with an FPN-style
top-down decoder back to stride 4, and 128-d unit features per output cell: ``(B, 3, S, S)``
images in [0, 1] -> ``(B, 128, S/4, S/4)``. At S = 128 the scratch network costs about 0.29 GMAC
per image (convolutions and linear layers), so it trains on a 2-core CPU in minutes.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from uns_pose.features.imagenet import EfficientNetLite0, load_shipped_state_dict

STRIDE = 4
"""Input pixels per output cell."""

AZIMUTH_BINS = 12
"""Azimuth bins of the viewpoint head, centred at 2 pi i / 12 (30 degrees apart)."""

ELEVATION_BINS = 13
"""Elevation bins of the viewpoint head, centred at -90 + 15 i degrees (i = 0 .. 12)."""


def split_viewpoint(logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, AZIMUTH_BINS + ELEVATION_BINS) viewpoint logits -> (B, AZIMUTH_BINS), (B, ELEVATION_BINS)."""
    return logits[:, :AZIMUTH_BINS], logits[:, AZIMUTH_BINS:]

_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with batch norm and a (projected when the shape changes) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.shortcut = nn.Identity() if stride == 1 and in_channels == out_channels else nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False), nn.BatchNorm2d(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(y)) + self.shortcut(x))


class GlobalContext(nn.Module):
    """One transformer block over the coarsest cells (a depthwise 3x3 convolution as the position
    code, so any input size works): every cell sees the whole object, which tells a car's side
    seen from the front from the same side seen from the back."""

    def __init__(self, channels: int, heads: int = 4):
        super().__init__()
        self.position = nn.Conv2d(channels, channels, 3, padding=1, groups=channels)
        self.norm1, self.norm2 = nn.LayerNorm(channels), nn.LayerNorm(channels)
        self.attention = nn.MultiheadAttention(channels, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(channels, 2 * channels), nn.GELU(), nn.Linear(2 * channels, channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, h, w) -> (B, C, h, w)."""
        b, c, h, w = x.shape
        x = x + self.position(x)
        tokens = x.flatten(2).transpose(1, 2)  # (B, h w, C)
        y = self.norm1(tokens)
        tokens = tokens + self.attention(y, y, y, need_weights=False)[0]
        tokens = tokens + self.mlp(self.norm2(tokens))
        return tokens.transpose(1, 2).reshape(b, c, h, w)


Encoder = Literal["scratch", "efficientnet_lite0"]


class PretrainedEncoder(nn.Module):
    """EfficientNet-Lite0's stem and blocks 0-10: (B, 3, S, S) in [0, 1] -> its maps at strides 4,
    8 and 16 (24, 40 and 112 channels), initialised from the shipped ImageNet weights (``pretrained``;
    a checkpoint brings its own)."""

    widths = (24, 40, 112)
    taps = (2, 4, 10)

    def __init__(self, pretrained: bool = True):
        super().__init__()
        network = EfficientNetLite0()
        if pretrained:
            network.load_state_dict(load_shipped_state_dict("efficientnet_lite0"), strict=True)
        self._conv_stem, self._bn0 = network._conv_stem, network._bn0
        self._blocks = network._blocks[: self.taps[-1] + 1]
        self.frozen_blocks = 0

    def freeze(self, blocks: int) -> None:
        """Keep the stem and the first ``blocks`` blocks as they are (ImageNet's weights, at the start of
        a training): no gradients, and batch norm on its stored statistics whatever :meth:`train` says.
        0: all train. Blocks 0-2 (strides 2 and 4) are a fifth of the network's forward + backward at
        128 px, batch 16."""
        if not 0 <= blocks <= len(self._blocks):
            raise ValueError(f"frozen blocks {blocks}: expected 0 to {len(self._blocks)}")
        self.requires_grad_(True)
        self.frozen_blocks = blocks
        for module in self._frozen():
            module.requires_grad_(False)
        self.train(self.training)

    def _frozen(self) -> list[nn.Module]:
        return [self._conv_stem, self._bn0, *self._blocks[: self.frozen_blocks]] if self.frozen_blocks else []

    def train(self, mode: bool = True) -> "PretrainedEncoder":
        super().train(mode)
        for module in self._frozen():
            module.eval()
        return self

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        x = F.relu6(self._bn0(self._conv_stem(EfficientNetLite0.normalise(images))))
        out = []
        for i, block in enumerate(self._blocks):
            x = block(x)
            if i in self.taps:
                out.append(x)
        return out


class DenseFeatureNet(nn.Module):
    """Encoder (widths per stage at strides 4, 8, 16) + a :class:`GlobalContext` block on the
    coarsest cells + top-down decoder to stride 4 -> unit features."""

    def __init__(self, out_dim: int = 128, widths: tuple[int, int, int] = (48, 96, 192), stem: int = 32, context: bool = True,
                 viewpoint_bins: int = AZIMUTH_BINS + ELEVATION_BINS, encoder: Encoder = "scratch", pretrained: bool = True):
        super().__init__()
        self.encoder_name = encoder
        if encoder == "scratch":
            self.stem = nn.Sequential(nn.Conv2d(3, stem, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(stem), nn.ReLU())
            self.stage1 = nn.Sequential(BasicBlock(stem, widths[0], 2), BasicBlock(widths[0], widths[0]))
            self.stage2 = nn.Sequential(BasicBlock(widths[0], widths[1], 2), BasicBlock(widths[1], widths[1]))
            self.stage3 = nn.Sequential(BasicBlock(widths[1], widths[2], 2), BasicBlock(widths[2], widths[2]))
        elif encoder == "efficientnet_lite0":
            self.encoder = PretrainedEncoder(pretrained)
            widths = PretrainedEncoder.widths
        else:
            raise ValueError(f"encoder {encoder!r}: expected scratch or efficientnet_lite0")
        self.context = GlobalContext(widths[2]) if context else nn.Identity()
        self.viewpoint = nn.Linear(widths[2], viewpoint_bins)
        self.lateral = nn.ModuleList(nn.Conv2d(w, out_dim, 1) for w in widths)
        # Depthwise-separable: a full 3x3 convolution here was a third of the network's work (docs/decisions.md).
        self.smooth = nn.Sequential(nn.Conv2d(out_dim, out_dim, 3, padding=1, groups=out_dim, bias=False),
                                    nn.Conv2d(out_dim, out_dim, 1, bias=False), nn.BatchNorm2d(out_dim), nn.ReLU(),
                                    nn.Conv2d(out_dim, out_dim, 1))
        self.register_buffer("mean", torch.tensor(_MEAN)[:, None, None], persistent=False)
        self.register_buffer("std", torch.tensor(_STD)[:, None, None], persistent=False)
        self.out_dim = out_dim

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, 3, S, S) in [0, 1], S a multiple of 16 -> (B, out_dim, S/4, S/4) unit features."""
        return self.features_and_viewpoint(images)[0]

    def features_and_viewpoint(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """images (B, 3, S, S) -> ((B, out_dim, S/4, S/4) unit features, (B, bins) viewpoint logits:
        where the camera stands about the object's up, azimuth and elevation bins (:func:`split_viewpoint`))."""
        if images.ndim != 4 or images.shape[1] != 3 or images.shape[-1] % 16 or images.shape[-2] % 16:
            raise ValueError(f"images: expected (B, 3, H, W) with H, W multiples of 16, got {tuple(images.shape)}")
        if self.encoder_name == "scratch":
            c1 = self.stage1(self.stem((images - self.mean) / self.std))
            c2 = self.stage2(c1)
            c3 = self.stage3(c2)
        else:
            c1, c2, c3 = self.encoder(images)
        c3 = self.context(c3)
        x = self.lateral[2](c3)
        x = F.interpolate(x, size=c2.shape[-2:], mode="bilinear", align_corners=False) + self.lateral[1](c2)
        x = F.interpolate(x, size=c1.shape[-2:], mode="bilinear", align_corners=False) + self.lateral[0](c1)
        return F.normalize(self.smooth(x), dim=1), self.viewpoint(c3.mean((2, 3)))


def output_grid(image_size: int) -> int:
    """Cells per side of the network's output for a square input of ``image_size`` px."""
    return image_size // STRIDE
