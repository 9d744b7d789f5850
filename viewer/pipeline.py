"""What ``python -m viewer`` computes, behind a page that is already served: the stages OUT does
not hold yet (prepare -> neural meshes -> pairs -> consensus and repair, all cached), then the
inspector's state, then (unless ``--no-pose``) the pose model's training on a thread of its own.

    pipeline = BackgroundPipeline(args)
    pipeline.subscribe(on_progress, on_ready, on_error)   # the page's listeners (viewer.app.build_page)
    pipeline.start()                                      # the page is up before the first stage begins

The stages are :func:`uns_pose.align.stage.run_align`'s own, with its cache and its terminal bar;
their progress (:class:`uns_pose.progress.StageProgress`) reaches the page through the bar's listeners.
"""

from __future__ import annotations

import sys
import time
import traceback
from pathlib import Path
from typing import TYPE_CHECKING

from uns_pose.errors import UnsPoseError
from uns_pose.layout import DataLayout
from uns_pose.progress import RunProgress, StageProgress, notice
from viewer.background import BackgroundJob

if TYPE_CHECKING:
    from viewer.args import ViewerArgs


def load(args: "ViewerArgs", *, progress: bool | RunProgress = True, background: bool = False):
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
    state = load_state(config, labels, aligned=aligned, progress=False)
    if not args.pose:
        return state, None
    images = args.images or DataLayout(args.data).wild_images(args.category)
    found = None if config.force else existing_model(config, aligned)
    if found is None and background:
        notice(f"training the {args.category} pose model in the background (progress in the page's Pose view)")
        return state, BackgroundTraining(config, aligned, images, labels, state.labels)
    if found is None:
        t0 = time.perf_counter()
        ckpt, path, _ = run_train(config, aligned=aligned, progress=bool(progress))
        print(f"trained the {args.category} pose model in {time.perf_counter() - t0:.0f} s -> {path}")
    else:
        ckpt, differences = found
        _notice_as_made("pose model", config.layout.pose_model, differences)
    return state, load_pose_state(ckpt, make_estimator(ckpt, config.features), images, labels, state.labels)


def _notice_as_made(what: str, path: Path, differences: list[str]) -> None:
    if differences:
        notice(f"notice: showing the {what} in {path} as it was made, with {'; '.join(differences)}; "
               "--force recomputes it with this command's settings")


class BackgroundPipeline(BackgroundJob):
    """:func:`load` of ``args`` on a daemon thread (``start()``), with ``background`` training.
    Listeners get every stage update (a list of :class:`StageProgress`), then exactly one of
    ``on_ready(state, pose state or training or None)`` or an error line; the terminal keeps its
    progress bar (``terminal``)."""

    thread_name = "inspector-pipeline"
    stopped = "the alignment stopped"

    def __init__(self, args: "ViewerArgs", *, terminal: bool = True):
        super().__init__()
        self.args = args
        self.progress = RunProgress(f"align {args.category}", enabled=terminal)
        self.result: tuple | None = None
        """(AppState, PoseState | BackgroundTraining | None) once the alignment is loaded."""
        self.progress.listen(self._publish)

    @property
    def stages(self) -> list[StageProgress]:
        """The stages so far (what the page shows)."""
        return self.progress.snapshot()

    def _deliver(self, on_ready) -> None:
        on_ready(*self.result)

    def _run(self) -> None:
        try:
            self.result = load(self.args, progress=self.progress, background=True)
        except UnsPoseError as exc:
            self.error = f"error: {exc}"
        except Exception as exc:  # the page must learn that a stage died, not wait for ever
            traceback.print_exc()
            self.error = f"the alignment failed ({type(exc).__name__}): {exc}"
        finally:
            self.progress.close()
            if self.error is not None:
                notice(self.error, file=sys.stderr)  # the terminal says it too, on its own line
        self._finish()
