"""The alignment view: the video list, the reference and source meshes side by side and overlaid
in the canonical frame, correspondences, camera frustums, sliders and actions.

Scene paths: ``/alignment/overlay/{reference,source}``, ``/alignment/side/{reference,source}``,
``/alignment/correspondences``, ``/alignment/cameras/{reference,source}/<i>``."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
import viser

from uns_pose.align.graph import describe_tie
from viewer.notices import ClientNotices
from viewer.state import (
    COLOR_MODES,
    TAU_SLIDER_UNIFORM,
    AppState,
    InitialView,
    aligned_source,
    alignment_stage_name,
    camera_views,
    color_legend,
    current_gt_error,
    features_note,
    mark_failed,
    plausibility_warning,
    repair_note,
    rerun,
    select,
    slider_to_tau,
    strongest_correspondences,
    symmetric,
    tau_to_slider,
    use_as_reference,
    vertex_colors,
    weight_legend,
    weights_vary,
)

SIDE_OFFSET = 1.3
"""Side-by-side copies sit this many reference diameters left and right of the overlay."""
CAMERAS_PER_VIDEO = 6
CORRESPONDENCES = 40
"""The heaviest appearance correspondences drawn."""

ORIGIN_TEXT = {"appearance": "a RANSAC sample of appearance matches", "geometric": "a principal-axes start polished by ICP",
               "refined": "the best hypothesis refined by gradient descent"}
"""Where the winning hypothesis came from, in words (:data:`uns_pose.align.ransac.ORIGINS`)."""

REFERENCE_WIRE = (150, 150, 150)
"""The overlay's reference: a grey wire, the one style no vertex colouring uses."""
SCENE_LEGEND = ("**In the scene**: centre, the source aligned onto the reference; left, the reference alone; right, the aligned "
                "source alone (each labelled). Blue frustums: the reference video's cameras; orange: the source's. Lines from "
                "the right copy to the left: the heaviest appearance correspondences (yellow the heaviest, red the least); "
                "parallel lines join like parts, crossing ones a turned or mirrored match.")


@dataclass(kw_only=True)
class AlignmentPanel:
    """The alignment panel's handles (tests and scripts drive the page through them)."""

    video: viser.GuiDropdownHandle
    alpha: viser.GuiSliderHandle
    tau: viser.GuiSliderHandle
    hypotheses: viser.GuiSliderHandle
    seed: viser.GuiSliderHandle
    colors: viser.GuiDropdownHandle
    cameras: viser.GuiCheckboxHandle
    lines: viser.GuiCheckboxHandle
    legend: viser.GuiMarkdownHandle
    """What the colours mean now ("uniform weights" at tau = inf)."""
    colour_bar: viser.GuiImageHandle
    warning: viser.GuiMarkdownHandle
    """A flag on implausible transforms (degenerate scale), empty otherwise."""
    loss: viser.GuiMarkdownHandle
    use_as_reference: viser.GuiButtonHandle
    mark_failed: viser.GuiButtonHandle
    export: viser.GuiButtonHandle
    notices: ClientNotices
    """What an action did, told to the page that clicked it (a fresh page starts empty)."""
    view: InitialView
    """The page's first view (its right is where the side-by-side copies go)."""
    frustums: dict = field(default_factory=dict)
    """{(role, i): (sequence, handle)} of the camera frustums on screen."""
    labels: dict = field(default_factory=dict)
    """{"reference" | "source": LabelHandle} of the scene's labels on screen (drawn as text in WebGL, not in the DOM)."""


def _repair_cell(repair) -> str:
    """The video table's repair column for one video (``uns_pose.align.repair.Repair`` or None)."""
    if repair is None:
        return "-"
    if repair.reason == "ambiguous turn":
        return f"turned: {repair.candidate}" if repair.changed else f"suggests {repair.candidate}"
    return (f"repaired: {repair.candidate}" if repair.changed else
            f"flagged; suggests {repair.candidate}" if repair.suggested else "flagged, kept")


def video_table(state: AppState) -> str:
    """Markdown table of the videos, worst failure score first (with the score modulo the
    symmetry when the category is ambiguous about up, and the GT error when labels exist)."""
    with_gt, with_sym, with_repair = bool(state.gt_error), symmetric(state), bool(state.repairs)
    rows = ["| video | failure score (deg) |" + (" modulo symmetry |" if with_sym else "") + (" GT error (deg) |" if with_gt else "")
            + (" repair |" if with_repair else ""),
            "|---|---|" + ("---|" if with_sym else "") + ("---|" if with_gt else "") + ("---|" if with_repair else "")]
    for s in state.order:
        score = "reference" if s == state.reference else f"{state.failure_score[s]:.1f}"
        row = f"| {s} | {score} |"
        if with_sym:
            row += " - |" if s == state.reference else f" {state.failure_score_symmetric.get(s, state.failure_score[s]):.1f} |"
        if with_gt:
            row += f" {state.gt_error[s]:.1f} |" if s in state.gt_error else " - |"
        if with_repair:
            row += f" {_repair_cell(state.repairs.get(s))} |"
        rows.append(row)
    head = "" if state.symmetry is None else (
        f"**Symmetry**: {state.symmetry.describe()}. (A path is a video's alignment through another video; where paths "
        "disagree by turns about up, the method cannot tell those turns apart, and errors are also given modulo them.)\n\n")
    return head + "\n".join(rows)


def colored_mesh(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> trimesh.Trimesh:
    """A trimesh of vertices (V, 3) and faces (F, 3) with opaque vertex colours (V, 3) uint8, for the scene."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.visual.vertex_colors = np.c_[colors, np.full(len(colors), 255, np.uint8)]
    return mesh


def _draw_cameras(server: viser.ViserServer, state: AppState, panel: AlignmentPanel, sequence: str, role: str, color, scale: float,
                  visible: bool) -> None:
    """Frustums with thumbnails; when the same video's cameras are already shown only their poses
    move (a re-score must not re-read, resend and re-decode a dozen images)."""
    shown_already = panel.frustums.get((role, 0), (None,))[0] == sequence
    for i, view in enumerate(camera_views(state, sequence, CAMERAS_PER_VIDEO, thumbnails=not shown_already)):
        wxyz = viser.transforms.SO3.from_matrix(view.canonical_from_camera[:3, :3]).wxyz
        position = view.canonical_from_camera[:3, 3]
        shown = panel.frustums.get((role, i))
        if shown is not None and shown[0] == sequence:
            shown[1].wxyz, shown[1].position, shown[1].visible = wxyz, position, visible
            continue
        handle = server.scene.add_camera_frustum(f"/alignment/cameras/{role}/{i}", fov=view.fov, aspect=view.aspect, scale=scale,
                                                 image=view.thumbnail, wxyz=wxyz, position=position, color=color, visible=visible)
        panel.frustums[(role, i)] = (sequence, handle)


def draw_alignment(server: viser.ViserServer, state: AppState, panel: AlignmentPanel) -> None:
    """Redraw the alignment scene and the loss text from the state (drawing only)."""
    ref = state.meshes[state.reference]
    result = state.result
    ref_colors, src_colors = vertex_colors(state)
    d = panel.view.diameter
    offset = SIDE_OFFSET * d * panel.view.right
    show_cameras = panel.cameras.value
    with server.atomic():
        panel.legend.content = weight_legend(state)
        panel.colour_bar.visible = weights_vary(state)
        panel.labels["reference"] = server.scene.add_label("/alignment/labels/reference", f"reference: {state.reference}",
                                                           position=ref.vertices.mean(0) - offset + 0.6 * d * panel.view.up,
                                                           anchor="bottom-center")
        # In the overlay the reference is a translucent grey wire whatever the colouring, so the
        # solid source inside it is told apart at a glance; the side-by-side copies carry the colours.
        server.scene.add_mesh_simple("/alignment/overlay/reference", ref.vertices, ref.faces, color=REFERENCE_WIRE, wireframe=True,
                                     opacity=0.45)
        panel.labels["overlay"] = server.scene.add_label("/alignment/labels/overlay", "overlay: reference = grey wire, source = solid",
                                                         position=ref.vertices.mean(0) + 0.6 * d * panel.view.up, anchor="bottom-center")
        server.scene.add_mesh_trimesh("/alignment/side/reference", colored_mesh(ref.vertices, ref.faces, ref_colors), position=-offset)
        _draw_cameras(server, state, panel, state.reference, "reference", (60, 60, 200), 0.08 * d, show_cameras)
        if result is None:
            for path in ("/alignment/overlay/source", "/alignment/side/source", "/alignment/correspondences", "/alignment/labels/source",
                         *(f"/alignment/cameras/source/{i}" for i in range(CAMERAS_PER_VIDEO))):
                server.scene.remove_by_name(path)
            panel.frustums = {key: shown for key, shown in panel.frustums.items() if key[0] != "source"}
            panel.labels.pop("source", None)
            panel.loss.content = f"**{state.selected}** is the reference."
            panel.warning.content = ""
            return
        src = state.meshes[state.selected]
        moved = aligned_source(state)
        server.scene.add_mesh_trimesh("/alignment/overlay/source", colored_mesh(moved, src.faces, src_colors))
        server.scene.add_mesh_trimesh("/alignment/side/source", colored_mesh(moved, src.faces, src_colors), position=offset)
        panel.labels["source"] = server.scene.add_label("/alignment/labels/source", f"source: {state.selected}",
                                                        position=moved.mean(0) + offset + 0.6 * d * panel.view.up, anchor="bottom-center")
        if panel.lines.value:
            # Between the side-by-side copies, not inside the overlay: there the two ends nearly meet and
            # the solid source hides them. A flipped source shows as lines that cross over.
            segments, colors = strongest_correspondences(state, CORRESPONDENCES, offset, -offset)
            server.scene.add_line_segments("/alignment/correspondences", segments, colors=colors, thickness=3, thickness_units="screen")
        else:
            server.scene.remove_by_name("/alignment/correspondences")
        _draw_cameras(server, state, panel, state.selected, "source", (200, 120, 40), 0.08 * d, show_cameras)
        gt, note = current_gt_error(state), repair_note(state, state.selected)
        panel.loss.content = (
            f"**{state.selected}** -> {state.reference}: the scene shows this pair solved directly at the sliders' alpha and tau  \n"
            f"loss {result.loss:.4f} (alpha {state.alpha:g}, tau {state.tau:g}, "
            f"{state.num_hypotheses} RANSAC + {len(result.losses) - state.num_hypotheses} geometric hypotheses, seed {state.seed}, "
            f"best: {ORIGIN_TEXT.get(result.origin, result.origin)})  \n"
            f"failure score {state.failure_score[state.selected]:.1f} deg"
            + (f" ({state.failure_score_symmetric[state.selected]:.1f} modulo symmetry)" if symmetric(state) else "")
            + ("" if gt is None else f"  \nGT error: shown here (this pair solved directly) {gt:.1f} deg"
               + (f"; the alignment's result ({alignment_stage_name(state)}, the videos table's) "
                  f"{state.gt_error[state.selected]:.1f} deg" if state.selected in state.gt_error else ""))
            + (f"  \n{state.symmetry.describe()}" if symmetric(state) else "")
            + (f"  \n{note}" if note else "")
            + "".join(f"  \ntie: {describe_tie(choice, tied)}" for choice, tied in state.ties.items())
        )
        panel.warning.content = plausibility_warning(state) or ""


def build_alignment_panel(server: viser.ViserServer, state: AppState, view: InitialView, submit, on_export) -> AlignmentPanel:
    """The panel's controls; ``submit(channel, job)`` runs ``job`` on the worker (latest wins per channel);
    ``on_export()`` writes the exports and returns the line to show the page that asked."""
    server.gui.add_markdown(features_note(state))
    video = server.gui.add_dropdown("Video (worst first)", state.order, initial_value=state.selected)
    loss = server.gui.add_markdown("")
    warning = server.gui.add_markdown("")
    # The colours and their key first, so the colour bar is in view without scrolling.
    with server.gui.add_folder("Display"):
        colors = server.gui.add_dropdown("Vertex colours", COLOR_MODES, initial_value=state.color_mode)
        legend = server.gui.add_markdown("")
        colour_bar = server.gui.add_image(color_legend(), label="correspondence weight (1 = average)")
        cameras = server.gui.add_checkbox("Camera frustums", True)
        lines = server.gui.add_checkbox("Correspondences", True, hint=f"the {CORRESPONDENCES} heaviest appearance correspondences")
        server.gui.add_markdown(SCENE_LEGEND)
    with server.gui.add_folder("Actions") as actions:
        as_ref = server.gui.add_button("Use as reference")
        failed = server.gui.add_button("Mark failed")
        export = server.gui.add_button("Export rerun recording + meshes + JSON")
    with server.gui.add_folder("Loss and RANSAC"):
        alpha = server.gui.add_slider("alpha", 0.0, 1.0, 0.05, state.alpha)
        tau = server.gui.add_slider(f"log10 tau ({TAU_SLIDER_UNIFORM:g} = uniform)", -3.0, TAU_SLIDER_UNIFORM, 0.1,
                                    tau_to_slider(state.tau))
        hyps = server.gui.add_slider("hypotheses", 50, 2000, 50, state.num_hypotheses,
                                     hint="RANSAC samples; the geometric seeds (--align.geometric-hypotheses) come on top")
        seed = server.gui.add_slider("seed", 0, 20, 1, state.seed)
    with server.gui.add_folder("Videos", expand_by_default=False):
        server.gui.add_markdown(video_table(state))
    panel = AlignmentPanel(
        video=video,
        alpha=alpha,
        tau=tau,
        hypotheses=hyps,
        seed=seed,
        colors=colors,
        cameras=cameras,
        lines=lines,
        legend=legend,
        colour_bar=colour_bar,
        warning=warning,
        loss=loss,
        use_as_reference=as_ref,
        mark_failed=failed,
        export=export,
        notices=ClientNotices(server, actions),
        view=view,
    )

    def redraw() -> None:
        draw_alignment(server, state, panel)

    @video.on_update
    def _(_event) -> None:
        name = video.value
        submit("alignment", lambda: (select(state, name), redraw()))

    for handle in (alpha, tau, hyps, seed):

        @handle.on_update
        def _(_event) -> None:
            # Read the values now: the job may run after later events changed them (it is then dropped anyway).
            values = dict(alpha=alpha.value, tau=slider_to_tau(tau.value), num_hypotheses=int(hyps.value), seed=int(seed.value))
            submit("alignment", lambda: (rerun(state, **values), redraw()))

    @colors.on_update
    def _(_event) -> None:
        state.color_mode = colors.value
        submit("alignment", redraw)

    for toggle in (cameras, lines):

        @toggle.on_update
        def _(_event) -> None:
            submit("alignment", redraw)

    @as_ref.on_click
    def _(event) -> None:
        use_as_reference(state, state.selected)
        panel.notices.show(event.client_id, f"saved: {state.selected} is the reference from the next `align` / launch (overrides.json)")

    @failed.on_click
    def _(event) -> None:
        mark_failed(state, state.selected)
        panel.notices.show(event.client_id, f"saved: {state.selected} is left out from the next `align` / launch (overrides.json)")

    @export.on_click
    def _(event) -> None:
        client_id = event.client_id
        submit(f"export {client_id}", lambda: panel.notices.show(client_id, on_export()))

    redraw()
    return panel
