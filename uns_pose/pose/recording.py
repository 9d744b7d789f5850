"""rerun recordings of training runs: the :class:`uns_pose.pose.train.TrainLogger` that `train` and the viewer record with."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uns_pose.features.pca import pca_colors


class RerunTrainLogger:
    """Scalars per step, sample images with projected vertices coloured by their predicted
    correspondence, the template coloured by a PCA of its vertex features, metrics per epoch."""

    def __init__(self, path: Path, application: str = "uns_pose_train"):
        import rerun as rr

        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(application)
        self.rec.save(str(self.path))
        self.vertex_colors = None  # set by template(), which the training loop logs before its first step

    def scalar(self, name: str, step: int, value: float) -> None:
        self.rec.set_time("step" if name.startswith("train/") else "epoch", sequence=int(step))
        self.rec.log(name, self.rr.Scalars(float(value)))

    def sample(self, step: int, image: np.ndarray, uv: np.ndarray, vertex_ids: np.ndarray) -> None:
        self.rec.set_time("step", sequence=int(step))
        self.rec.log("samples/image", self.rr.Image(image))
        self.rec.log("samples/image/correspondences", self.rr.Points2D(uv, colors=self.vertex_colors[vertex_ids], radii=1.5))

    def template(self, step: int, vertices: np.ndarray, faces: np.ndarray, vertex_features: np.ndarray) -> None:
        self.vertex_colors = pca_colors(vertex_features)
        self.rec.set_time("step", sequence=int(step))
        self.rec.log("template/mesh", self.rr.Mesh3D(vertex_positions=vertices.astype(np.float32), triangle_indices=faces.astype(np.uint32),
                                                     vertex_colors=self.vertex_colors))

    def progress(self, done: int, total: int, epoch: int, epochs: int) -> None:
        pass  # the step counter is the recording's timeline already

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
