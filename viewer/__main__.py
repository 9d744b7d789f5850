"""``python -m viewer --category car``: run the stages whose results OUT does not hold yet
(prepare -> align -> train, all cached), then serve the inspector and print its URL."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import tyro

from uns_pose.errors import UnsPoseError
from uns_pose.layout import DataLayout
from uns_pose.pose.stage import TrainStageConfig
from uns_pose.progress import notice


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


def load(args: ViewerArgs, *, progress: bool = True, background: bool = False):
    """The alignment state and (unless ``--no-pose``) the pose state: what OUT holds is shown as it
    is (a notice names the settings it was made with where they differ from ``args``), only what is
    missing is computed.

    With ``background`` an untrained pose model is left to train on its own thread: the second value
    is then a :class:`viewer.training.BackgroundTraining` (not started) instead of the pose state."""
    from uns_pose.align.stage import existing_alignment, run_align
    from uns_pose.pose.stage import existing_model, make_estimator, run_train
    from viewer.pose_state import load_pose_state
    from viewer.state import load_state
    from viewer.training import BackgroundTraining

    config = args.stage_config()
    labels = args.labels or DataLayout(args.data).labels
    found = None if config.force else existing_alignment(config, progress=progress)
    if found is None:
        aligned = run_align(config, progress=progress)  # once: the alignment view and the pose model both start from it
    else:
        aligned, differences = found
        _notice_as_made("alignment", config.layout.alignment_summary, differences)
    state = load_state(config, labels, aligned=aligned, progress=progress)
    if not args.pose:
        return state, None
    images = args.images or DataLayout(args.data).wild_images(args.category)
    found = None if config.force else existing_model(config, aligned)
    if found is None and background:
        print(f"training the {args.category} pose model in the background (progress in the page's Pose view)", flush=True)
        return state, BackgroundTraining(config, aligned, images, labels, state.labels)
    if found is None:
        t0 = time.perf_counter()
        ckpt, path, _ = run_train(config, aligned=aligned, progress=progress)
        print(f"trained the {args.category} pose model in {time.perf_counter() - t0:.0f} s -> {path}")
    else:
        ckpt, differences = found
        _notice_as_made("pose model", config.layout.pose_model, differences)
    return state, load_pose_state(ckpt, make_estimator(ckpt, config.features), images, labels, state.labels)


def _notice_as_made(what: str, path: Path, differences: list[str]) -> None:
    if differences:
        notice(f"notice: showing the {what} in {path} as it was made, with {'; '.join(differences)}; "
               "--force recomputes it with this command's settings")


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
