"""Pose-model checkpoints: tensors, numbers and strings only, so they load with ``weights_only``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from uns_pose.errors import UnsPoseError
from uns_pose.features.backbone import FeatureConfig
from uns_pose.io import load_tensors, save_tensors
from uns_pose.pose.config import PoseTrainConfig
from uns_pose.pose.model import NeuralMeshPoseModel
from uns_pose.pose.presence import AppearanceBank
from uns_pose.pose.template import Template

FORMAT = "uns_pose.pose/4"
"""/2: the learned network has a global-context block; /3: and a viewpoint head; /4: its decoder's
smoothing convolution is depthwise-separable."""


@dataclass(frozen=True, kw_only=True)
class PoseCheckpoint:
    model: NeuralMeshPoseModel
    template: Template
    backbone: str
    backbone_dim: int
    use_stem: bool
    image_size: int
    category: str
    train_config: dict
    presence: AppearanceBank | None = None
    """The training frames' appearance, which says whether an image holds the category at all
    (:mod:`uns_pose.pose.presence`); None for a model trained without it."""

    @property
    def crop_margin(self) -> float:
        """Crop side / the object's box side of the frames it was trained on (``--features.crop-margin``)."""
        return float(self.train_config.get("crop_margin", FeatureConfig.crop_margin))

    @property
    def temperature(self) -> float:
        """The vMF temperature it was trained with, which inference scores with."""
        return float(self.train_config.get("temperature", PoseTrainConfig.temperature))


def learned_backbone(encoder: str) -> str:
    """The checkpoint's ``backbone`` of a learned network: ``learned`` (from scratch) or ``learned_<encoder>``."""
    return "learned" if encoder == "scratch" else f"learned_{encoder}"


def learned_encoder(backbone: str) -> str | None:
    """The encoder of a checkpoint's learned network (``scratch``, ``efficientnet_lite0``), None for the frozen head."""
    if backbone == "learned":
        return "scratch"
    return backbone.removeprefix("learned_") if backbone.startswith("learned_") else None


def save_checkpoint(path: Path, ckpt: PoseCheckpoint) -> None:
    t = ckpt.template
    payload = {
        "format": FORMAT,
        "state_dict": {k: v.detach().cpu() for k, v in ckpt.model.state_dict().items()},  # loads on any machine
        "template": {"vertices": torch.tensor(t.vertices), "faces": torch.tensor(t.faces), "up": torch.tensor(t.up),
                     "center": torch.tensor(t.center), "diameter": float(t.diameter), "reference": t.reference},
        "backbone": ckpt.backbone, "backbone_dim": int(ckpt.backbone_dim), "use_stem": bool(ckpt.use_stem),
        "image_size": int(ckpt.image_size), "category": ckpt.category, "train_config": ckpt.train_config,
        "presence": None if ckpt.presence is None else ckpt.presence.to_payload(),
    }
    save_tensors(Path(path), payload)


def load_checkpoint(path: Path) -> PoseCheckpoint:
    path = Path(path)
    if not path.is_file():
        raise UnsPoseError(f"{path}: checkpoint is missing; train first (python -m uns_pose train --category ...)")
    try:
        payload = load_tensors(path)
    except Exception as exc:
        raise UnsPoseError(f"{path}: cannot load checkpoint ({type(exc).__name__}); expected a uns_pose pose checkpoint") from None
    found = payload.get("format") if isinstance(payload, dict) else None
    if isinstance(found, str) and found.startswith("uns_pose.pose/") and found != FORMAT:
        raise UnsPoseError(f"{path}: a pose checkpoint of an older network ({found!r}; this version reads {FORMAT!r}); "
                           "train again (python -m uns_pose train --category ...)")
    if found != FORMAT:
        raise UnsPoseError(f"{path}: not a uns_pose pose checkpoint (expected format {FORMAT!r})")
    tp = payload["template"]
    template = Template(
        tp["vertices"].numpy().astype(np.float64),
        tp["faces"].numpy().astype(np.int64),
        tp["up"].numpy().astype(np.float64),
        tp["center"].numpy().astype(np.float64),
        float(tp["diameter"]),
        str(tp["reference"]),
    )
    learned = learned_encoder(payload["backbone"])
    model = NeuralMeshPoseModel(payload["backbone_dim"], len(template.vertices), use_stem=payload["use_stem"],
                                learned=learned is not None, encoder=learned or "scratch", pretrained=False)
    try:
        model.load_state_dict(payload["state_dict"], strict=True)
    except RuntimeError as exc:
        raise UnsPoseError(f"{path}: checkpoint does not match the model ({str(exc).splitlines()[0]})") from None
    presence = None
    if payload.get("presence") is not None:
        try:
            presence = AppearanceBank.from_payload(payload["presence"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise UnsPoseError(f"{path}: its appearance bank does not load ({type(exc).__name__}: {exc}); "
                               "train again (python -m uns_pose train --category ...)") from None
    return PoseCheckpoint(model=model.eval(), template=template, backbone=payload["backbone"], backbone_dim=payload["backbone_dim"],
                          use_stem=payload["use_stem"], image_size=payload["image_size"], category=payload["category"],
                          train_config=payload["train_config"], presence=presence)
