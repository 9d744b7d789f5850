"""``python -m viewer --category car``: run the missing stages (prepare -> align -> train, all
cached), then serve the inspector and print its URL."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import tyro

from uns_pose.devices import DeviceName
from uns_pose.errors import UnsPoseError
from uns_pose.features.backbone import Backbone
from uns_pose.pose.config import PoseTrainConfig


@dataclass(frozen=True)
class ViewerArgs:
    """Inspect a category's alignment and single-image poses in the browser."""

    category: str = "car"
    data: Path = Path("sample_data")
    """A CO3D-layout root."""
    out: Path = Path("outputs")
    """Where the stages write (and find) their caches."""
    host: str = "127.0.0.1"
    """Interface to bind (127.0.0.1: this machine only)."""
    port: int = 8080
    """Port; if busy, the next free one is used and printed."""
    features: Backbone = "auto"
    """``dinov2_s``, ``dinov2_b``, ``dinov2_s_reg``, ``dinov2_b_reg`` (with registers), ``imagenet`` (a CNN whose ImageNet
    weights a PyPI wheel ships), ``offline`` or ``auto`` (DINOv2-S when its weights can be had, else the CNN, else offline)."""
    device: DeviceName = "auto"
    """Where the stages' tensors live (the backbone, pair solving, training, the pose view): CUDA when present."""
    images: Path | None = None
    """Test images of the pose view (default: DATA/wild/CATEGORY when it exists)."""
    labels: Path | None = None
    """Ground-truth labels, shown beside the method's output only (default: DATA/labels when it exists)."""
    pose: bool = True
    """Train (first launch) and show the pose model; ``--no-pose`` shows the alignment view alone."""
    train: PoseTrainConfig = field(default_factory=PoseTrainConfig)


def load(args: ViewerArgs, *, progress: bool = True, background: bool = False):
    """The alignment state and (unless ``--no-pose``) the pose state, running what is not cached.

    With ``background`` an untrained pose model is left to train on its own thread: the second value
    is then a :class:`viewer.training.BackgroundTraining` (not started) instead of the pose state."""
    from uns_pose.align.stage import run_align
    from uns_pose.features.backbone import FeatureConfig
    from uns_pose.pose.stage import TrainStageConfig, cached_model, make_estimator, run_train
    from viewer.pose_state import load_pose_state
    from viewer.state import load_state
    from viewer.training import BackgroundTraining

    features = FeatureConfig(features=args.features, device=args.device)
    config = TrainStageConfig(category=args.category, data=args.data, out=args.out, features=features, train=args.train)
    labels = args.labels or Path(args.data) / "labels"
    aligned = run_align(config, progress=progress)  # once: the alignment view and the pose model both start from it
    state = load_state(config, labels, aligned=aligned, progress=progress)
    if not args.pose:
        return state, None
    images = args.images or Path(args.data) / "wild" / args.category
    ckpt = cached_model(config, aligned)
    if ckpt is None and background:
        print(f"training the {args.category} pose model in the background (progress in the page's Pose view)", flush=True)
        return state, BackgroundTraining(config, aligned, images, labels, state.labels)
    if ckpt is None:
        t0 = time.perf_counter()
        ckpt, path, _ = run_train(config, aligned=aligned, progress=progress)
        print(f"trained the {args.category} pose model in {time.perf_counter() - t0:.0f} s -> {path}")
    return state, load_pose_state(ckpt, make_estimator(ckpt, config.features), images, labels, state.labels)


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(ViewerArgs, args=argv, prog="python -m viewer")
    import viser

    from viewer.app import build_app
    from viewer.training import BackgroundTraining

    t0 = time.perf_counter()
    try:
        state, pose_state = load(args, background=True)
    except UnsPoseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    except OSError as exc:
        print(f"error: cannot serve on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    port = server.get_port()
    if port != args.port:
        print(f"port {args.port} is busy; using {port} instead")
    build_app(server, state, pose_state)
    if isinstance(pose_state, BackgroundTraining):
        pose_state.start()  # after the page exists: it shows the progress from the first batch on
    print(f"uns-pose inspector for {args.category} (ready in {time.perf_counter() - t0:.1f} s): http://{args.host}:{port}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        server.stop()
        return 0


if __name__ == "__main__":
    sys.exit(main())
