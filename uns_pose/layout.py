"""Where every stage writes: one typed object per category's output folder, used by the stages,
the CLI and the viewer so that no path is spelled twice.

```
OUT/<category>/
    filter.json                      prepare: every video's verdict, rule values, errors
    prepare_config.json              prepare (CLI): the resolved config
    <sequence>/mesh.ply              prepare: the coarse mesh, the video's world frame
    <sequence>/points_clean.ply      prepare: the cleaned points it was built from
    <sequence>/prepare.json          prepare: stats and the cache key
    <sequence>/neural_mesh.npz       align: vertex view features (cache)
    <sequence>/neural_mesh.key       align: that cache's key
    alignment/summary.json           align: reference, variants, every pairwise transform, cache key
    alignment/<sequence>.json        align: ZSP-style record per video (or its failure)
    alignment/<sequence>.ply         align: the mesh in the canonical frame
    alignment/overrides.json         the viewer (or a user): forced reference, videos marked failed
    alignment/align_config.json      align (CLI): the resolved config
    pose/model.pt                    train: the pose model checkpoint
    pose/train_config.json           train: its cache key and config
    pose/train.rrd                   train: the rerun recording
    exports/                         the viewer's exports
```
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class CategoryLayout:
    """The output folder ``out / category`` and every file in it."""

    out: Path
    category: str

    @property
    def root(self) -> Path:
        return Path(self.out) / self.category

    # prepare
    @property
    def filter_report(self) -> Path:
        return self.root / "filter.json"

    @property
    def prepare_config(self) -> Path:
        return self.root / "prepare_config.json"

    def video_dir(self, sequence: str) -> Path:
        return self.root / sequence

    def mesh(self, sequence: str) -> Path:
        """The coarse mesh in the video's world frame."""
        return self.video_dir(sequence) / "mesh.ply"

    def points_clean(self, sequence: str) -> Path:
        return self.video_dir(sequence) / "points_clean.ply"

    def prepare_record(self, sequence: str) -> Path:
        return self.video_dir(sequence) / "prepare.json"

    # align
    def neural_mesh(self, sequence: str) -> Path:
        return self.video_dir(sequence) / "neural_mesh.npz"

    def neural_mesh_key(self, sequence: str) -> Path:
        return self.video_dir(sequence) / "neural_mesh.key"

    @property
    def alignment_dir(self) -> Path:
        return self.root / "alignment"

    @property
    def alignment_summary(self) -> Path:
        return self.alignment_dir / "summary.json"

    def alignment_record(self, sequence: str) -> Path:
        return self.alignment_dir / f"{sequence}.json"

    def canonical_mesh(self, sequence: str) -> Path:
        """The video's mesh mapped into the canonical frame."""
        return self.alignment_dir / f"{sequence}.ply"

    def pair_record(self, source: str, reference: str) -> Path:
        """The results of one pair's alignments (per alpha, tau): what a resumed ``align`` reuses."""
        return self.alignment_dir / "pairs" / f"{source}__{reference}.json"

    @property
    def overrides(self) -> Path:
        return self.alignment_dir / "overrides.json"

    @property
    def align_config(self) -> Path:
        return self.alignment_dir / "align_config.json"

    # train
    @property
    def pose_dir(self) -> Path:
        return self.root / "pose"

    @property
    def pose_model(self) -> Path:
        return self.pose_dir / "model.pt"

    @property
    def train_record(self) -> Path:
        return self.pose_dir / "train_config.json"

    @property
    def train_state(self) -> Path:
        """The training run's state after its last finished epoch (removed when the model is saved)."""
        return self.pose_dir / "train_state.pt"

    @property
    def train_recording(self) -> Path:
        return self.pose_dir / "train.rrd"

    # viewer
    @property
    def exports_dir(self) -> Path:
        return self.root / "exports"


@dataclass(frozen=True)
class DataLayout:
    """A data root: CO3D's layout (``<category>/<sequence>/``) plus, where it has them, the
    evaluation-only files this project reads beside it. Only evaluation code and the generator open
    the label paths.

    ```
    DATA/<category>/frame_annotations.jgz, sequence_annotations.jgz, <sequence>/...   CO3D
    DATA/labels/<category>/<sequence>.json       ZSP-style alignment labels
    DATA/labels/<category>/wild/<stem>.json      single-image pose labels
    DATA/wild/<category>/<stem>.jpg              in-the-wild test images
    ```
    """

    root: Path

    @property
    def labels(self) -> Path:
        """The label root (``read_zsp_labels`` / ``read_sample_labels`` take it)."""
        return Path(self.root) / "labels"

    def category_labels(self, category: str) -> Path:
        return self.labels / category

    def wild_labels(self, category: str) -> Path:
        return self.category_labels(category) / "wild"

    def wild_images(self, category: str) -> Path:
        return Path(self.root) / "wild" / category
