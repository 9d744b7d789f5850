"""The viser inspector: an alignment view and a pose view, each with its own controls and its own 3D
scene (the "View" buttons switch both together), with every computation on one worker thread where,
per channel, only the newest request waits (50 slider events a second collapse into a few reruns
and the page never blocks)."""

from __future__ import annotations

import threading
import traceback
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import viser

from uns_pose.errors import UnsPoseError
from uns_pose.geometry.transforms import camera_up
from uns_pose.pose.template import frame_axes
from uns_pose.progress import notice
from viewer.alignment_view import SIDE_OFFSET, AlignmentPanel, build_alignment_panel, colored_mesh
from viewer.export import export_alignment_json, export_meshes, export_recording
from viewer.pose_state import PoseState
from viewer.pose_view import PosePanel, add_template_axes, build_pose_panel, frame_view, point_cameras
from viewer.state import AppState, initial_view, video_colors
from viewer.training import BackgroundTraining, upcoming_images

if TYPE_CHECKING:
    from uns_pose.progress import StageProgress
    from viewer.pipeline import BackgroundPipeline

READY_LINE = "inspector ready"
"""What the terminal prints when the inspector's controls replace the stages' progress in the page."""
VIEWS = ("Alignment", "Pose")
"""The page's views; each has a control folder and a scene root (``/alignment``, ``/pose``)."""
VIEW_HEADINGS = {
    "Alignment": "### Alignment\nEach video's neural mesh aligned to the reference's, in the category's canonical frame.",
    "Pose": "### Pose\nA single image's pose, estimated by the model trained on the aligned videos.",
}
"""The first line of each view's controls: which view the page shows (the switch's buttons do not)."""


class LatestWins:
    """One daemon worker; ``submit(channel, job)`` replaces the channel's pending job. Errors go to
    ``on_error(message)`` and the worker carries on."""

    def __init__(self, on_error):
        self._pending: dict = {}
        self._cond = threading.Condition()
        self._busy = False
        self._on_error = on_error
        threading.Thread(target=self._run, daemon=True, name="inspector-worker").start()

    def submit(self, channel: str, job) -> None:
        with self._cond:
            self._pending.pop(channel, None)
            self._pending[channel] = job
            self._cond.notify()

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Block until nothing is pending or running (tests, measurements); False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._pending and not self._busy, timeout)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: bool(self._pending))
                channel = next(iter(self._pending))
                job = self._pending.pop(channel)
                self._busy = True
            try:
                job()
            except UnsPoseError as exc:
                self._on_error(f"error: {exc}")
            except Exception as exc:  # a bug must not kill the page's only worker
                traceback.print_exc()
                self._on_error(f"internal error ({type(exc).__name__}): {exc}")
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()


@dataclass(kw_only=True)
class Inspector:
    """The page's handles: the view switch, the error line, both panels, the worker."""

    server: viser.ViserServer
    view: viser.GuiButtonGroupHandle
    """"Alignment" | "Pose": which controls and which 3D scene the page shows (one switch for both)."""
    status: viser.GuiMarkdownHandle
    alignment: AlignmentPanel
    pose: PosePanel | None
    worker: LatestWins
    folders: dict
    """{view: GuiFolderHandle} of each view's controls."""
    roots: dict
    """{view: FrameHandle} of each view's scene."""
    training: viser.GuiProgressBarHandle | None = None
    """The Pose view's progress bar while the model trains in the background."""
    preview: dict = field(default_factory=dict)
    """What the Pose view shows while the model trains: {"template" | "forward" | "up" | "label": scene
    handle, "frame": (centre (3,), up (3,), size) to frame the view on}."""
    heldout: viser.GuiImageHandle | None = None
    """While the model trains: the held-out video's frames with the model's current poses (hidden before the first check)."""

    def show(self, name: str, clients: list | None = None) -> None:
        """Show view ``name``'s controls and scene, hide the other's, and frame the 3D view of
        ``clients`` (None: every client) on it: the alignment's first view, or the template and
        the selected image's cameras."""
        if name not in VIEWS:
            raise UnsPoseError(f"view {name!r}: expected one of {', '.join(VIEWS)}")
        for key in VIEWS:
            self.folders[key].visible = self.roots[key].visible = key == name
        if self.view.value != name:
            self.view.value = name
        if name == "Pose" and self.pose is not None:
            self.pose.frame(clients)
        elif name == "Pose" and self.preview:
            labels = [self.preview[key].position for key in ("forward", "up", "label")]
            frame_view(self.server, *self.preview["frame"], [], clients, labels)  # the template being trained, centred
        elif name == "Alignment":
            point_cameras(self.server, self.alignment.view.position, self.alignment.view.look_at, clients)


def build_app(server: viser.ViserServer, state: AppState, pose_state: PoseState | BackgroundTraining | None = None) -> Inspector:
    """Build the inspector on ``server``. The pose view shows ``pose_state``; a training still under way
    (progress bar, then the view's controls when it ends); or, with None, that there is no model."""
    server.gui.configure_theme(control_width="large")
    view = initial_view(state, SIDE_OFFSET)
    server.scene.set_up_direction(view.up)
    server.initial_camera.look_at = view.look_at
    server.initial_camera.position = view.position
    server.initial_camera.up = view.up
    switch = server.gui.add_button_group("View", VIEWS, hint="the controls and the 3D scene of the alignment or of the pose model")
    status = server.gui.add_markdown("")
    worker = LatestWins(lambda message: setattr(status, "content", message))
    folders = {name: server.gui.add_folder(None, visible=name == VIEWS[0]) for name in VIEWS}  # no header: the switch names them
    roots = {name: server.scene.add_frame(f"/{name.lower()}", show_axes=False, visible=name == VIEWS[0]) for name in VIEWS}

    def export() -> str:
        directory = state.layout.exports_dir
        trained = pose_state.result if isinstance(pose_state, BackgroundTraining) else pose_state  # None while training
        with state.lock:
            rrd = export_recording(state, directory / f"{state.selected}.rrd", trained)
            meshes = export_meshes(state, directory, "ply") + export_meshes(state, directory, "glb")
            record = export_alignment_json(state, directory / f"{state.selected}.json")
        return f"wrote `{rrd}`, {len(meshes)} meshes and `{record}`"

    with folders["Alignment"]:
        server.gui.add_markdown(VIEW_HEADINGS["Alignment"])
        alignment = build_alignment_panel(server, state, view, worker.submit, export)
    panels = Inspector(
        server=server, view=switch, status=status, alignment=alignment, pose=None, worker=worker, folders=folders, roots=roots
    )

    @switch.on_click
    def _(event) -> None:
        panels.show(switch.value, [event.client] if event.client is not None else None)

    with folders["Pose"]:
        server.gui.add_markdown(VIEW_HEADINGS["Pose"])
        if pose_state is None:
            server.gui.add_markdown("No pose model: launch without `--no-pose` to train one.")
        elif isinstance(pose_state, BackgroundTraining):
            _show_training(server, pose_state, panels)
        else:
            panels.pose = _pose_panel(server, pose_state, panels)
    return panels


@dataclass(kw_only=True)
class Page:
    """The page ``python -m viewer`` serves before any computation: each stage's progress while
    :class:`viewer.pipeline.BackgroundPipeline` runs, then the inspector in their place."""

    server: viser.ViserServer
    heading: viser.GuiMarkdownHandle
    bar: viser.GuiProgressBarHandle
    """All stages' items done / declared, in percent."""
    stages: viser.GuiMarkdownHandle
    """One line per stage: items done, elapsed time, an estimate of the time left."""
    inspector: Inspector | None = None
    """The inspector, once the alignment is loaded."""


def build_page(server: viser.ViserServer, pipeline: "BackgroundPipeline") -> Page:
    """Serve the stages' progress of ``pipeline`` (not started yet) and, when its alignment is ready,
    build the inspector (:func:`build_app`) in their place and start the pose training behind it.
    A stage that fails says so here, and the page stays up."""
    category = pipeline.args.category
    heading = server.gui.add_markdown(f"### Preparing the {category} inspector\nThe stages OUT does not hold yet run behind "
                                      "this page; the alignment view opens when they are done.")
    page = Page(server=server, heading=heading, bar=server.gui.add_progress_bar(0.0, animated=True),
                stages=server.gui.add_markdown("starting…"))

    def on_progress(stages: list["StageProgress"]) -> None:
        done, total = sum(s.done for s in stages), sum(s.total for s in stages)
        page.bar.value = 100.0 * done / max(total, 1)
        page.stages.content = stage_lines(stages)

    def on_ready(state: AppState, pose_state) -> None:
        for handle in (page.heading, page.bar, page.stages):
            handle.remove()
        page.inspector = build_app(server, state, pose_state)
        if isinstance(pose_state, BackgroundTraining):
            pose_state.start()  # after its panel exists: it shows the progress from the first batch on
        page.inspector.show("Alignment")  # frame the clients that waited on the stages
        notice(f"{READY_LINE} for {pipeline.args.category}: the alignment view is in the page")

    def on_error(message: str) -> None:
        page.bar.visible = False
        page.stages.content = stage_lines(pipeline.stages) + f"\n\n**{message}**"

    def ready_or_error(state: AppState, pose_state) -> None:
        try:
            on_ready(state, pose_state)
        except Exception as exc:  # a bug in the page must not leave it saying "starting…" for ever
            traceback.print_exc()
            on_error(f"internal error ({type(exc).__name__}): {exc}")

    pipeline.subscribe(on_progress, ready_or_error, on_error)
    return page


def stage_lines(stages: list["StageProgress"]) -> str:
    """Markdown, a bullet per stage (:meth:`uns_pose.progress.StageProgress.describe`)."""
    return "\n".join(f"- {stage.describe()}" for stage in stages) or "starting…"


def _pose_panel(server: viser.ViserServer, pose_state: PoseState, panels: Inspector) -> PosePanel:
    return build_pose_panel(server, pose_state, panels.worker.submit, lambda: panels.show("Pose"))


def _draw_template_preview(server: viser.ViserServer, training: BackgroundTraining) -> dict:
    """While the model trains, the Pose view's scene shows what it learns to find: the reference's
    mesh in the canonical frame (the reference video's world), in its video's colours, with the
    template's forward, left and up (the overlays' red, green and blue arrows) and a label below it."""
    reference = training.aligned.alignment.reference
    mesh = training.aligned.meshes[reference]
    preview = colored_mesh(mesh.vertices, mesh.faces, video_colors(mesh))
    size = float(np.ptp(mesh.vertices, axis=0).max())
    center = mesh.vertices.mean(0)
    up = camera_up(training.aligned.videos[reference].camera_from_world)
    return {"frame": (center, up, size), "template": server.scene.add_mesh_trimesh("/pose/training/template", preview),
            **add_template_axes(server, "/pose/training/axes", center, frame_axes(up), 0.6 * size),
            "label": server.scene.add_label("/pose/training/label", f"the template: {reference}'s mesh in the canonical frame "
                                            "(training...)", position=center - 0.6 * size * up, anchor="top-center")}


def _show_training(server: viser.ViserServer, training: BackgroundTraining, panels: Inspector) -> None:
    """A progress bar, a line of text, the test images to come and, as the epochs pass, the held-out
    video's frames with the model's current poses in the Pose view; its controls replace them when
    the model is ready (the alignment view stays live throughout)."""
    panels.training = server.gui.add_progress_bar(0.0, animated=True)
    line = server.gui.add_markdown(f"**Training the pose model** in the background: {training.progress.describe()}")
    panels.preview = _draw_template_preview(server, training)
    upcoming = upcoming_images(training.images)
    waiting = [] if upcoming is None else [server.gui.add_markdown("The test images it will then be run on:"),
                                          server.gui.add_image(upcoming, label="test images")]
    heldout_caption = server.gui.add_markdown("The held-out video's frames and their poses show here after the first check.")
    heldout_image = server.gui.add_image(np.full((8, 8, 3), 255, np.uint8), label="held-out frames", visible=False)
    panels.heldout = heldout_image
    shown = {"epoch": None}

    def on_progress(progress) -> None:
        panels.training.value = 100.0 * progress.fraction
        line.content = f"**Training the pose model** in the background: {progress.describe()}"
        if progress.heldout is not None and progress.heldout[0] != shown["epoch"]:
            shown["epoch"], heldout_caption.content, heldout_image.image = progress.heldout
            heldout_image.visible = True

    def on_done(pose_state: PoseState) -> None:
        server.scene.remove_by_name("/pose/training")
        panels.preview = {}
        panels.training.visible = False
        for handle in (*waiting, heldout_caption, heldout_image):
            handle.remove()
        line.content = f"Pose model trained ({training.progress.describe()})."
        with panels.folders["Pose"]:
            panels.pose = _pose_panel(server, pose_state, panels)
        if panels.view.value == "Pose":  # a user waiting on the view sees the first image framed at once
            panels.worker.submit("pose", lambda: panels.pose.frame(None))

    def on_error(message: str) -> None:
        panels.training.visible = False
        line.content = message

    training.subscribe(on_progress, on_done, on_error)
