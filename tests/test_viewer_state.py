"""The inspector's state logic without a browser."""

import json

import numpy as np

from viewer.state import load_state, mark_failed, rerun, select, use_as_reference, weight_colors


def test_state_loads_reruns_and_saves_actions(tiny_sample, tmp_path):
    state = load_state("car", tiny_sample, tmp_path, "offline", progress=False)
    assert state.order[-1] == state.reference and state.selected == state.order[0]
    first = state.result
    assert first is not None and first.reference_from_source.shape == (4, 4)
    a = rerun(state, alpha=0.0, tau=1e9)
    b = rerun(state, alpha=1.0, tau=0.01)
    assert a.loss != b.loss and state.tau == 0.01
    again = rerun(state, num_hypotheses=60, seed=3)
    assert len(again.losses) <= 60 + 24
    assert select(state, state.reference) is None
    use_as_reference(state, state.order[0])
    mark_failed(state, state.order[0])
    saved = json.loads((tmp_path / "car" / "alignment" / "overrides.json").read_text())
    assert saved == {"reference": state.order[0], "failed": [state.order[0]]}


def test_weight_colors():
    c = weight_colors(np.array([1e-4, 1.0, 1e4, np.nan]))
    assert c.shape == (4, 3) and c.dtype == np.uint8
    assert c[0, 2] > c[0, 0] and c[2, 0] > c[2, 2]


def test_exports_read_back(tiny_sample, tmp_path):
    import rerun.chunk as rc
    import trimesh

    from viewer.export import export_alignment_json, export_meshes, export_recording

    state = load_state("car", tiny_sample, tmp_path, "offline", progress=False)
    rrd = export_recording(state, tmp_path / "x.rrd")
    summary = rc.RrdReader(rrd).store().summary()
    assert f"/videos/{state.reference}/mesh" in summary and f"/videos/{state.selected}/mesh" in summary
    assert "/videos/correspondences" in summary and "reference_from_source" in summary
    meshes = export_meshes(state, tmp_path / "m", "glb") + export_meshes(state, tmp_path / "m", "ply")
    assert len(meshes) == 4 and all(len(trimesh.load(p, force="mesh").faces) > 0 for p in meshes)
    record = json.loads(export_alignment_json(state, tmp_path / "a.json").read_text())
    np.testing.assert_allclose(np.asarray(record["trans"]) @ np.asarray(record["reference_from_source"]), np.eye(4), atol=1e-8)


def test_app_builds_and_a_slider_change_reruns(tiny_sample, tmp_path):
    import socket
    import time

    import viser

    from viewer.app import build_app

    state = load_state("car", tiny_sample, tmp_path, "offline", progress=False)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        panel = build_app(server, state)
        before = state.result.loss
        panel.alpha.value = 1.0  # setting the value from Python fires the callback, as an edit in the page does
        for _ in range(100):
            if state.alpha == 1.0 and state.result.loss != before and "loss" in panel.loss.content:
                break
            time.sleep(0.05)
        assert state.alpha == 1.0 and state.result.loss != before
        assert f"alpha {1.0:g}" in panel.loss.content
    finally:
        server.stop()
