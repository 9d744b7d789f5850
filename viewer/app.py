"""The viser inspector: alignment view (meshes coloured by cyclic weights, correspondences,
alpha/tau/hypotheses/seed sliders with a live, debounced RANSAC rerun on a worker thread)."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
import trimesh
import viser

from viewer.export import export_alignment_json, export_meshes, export_recording
from viewer.state import (AppState, aligned_source, mark_failed, rerun, select, strongest_correspondences, use_as_reference,
                          weight_colors)


def _mesh(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> trimesh.Trimesh:
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.visual.vertex_colors = np.c_[colors, np.full(len(colors), 255, np.uint8)]
    return mesh


def draw(server: viser.ViserServer, state: AppState, loss_md) -> None:
    """Redraw the scene from the state (draw only: no computation beyond colouring)."""
    ref = state.meshes[state.reference]
    result = state.result
    with server.atomic():
        w_ref = result.weights_reference if result is not None else np.ones(len(ref.vertices))
        server.scene.add_mesh_trimesh("/videos/reference/mesh", _mesh(ref.vertices, ref.faces, weight_colors(w_ref)))
        if result is None:
            server.scene.add_mesh_trimesh("/videos/source/mesh", _mesh(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros((3, 3), np.uint8)), visible=False)
            loss_md.content = f"**{state.selected}** is the reference."
            return
        src = state.meshes[state.selected]
        server.scene.add_mesh_trimesh("/videos/source/mesh", _mesh(aligned_source(state), src.faces, weight_colors(result.weights_source)))
        server.scene.add_line_segments("/videos/correspondences", strongest_correspondences(state), colors=(255, 80, 80),
                                       thickness=2, thickness_units="screen")
        tau = "inf" if math.isinf(state.tau) else f"{state.tau:g}"
        loss_md.content = (f"**{state.selected}** -> {state.reference}  \nloss {result.loss:.4f} (alpha {state.alpha:g}, tau {tau}, "
                           f"{len(result.losses)} hypotheses, winner: {result.origin})  \nfailure score {state.failure_score[state.selected]:.1f} deg")


@dataclass
class AlignmentPanel:
    """The alignment panel's handles (tests and scripts drive the page through them)."""

    video: viser.GuiDropdownHandle
    alpha: viser.GuiSliderHandle
    tau: viser.GuiSliderHandle
    hypotheses: viser.GuiSliderHandle
    seed: viser.GuiSliderHandle
    loss: viser.GuiMarkdownHandle
    notice: viser.GuiMarkdownHandle


def build_app(server: viser.ViserServer, state: AppState) -> AlignmentPanel:
    """Alignment panel: video list (worst first), sliders, actions."""
    with server.gui.add_folder("Alignment"):
        video = server.gui.add_dropdown("Video (worst first)", state.order, initial_value=state.selected)
        alpha = server.gui.add_slider("alpha", 0.0, 1.0, 0.05, state.alpha)
        tau = server.gui.add_slider("log10 tau (3 = uniform)", -3.0, 3.0, 0.1, 3.0 if math.isinf(state.tau) else math.log10(state.tau))
        hyps = server.gui.add_slider("hypotheses", 50, 2000, 50, state.num_hypotheses)
        seed = server.gui.add_slider("seed", 0, 20, 1, state.seed)
        loss_md = server.gui.add_markdown("")
        as_ref = server.gui.add_button("Use as reference")
        failed = server.gui.add_button("Mark failed")
        export = server.gui.add_button("Export rerun recording + meshes + JSON")
        notice = server.gui.add_markdown("")
    pending = {"job": None}
    wake = threading.Event()

    def worker() -> None:
        # One worker, latest request wins: 50 slider events a second collapse into a few reruns.
        while True:
            wake.wait()
            wake.clear()
            job, pending["job"] = pending["job"], None
            if job is None:
                continue
            job()
            draw(server, state, loss_md)

    threading.Thread(target=worker, daemon=True).start()

    def schedule(job) -> None:
        pending["job"] = job
        wake.set()

    @video.on_update
    def _(_event) -> None:
        schedule(lambda: select(state, video.value))

    for handle in (alpha, tau, hyps, seed):
        @handle.on_update
        def _(_event) -> None:
            t = 10 ** tau.value
            schedule(lambda: rerun(state, alpha=alpha.value, tau=math.inf if tau.value >= 3.0 else t,
                                   num_hypotheses=int(hyps.value), seed=int(seed.value)))

    @as_ref.on_click
    def _(_event) -> None:
        use_as_reference(state, state.selected)
        notice.content = f"saved: {state.selected} is the reference from the next `align` (overrides.json)"

    @failed.on_click
    def _(_event) -> None:
        mark_failed(state, state.selected)
        notice.content = f"saved: {state.selected} is left out from the next `align` (overrides.json)"

    @export.on_click
    def _(_event) -> None:
        directory = state.out_dir / "exports"
        with state.lock:
            rrd = export_recording(state, directory / f"{state.selected}.rrd")
            meshes = export_meshes(state, directory)
            record = export_alignment_json(state, directory / f"{state.selected}.json")
        notice.content = f"wrote `{rrd}`, {len(meshes)} meshes and `{record}`"

    draw(server, state, loss_md)
    return AlignmentPanel(video, alpha, tau, hyps, seed, loss_md, notice)
