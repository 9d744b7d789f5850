"""Exports of the current inspection: a rerun recording, the aligned meshes, the alignment JSON.
Entity paths mirror the viser scene paths (``/videos/<seq>/mesh``)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import trimesh

from uns_pose.io import atomic_write_bytes, atomic_write_json
from viewer.state import AppState, aligned_source, strongest_correspondences, weight_colors


def export_recording(state: AppState, path: Path) -> Path:
    """An ``.rrd`` with the reference and source meshes (weight colours), correspondences and the transform."""
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("uns_pose_inspector")
    rec.save(str(path))
    ref = state.meshes[state.reference]
    result = state.result
    w_ref = result.weights_reference if result is not None else np.ones(len(ref.vertices))
    rec.log(f"videos/{state.reference}/mesh", rr.Mesh3D(vertex_positions=ref.vertices.astype(np.float32),
                                                        triangle_indices=ref.faces.astype(np.uint32), vertex_colors=weight_colors(w_ref)))
    if result is not None:
        src = state.meshes[state.selected]
        T = result.reference_from_source
        rec.log(f"videos/{state.selected}/mesh", rr.Mesh3D(vertex_positions=aligned_source(state).astype(np.float32),
                                                           triangle_indices=src.faces.astype(np.uint32),
                                                           vertex_colors=weight_colors(result.weights_source)))
        rec.log("videos/correspondences", rr.LineStrips3D(strongest_correspondences(state).astype(np.float32)))
        rec.log(f"videos/{state.selected}/reference_from_source", rr.AnyValues(matrix=T.ravel().tolist(), loss=float(result.loss),
                                                                               alpha=float(state.alpha),
                                                                               tau=-1.0 if math.isinf(state.tau) else float(state.tau)))
    rec.flush()
    rec.disconnect()
    return path


def export_meshes(state: AppState, directory: Path, file_type: str = "ply") -> list[Path]:
    """The reference and the selected source in the canonical frame as ``.ply`` or ``.glb``."""
    out = []
    names = [state.reference] + ([state.selected] if state.result is not None else [])
    for name in names:
        mesh = state.meshes[name]
        tm = trimesh.Trimesh(mesh.vertices if name == state.reference else aligned_source(state), mesh.faces, process=False)
        path = Path(directory) / f"{name}_canonical.{file_type}"
        atomic_write_bytes(path, tm.export(file_type=file_type))
        out.append(path)
    return out


def export_alignment_json(state: AppState, path: Path) -> Path:
    """The selected pair as a ZSP-style record (``trans`` maps the reference's world into the source's)."""
    if state.result is None:
        payload = {"seq": state.selected, "reference_seq": state.reference, "trans": np.eye(4)}
    else:
        T = state.result.reference_from_source
        payload = {"seq": state.selected, "reference_seq": state.reference, "trans": np.linalg.inv(T), "reference_from_source": T,
                   "loss": state.result.loss, "alpha": state.alpha, "tau": None if math.isinf(state.tau) else state.tau,
                   "failure_score": state.failure_score.get(state.selected)}
    atomic_write_json(Path(path), payload)
    return Path(path)
