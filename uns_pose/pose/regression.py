"""Regression baselines: a 6D rotation head (Zhou et al. 2019) on the same frozen backbone (and
stem), or on the same learned dense network, trained on the same frames and canonical cameras."""

from __future__ import annotations

import numpy as np
import roma
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from uns_pose.geometry.transforms import rotation_of
from uns_pose.pose.config import PoseTrainConfig
from uns_pose.pose.data import TrainingFrames
from uns_pose.pose.model import Bottleneck, ImageStem
from uns_pose.pose.network import DenseFeatureNet
from uns_pose.pose.train import augmented_batch, cosine_schedule, make_batch, set_lr


class RotationRegressor(nn.Module):
    """Backbone features (B, D, g, g) [+ image] -> camera_from_canonical rotations (B, 3, 3)."""

    def __init__(self, backbone_dim: int, *, use_stem: bool):
        super().__init__()
        self.stem = ImageStem() if use_stem else None
        self.block = Bottleneck(backbone_dim + (64 if use_stem else 0), 512)
        self.fc = nn.Sequential(nn.Linear(512, 256), nn.ReLU(), nn.Linear(256, 6))

    def forward(self, features: torch.Tensor, images: torch.Tensor | None = None) -> torch.Tensor:
        x = features
        if self.stem is not None:
            x = torch.cat([x, self.stem(images, features.shape[-1])], 1)
        x = self.block(x).mean((2, 3))
        six = self.fc(x).reshape(-1, 3, 2)
        return roma.special_gramschmidt(six)


def train_regressor(frames: TrainingFrames, backbone_dim: int, use_stem: bool, config: PoseTrainConfig = PoseTrainConfig(),
                    *, progress: bool = True) -> RotationRegressor:
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = RotationRegressor(backbone_dim, use_stem=use_stem)
    head = config.frozen
    opt = torch.optim.Adam(model.parameters(), lr=head.lr, weight_decay=head.weight_decay)
    targets = torch.tensor(rotation_of(frames.camera_from_canonical), dtype=torch.float32)
    n = len(frames.K)
    for epoch in tqdm(range(head.epochs), desc="regression baseline", unit="epoch", disable=not progress):
        model.train()
        order = rng.permutation(n)
        for i in range(0, n, head.batch_size):
            index = order[i : i + head.batch_size]
            batch = make_batch(frames, index, rng, config)
            R = model(batch.features, batch.images if use_stem else None)
            loss = F.mse_loss(R, targets[index])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return model.eval()


class LearnedRotationRegressor(nn.Module):
    """The learned dense network (:class:`DenseFeatureNet`, from scratch) pooled into a 6D rotation
    head: images (B, 3, S, S) in [0, 1] -> camera_from_canonical rotations (B, 3, 3)."""

    def __init__(self):
        super().__init__()
        self.net = DenseFeatureNet()
        self.fc = nn.Sequential(nn.Linear(self.net.out_dim, 256), nn.ReLU(), nn.Linear(256, 6))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        six = self.fc(self.net(images).mean((2, 3))).reshape(-1, 3, 2)
        return roma.special_gramschmidt(six)


def train_learned_regressor(frames, config: PoseTrainConfig = PoseTrainConfig(), *, progress: bool = True) -> LearnedRotationRegressor:
    """The regression twin of :func:`uns_pose.pose.train.train_learned_model`: the same augmented
    context frames (:class:`uns_pose.pose.augment.ContextFrames`), schedule and epochs."""
    learned = config.learned
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = LearnedRotationRegressor()
    opt = torch.optim.AdamW(model.parameters(), lr=learned.lr, weight_decay=learned.weight_decay)
    n = len(frames)
    per_epoch, epochs = learned.batches_per_epoch(n), learned.epochs_for(n)
    total, warmup = per_epoch * epochs, max(1, int(per_epoch * learned.warmup_epochs))
    step = 0
    for _ in tqdm(range(epochs), desc="regression baseline (learned network)", unit="epoch", disable=not progress):
        model.train()
        order = rng.permutation(n)
        for i in range(0, n, learned.batch_size):
            batch = augmented_batch(frames, order[i : i + learned.batch_size], rng, learned.augment, config.crop_size("learned"))
            targets = torch.tensor(rotation_of(batch.camera_from_canonical.double().numpy()), dtype=torch.float32)
            set_lr(opt, learned.lr * cosine_schedule(step, total, warmup))
            loss = F.mse_loss(model(batch.images), targets)
            opt.zero_grad()
            loss.backward()
            opt.step()
            step += 1
    return model.eval()
