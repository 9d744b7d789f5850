"""Exports of the current inspection: a rerun recording, the aligned meshes, the alignment JSON.
Entity paths mirror the viser scene paths (``/alignment/overlay/reference``, ``/pose/...``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uns_pose.io import atomic_write_json, write_mesh
from viewer.pose_state import PoseState, describe_in, overlay
from viewer.state import AppState, aligned_source, strongest_correspondences, vertex_colors


def export_recording(state: AppState, path: Path, pose_state: PoseState | None = None) -> Path:
    """An ``.rrd`` of the current inspection: both meshes in their current colours, the strongest
    correspondences, the transform with its loss and weights' settings, and the selected pose
    image with its overlays (when the pose view has one)."""
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("uns_pose_inspector")
    rec.save(str(path))
    ref = state.meshes[state.reference]
    result = state.result
    ref_colors, src_colors = vertex_colors(state)
    rec.log("alignment/overlay/reference", rr.Mesh3D(vertex_positions=ref.vertices.astype(np.float32),
                                                     triangle_indices=ref.faces.astype(np.uint32), vertex_colors=ref_colors))
    if result is not None:
        src = state.meshes[state.selected]
        T = result.reference_from_source
        rec.log("alignment/overlay/source", rr.Mesh3D(vertex_positions=aligned_source(state).astype(np.float32),
                                                      triangle_indices=src.faces.astype(np.uint32), vertex_colors=src_colors))
        rec.log("alignment/correspondences", rr.LineStrips3D(strongest_correspondences(state)[0].astype(np.float32)))
        rec.log(
            "alignment/transform",
            rr.AnyValues(
                reference=state.reference,
                source=state.selected,
                reference_from_source=T.ravel().tolist(),
                loss=float(result.loss),
                alpha=float(state.alpha),
                tau=float(state.tau),
                colors=state.color_mode,
            ),
        )
    if pose_state is not None and pose_state.selected is not None:
        item = pose_state.images[pose_state.selected]
        rec.log("pose/overlay", rr.Image(overlay(pose_state, item)))
        rec.log("pose/result", rr.AnyValues(image=item.name, description=describe_in(pose_state, item)))
    rec.flush()
    rec.disconnect()
    return path


def export_meshes(state: AppState, directory: Path, file_type: str = "ply") -> list[Path]:
    """The reference and the selected source in the canonical frame as ``.ply`` or ``.glb``."""
    out = []
    names = [state.reference] + ([state.selected] if state.result is not None else [])
    for name in names:
        vertices = state.meshes[name].vertices if name == state.reference else aligned_source(state)
        out.append(write_mesh(Path(directory) / f"{name}_canonical.{file_type}", vertices, state.meshes[name].faces))
    return out


def export_alignment_json(state: AppState, path: Path) -> Path:
    """The selected pair as a ZSP-style record (``trans`` maps the reference's world into the source's)."""
    if state.result is None:
        payload = {"seq": state.selected, "reference_seq": state.reference, "trans": np.eye(4)}
    else:
        T = state.result.reference_from_source
        payload = {
            "seq": state.selected,
            "reference_seq": state.reference,
            "trans": np.linalg.inv(T),
            "reference_from_source": T,
            "loss": state.result.loss,
            "alpha": state.alpha,
            "tau": state.tau,
            "failure_score": state.failure_score.get(state.selected),
        }
    atomic_write_json(Path(path), payload)
    return Path(path)
