"""The neural-mesh pose model (paper §3.3): a frozen backbone's features (+ a small trainable CNN
stem on the image when the backbone is the offline descriptor), three ResNet bottleneck blocks
[512, 512, 128] with x2 upsampling before the last, unit 128-d features; one learned feature per
template vertex and learned background features; the vMF cross-entropy at a temperature (PoseTrainConfig.temperature).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from uns_pose.pose.network import DenseFeatureNet, Encoder, output_grid


class Bottleneck(nn.Module):
    """ResNet bottleneck (1x1 -> 3x3 -> 1x1, width out/4) with a projection shortcut."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        mid = max(out_channels // 4, 16)
        self.conv1 = nn.Conv2d(in_channels, mid, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(mid)
        self.conv2 = nn.Conv2d(mid, mid, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(mid)
        self.conv3 = nn.Conv2d(mid, out_channels, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out_channels)
        self.shortcut = nn.Identity() if in_channels == out_channels else nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 1, bias=False), nn.BatchNorm2d(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        y = F.relu(self.bn2(self.conv2(y)))
        return F.relu(self.bn3(self.conv3(y)) + self.shortcut(x))


class ImageStem(nn.Module):
    """Trainable CNN on the image (stride 8, then resized to the backbone grid): lets the head learn
    from pixels when the frozen features are hand-crafted."""

    def __init__(self, channels: int = 64):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, 32, 3, stride=2, padding=1), nn.BatchNorm2d(32), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.BatchNorm2d(64), nn.ReLU(),
            nn.Conv2d(64, channels, 3, stride=2, padding=1), nn.BatchNorm2d(channels), nn.ReLU(),
        )

    def forward(self, images: torch.Tensor, grid: int) -> torch.Tensor:
        """images (B, 3, S, S) in [0, 1] -> (B, C, grid, grid)."""
        return F.adaptive_avg_pool2d(self.net(images), grid)


class PoseHead(nn.Module):
    """Backbone features (B, D, g, g) [+ image] -> unit features (B, 128, 2g, 2g)."""

    def __init__(self, backbone_dim: int, *, use_stem: bool, widths: tuple[int, int, int] = (512, 512, 128)):
        super().__init__()
        self.stem = ImageStem() if use_stem else None
        in_channels = backbone_dim + (64 if use_stem else 0)
        self.block1 = Bottleneck(in_channels, widths[0])
        self.block2 = Bottleneck(widths[0], widths[1])
        self.block3 = Bottleneck(widths[1], widths[2])
        self.out_dim = widths[2]

    def forward(self, features: torch.Tensor, images: torch.Tensor | None = None) -> torch.Tensor:
        x = features
        if self.stem is not None:
            x = torch.cat([x, self.stem(images, features.shape[-1])], 1)
        x = self.block2(self.block1(x))
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
        return F.normalize(self.block3(x), dim=1)


class NeuralMeshPoseModel(nn.Module):
    """Head + template vertex features (V, 128) + background features (Nb, 128).

    As in NeMo, the vertex and background features are a memory learned by momentum: after each
    step a vertex's feature moves towards the mean of the pixel features that saw it, and each
    background feature towards the clutter pixels nearest to it; only the head gets gradients."""

    def __init__(self, backbone_dim: int, num_vertices: int, *, use_stem: bool, num_background: int = 32, momentum: float = 0.9,
                 learned: bool = False, encoder: Encoder = "scratch", pretrained: bool = True):
        super().__init__()
        # ``learned``: the whole feature network is trained on images (no backbone features), its
        # encoder ``encoder`` (from ImageNet weights when ``pretrained``; a checkpoint brings its own).
        self.head = DenseFeatureNet(encoder=encoder, pretrained=pretrained) if learned else PoseHead(backbone_dim, use_stem=use_stem)
        self.momentum = momentum
        self.register_buffer("vertex_features", F.normalize(torch.randn(num_vertices, self.head.out_dim), dim=1))
        self.register_buffer("background_features", F.normalize(torch.randn(num_background, self.head.out_dim), dim=1))
        # Whether training fitted the learned network's viewpoint head (an untrained one is no prior).
        self.register_buffer("viewpoint_trained", torch.tensor(False))

    @property
    def learned(self) -> bool:
        """True when the pixel features come from the learned network on the images alone."""
        return isinstance(self.head, DenseFeatureNet)

    def normalized_memory(self) -> tuple[torch.Tensor, torch.Tensor]:
        return F.normalize(self.vertex_features, dim=1), F.normalize(self.background_features, dim=1)

    @torch.no_grad()
    def update_memory(self, pixel_features: torch.Tensor, targets: torch.Tensor, background_pixels: torch.Tensor | None) -> None:
        """Momentum update from (P, C) pixel features of vertices ``targets`` (P,) and (Pb, C) clutter."""
        V, C = self.vertex_features.shape
        sums = pixel_features.new_zeros(V, C).index_add_(0, targets, pixel_features.detach())
        counts = pixel_features.new_zeros(V).index_add_(0, targets, pixel_features.new_ones(len(targets)))
        seen = counts > 0
        mean = sums[seen] / counts[seen, None]
        self.vertex_features[seen] = F.normalize(self.momentum * self.vertex_features[seen] + (1 - self.momentum) * mean, dim=1)
        if background_pixels is not None and len(background_pixels):
            bg = background_pixels.detach()
            nearest = (bg @ self.background_features.T).argmax(1)
            B = len(self.background_features)
            sums = bg.new_zeros(B, C).index_add_(0, nearest, bg)
            counts = bg.new_zeros(B).index_add_(0, nearest, bg.new_ones(len(bg)))
            hit = counts > 0
            self.background_features[hit] = F.normalize(self.momentum * self.background_features[hit]
                                                        + (1 - self.momentum) * sums[hit] / counts[hit, None], dim=1)

    def forward(self, features: torch.Tensor | None, images: torch.Tensor | None = None) -> torch.Tensor:
        """Unit pixel features (B, C, G, G) from backbone features (B, D, g, g) [+ images (B, 3, S, S)
        in [0, 1]], or from the images alone when the network is ``learned``."""
        return self.head(images) if self.learned else self.head(features, images)

    def features_and_viewpoint(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C, G, G) unit features of images (B, 3, S, S) in [0, 1] and (B, bins) azimuth logits
        (learned network only: the frozen head has no viewpoint output)."""
        if not self.learned:
            raise ValueError("features_and_viewpoint: only the learned network has a viewpoint head")
        return self.head.features_and_viewpoint(images)

    def output_grid(self, image_size: int) -> int:
        """G for a square input of ``image_size`` px: S / 4 (learned) or 2 S / 14 (backbone + head)."""
        return output_grid(image_size) if self.learned else 2 * image_size // 14


class _MemoryCrossEntropy(torch.autograd.Function):
    """Mean cross-entropy of pixel features against a fixed bank, its gradient computed in the forward.

    The bank (vertex memories, background memories, clutter queue) takes no gradient, so the
    gradient of the pixels is ``(softmax - onehot) @ bank / P``: computing it row block by row block,
    while each block of logits is still in cache, replaces the autograd graph's four passes over
    the whole (P, N) logits (2-3x faster at P = 4000, N = 3600 on a 2-core CPU)."""

    @staticmethod
    def forward(ctx, pixels: torch.Tensor, targets: torch.Tensor, bank: torch.Tensor, blocked: torch.Tensor) -> torch.Tensor:
        """pixels (P, C); targets (P,) in [0, V); bank (N, C) with 1 / T folded in; blocked (V, V) bool,
        True where column j of row target i is left out of the denominator (the first V columns)."""
        P, V = len(pixels), blocked.shape[1]
        rows = max(1, (1 << 20) // max(len(bank), 1))  # about 4 MB of float32 logits per block
        total = pixels.new_zeros(())
        grad = torch.empty_like(pixels)
        for start in range(0, P, rows):
            t = targets[start : start + rows]
            logits = pixels[start : start + rows] @ bank.T
            logits[:, :V].masked_fill_(blocked[t], float("-inf"))
            picked = logits.gather(1, t[:, None])
            peak = logits.amax(1, keepdim=True)
            probs = logits.sub_(peak).exp_()
            norm = probs.sum(1, keepdim=True)
            total += (peak + norm.log() - picked).sum()
            probs.div_(norm)
            probs[torch.arange(len(t)), t] -= 1.0
            torch.matmul(probs, bank, out=grad[start : start + rows])
        ctx.save_for_backward(grad / P)
        return total / P

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor):
        (grad,) = ctx.saved_tensors
        return grad * grad_output, None, None, None


def memory_cross_entropy(pixels: torch.Tensor, targets: torch.Tensor, bank: torch.Tensor, blocked: torch.Tensor) -> torch.Tensor:
    """``F.cross_entropy(pixels @ bank.T, targets)`` with ``blocked[targets]`` masked out of the first
    V columns, as a scalar; pixels (P, C), targets (P,), bank (N, C), blocked (V, V) bool. Fused
    (:class:`_MemoryCrossEntropy`) when the bank takes no gradient, through autograd otherwise."""
    if not bank.requires_grad:
        return _MemoryCrossEntropy.apply(pixels, targets, bank, blocked)
    logits = pixels @ bank.T
    logits[:, : blocked.shape[1]].masked_fill_(blocked[targets], float("-inf"))  # in place: the product's output is not saved
    return F.cross_entropy(logits, targets)


def vmf_loss(pixel_features: torch.Tensor, targets: torch.Tensor, vertex_features: torch.Tensor, background_features: torch.Tensor,
             neighbour_mask: torch.Tensor, temperature: float, queue: torch.Tensor | None = None,
             background_pixels: torch.Tensor | None = None) -> torch.Tensor:
    """vMF contrastive cross-entropy (NeMo / paper L_train).

    Args:
        pixel_features: (P, C) unit features at the projections of visible vertices.
        targets: (P,) their vertex ids.
        vertex_features: (V, C) unit; background_features: (Nb, C) unit.
        neighbour_mask: (V, V) bool, True where vertex j is too close to vertex i to be a negative
            (the diagonal must be False: the positive is kept).
        temperature: the vMF temperature (``PoseTrainConfig.temperature``).
        queue: (Q, C) unit background features of earlier batches, extra negatives.
        background_pixels: (Pb, C) unit features of pixels outside the object, which must prefer a
            background feature over every vertex.
    Returns:
        scalar loss.
    """
    negatives = [background_features] + ([queue] if queue is not None and len(queue) else [])
    # 1 / T on the small side: P reaches 6000 and the columns 3600.
    loss = memory_cross_entropy(pixel_features, targets, torch.cat([vertex_features, *negatives]) / temperature, neighbour_mask)
    if background_pixels is not None and len(background_pixels):
        v = background_pixels @ (vertex_features / temperature).T
        b = background_pixels @ (background_features / temperature).T
        # -log( sum_b exp(b) / (sum_b exp(b) + sum_v exp(v)) )
        loss = loss + (torch.logsumexp(torch.cat([v, b], 1), 1) - torch.logsumexp(b, 1)).mean()
    return loss
