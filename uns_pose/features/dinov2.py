"""DINOv2 ViT-S/14 and ViT-B/14, without and with registers, with the official state-dict key
names and semantics.

The module mirrors the official ``DinoVisionTransformer``: patch embedding, class token, learned
position embedding for the 518 px pre-training grid (37 x 37) resized bicubically — with the
``(n + 0.1) / 37`` scale factor for the original models, to the exact size with antialiasing for
the models with registers (the official hub's ``interpolate_offset=0.0``,
``interpolate_antialias=True``) — then, for those, 4 register tokens without position embedding
between the class token and the patches, pre-norm blocks with LayerScale, and a final LayerNorm.
:meth:`DinoV2.patch_features` returns the normalised patch tokens (``x_norm_patchtokens``) as a
(B, D, H/14, W/14) map. Registers absorb the high-norm artefact tokens the original models put on
background patches, which is what dense matching wants.
"""

from __future__ import annotations

import os
import sys
import urllib.request
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from uns_pose.errors import UnsPoseError
from uns_pose.io import load_tensors

_ORIGINAL = {"registers": 0, "interpolate_offset": 0.1, "interpolate_antialias": False}
_WITH_REGISTERS = {"registers": 4, "interpolate_offset": 0.0, "interpolate_antialias": True}
ARCHS = {
    "dinov2_s": {"embed_dim": 384, "depth": 12, "num_heads": 6, "file": "dinov2_vits14_pretrain.pth", "url_dir": "dinov2_vits14",
                 "megabytes": 88, **_ORIGINAL},
    "dinov2_b": {"embed_dim": 768, "depth": 12, "num_heads": 12, "file": "dinov2_vitb14_pretrain.pth", "url_dir": "dinov2_vitb14",
                 "megabytes": 346, **_ORIGINAL},
    "dinov2_s_reg": {"embed_dim": 384, "depth": 12, "num_heads": 6, "file": "dinov2_vits14_reg4_pretrain.pth", "url_dir": "dinov2_vits14",
                     "megabytes": 88, **_WITH_REGISTERS},
    "dinov2_b_reg": {"embed_dim": 768, "depth": 12, "num_heads": 12, "file": "dinov2_vitb14_reg4_pretrain.pth",
                     "url_dir": "dinov2_vitb14", "megabytes": 347, **_WITH_REGISTERS},
}
OFFICIAL_URL = "https://dl.fbaipublicfiles.com/dinov2/{url_dir}/{file}"
PATCH = 14
PRETRAIN_GRID = 37
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class PatchEmbed(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=PATCH, stride=PATCH)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class LayerScale(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), 1e-5))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Attention(nn.Module):
    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, dim * 3)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, N, C = x.shape
        q, k, v = self.qkv(x).reshape(B, N, 3, self.num_heads, C // self.num_heads).permute(2, 0, 3, 1, 4)
        x = F.scaled_dot_product_attention(q, k, v)
        return self.proj(x.transpose(1, 2).reshape(B, N, C))


class Mlp(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, 4 * dim)
        self.fc2 = nn.Linear(4 * dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class Block(nn.Module):
    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, num_heads)
        self.ls1 = LayerScale(dim)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim)
        self.ls2 = LayerScale(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class DinoV2(nn.Module):
    """A DINOv2 ViT/14 backbone (``arch``: ``dinov2_s`` or ``dinov2_b``) with official key names."""

    def __init__(self, arch: str = "dinov2_s"):
        super().__init__()
        if arch not in ARCHS:
            raise UnsPoseError(f"backbone {arch!r}: expected one of {', '.join(ARCHS)}")
        spec = ARCHS[arch]
        dim = spec["embed_dim"]
        self.arch = arch
        self.embed_dim = dim
        self.num_registers = spec["registers"]
        self.interpolate_offset, self.interpolate_antialias = spec["interpolate_offset"], spec["interpolate_antialias"]
        self.patch_embed = PatchEmbed(dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + PRETRAIN_GRID**2, dim))
        if self.num_registers:
            self.register_tokens = nn.Parameter(torch.zeros(1, self.num_registers, dim))
        self.mask_token = nn.Parameter(torch.zeros(1, dim))
        self.blocks = nn.ModuleList(Block(dim, spec["num_heads"]) for _ in range(spec["depth"]))
        self.norm = nn.LayerNorm(dim, eps=1e-6)

    def interpolate_pos_encoding(self, h_patches: int, w_patches: int) -> torch.Tensor:
        """(1, 1 + h*w, D) position embedding for a grid of h x w patches (official resize)."""
        if h_patches == w_patches == PRETRAIN_GRID:
            return self.pos_embed
        cls_pos, patch_pos = self.pos_embed[:, :1], self.pos_embed[:, 1:]
        grid = patch_pos.reshape(1, PRETRAIN_GRID, PRETRAIN_GRID, -1).permute(0, 3, 1, 2)
        offset = self.interpolate_offset
        size = {"scale_factor": ((h_patches + offset) / PRETRAIN_GRID, (w_patches + offset) / PRETRAIN_GRID)} if offset else {
            "size": (h_patches, w_patches)}
        grid = F.interpolate(grid.float(), mode="bicubic", antialias=self.interpolate_antialias, **size)
        assert grid.shape[-2:] == (h_patches, w_patches)
        return torch.cat([cls_pos, grid.permute(0, 2, 3, 1).reshape(1, h_patches * w_patches, -1).to(cls_pos.dtype)], 1)

    def forward_tokens(self, images: torch.Tensor) -> torch.Tensor:
        """Normalised tokens (B, 1 + R + N, D) of ImageNet-normalised images (B, 3, H, W), H, W multiples
        of 14: the class token, the R registers (none for the original models), the N patches."""
        B, _, H, W = images.shape
        if H % PATCH or W % PATCH:
            raise UnsPoseError(f"image size {H}x{W}: expected multiples of {PATCH}")
        x = self.patch_embed(images)
        x = torch.cat([self.cls_token.expand(B, -1, -1), x], 1) + self.interpolate_pos_encoding(H // PATCH, W // PATCH)
        if self.num_registers:  # after the position embedding: registers have none
            x = torch.cat([x[:, :1], self.register_tokens.expand(B, -1, -1), x[:, 1:]], 1)
        for block in self.blocks:
            x = block(x)
        return self.norm(x)

    def patch_features(self, images: torch.Tensor) -> torch.Tensor:
        """(B, D, H/14, W/14) normalised patch tokens of images (B, 3, H, W) in [0, 1]."""
        B, _, H, W = images.shape
        mean = images.new_tensor(IMAGENET_MEAN)[:, None, None]
        std = images.new_tensor(IMAGENET_STD)[:, None, None]
        tokens = self.forward_tokens((images - mean) / std)[:, 1 + self.num_registers:]
        return tokens.transpose(1, 2).reshape(B, self.embed_dim, H // PATCH, W // PATCH)


def weights_sources(arch: str) -> tuple[Path, str]:
    """(the torch hub cache file, the official URL) where ``arch``'s checkpoint is looked for, in that order."""
    spec = ARCHS[arch]
    return Path(torch.hub.get_dir()) / "checkpoints" / spec["file"], OFFICIAL_URL.format(**spec)


def find_weights(arch: str, weights: Path | None = None, *, notify=lambda msg: print(msg, file=sys.stderr)) -> Path | None:
    """Where the official checkpoint is: ``weights`` if given (must exist), else the torch hub
    cache, else — on a connected machine, unless ``UNS_POSE_OFFLINE`` is set — the official URL,
    downloaded into the hub cache (one line says so, with the size). None if none can be had."""
    spec = ARCHS[arch]
    if weights is not None:
        if not Path(weights).is_file():
            raise UnsPoseError(f"{weights}: DINOv2 weights file is missing (expected {spec['file']})")
        return Path(weights)
    cached, url = weights_sources(arch)
    if cached.is_file():
        return cached
    if os.environ.get("UNS_POSE_OFFLINE"):
        return None
    try:  # a 10 s probe first: offline machines learn it fast and print nothing of torch's
        urllib.request.urlopen(urllib.request.Request(url, method="HEAD"), timeout=10).close()
    except Exception:  # no network, DNS failure, HTTP error: the caller falls back
        return None
    notify(f"downloading the {arch} weights ({spec['megabytes']} MB) from {url} to {cached}")
    cached.parent.mkdir(parents=True, exist_ok=True)
    try:
        torch.hub.download_url_to_file(url, str(cached), progress=True)  # through a temporary file, then renamed
    except Exception as exc:
        raise UnsPoseError(f"{url}: download failed ({type(exc).__name__}); retry, or put {spec['file']} in {cached.parent}") from None
    return cached


def load_dinov2(arch: str, source: Path | dict) -> DinoV2:
    """A DinoV2 with the official weights loaded strictly (``weights_only``)."""
    model = DinoV2(arch)
    try:
        state = source if isinstance(source, dict) else load_tensors(source)
    except Exception as exc:
        expected = ARCHS[arch]["file"]
        raise UnsPoseError(f"{source}: cannot load DINOv2 weights ({type(exc).__name__}); expected the official {expected}") from None
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        where = source if not isinstance(source, dict) else "state dict"
        raise UnsPoseError(f"{where}: not an official {arch} checkpoint ({first})") from None
    return model.eval()


__all__ = ["DinoV2", "find_weights", "load_dinov2", "weights_sources"]
