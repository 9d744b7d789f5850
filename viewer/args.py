"""The options of ``python -m viewer``: every option of ``train`` (and so of ``align``), and the page's own."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from uns_pose.pose.stage import TrainStageConfig


@dataclass(frozen=True)
class ViewerArgs(TrainStageConfig):
    """Inspect a category's alignment and single-image poses in the browser. Every option of
    ``train`` (and so of ``align``) applies; an OUT that holds an alignment or a pose model is shown
    as it is, whatever settings made it (``--force`` recomputes them with this command's)."""

    host: str = "127.0.0.1"
    """Interface to bind (127.0.0.1: this machine only)."""
    port: int = 8080
    """Port; if busy, the next free one is used and printed."""
    images: Path | None = None
    """Test images of the pose view (default: DATA/wild/CATEGORY when it exists)."""
    labels: Path | None = None
    """Ground-truth labels, shown beside the method's output only (default: DATA/labels when it exists)."""
    pose: bool = True
    """Train (first launch) and show the pose model; ``--no-pose`` shows the alignment view alone."""

    def stage_config(self) -> TrainStageConfig:
        """The ``train`` configuration these options amount to (what keys the caches)."""
        return TrainStageConfig(**{name: getattr(self, name) for name in TrainStageConfig.__dataclass_fields__})
