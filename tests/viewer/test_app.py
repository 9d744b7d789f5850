"""The app on a real viser server, driven through its typed handles (no browser), and the launcher."""

import json
import os
import shutil
import subprocess
import sys
import threading
import time
import urllib.request
from dataclasses import replace

from tests.viewer.conftest import wait_for
from uns_pose.errors import UnsPoseError
from uns_pose.features.backbone import FeatureConfig
from uns_pose.layout import CategoryLayout
from viewer.__main__ import ViewerArgs, load, main
from viewer.headless import free_port


def test_slider_change_reruns_and_latest_wins(served):
    _, app, state, _, _ = served
    before = state.result.loss
    app.alignment.alpha.value = 1.0  # setting the value from Python fires the callback, as an edit in the page does
    assert wait_for(lambda: state.alpha == 1.0 and "alpha 1" in app.alignment.loss.content)
    assert state.result.loss != before
    for i in range(200):  # a burst: only some run, the last one always does
        app.alignment.alpha.value = round(0.005 * i, 3)
    assert app.worker.wait_idle(300)
    assert state.alpha == round(0.005 * 199, 3) and f"alpha {state.alpha:g}" in app.alignment.loss.content


def test_video_selection_pose_and_errors_reach_the_page(served):
    _, app, state, pose_state, _ = served
    app.alignment.video.value = state.reference
    assert wait_for(lambda: "is the reference" in app.alignment.loss.content)
    app.pose.image.value = pose_state.order[1]
    assert wait_for(lambda: pose_state.order[1] in app.pose.info.content and app.view.value == "Pose")
    assert app.roots["Pose"].visible and app.folders["Pose"].visible and not app.roots["Alignment"].visible
    assert app.pose.overlay.image.shape == pose_state.images[pose_state.order[1]].image.shape
    assert "magenta: ground truth" in app.pose.info.content
    app.pose.truth.value = False
    assert wait_for(lambda: "magenta" not in app.pose.info.content)
    def broken():
        raise UnsPoseError("x.png: broken")

    app.worker.submit("pose", broken)
    assert wait_for(lambda: app.status.content == "error: x.png: broken")
    app.alignment.seed.value = 2  # the worker survived the error
    assert wait_for(lambda: state.seed == 2)


def test_unknown_category_lists_the_known_ones(viewer_args, capsys):
    code = main(["--category", "spaceship", "--data", str(viewer_args.data), "--out", str(viewer_args.out), "--features", "offline"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "spaceship" in err and "car" in err and "\n" not in err


def test_busy_port_is_reported(viewer_args):
    import socket

    port = free_port()
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", port))
        blocker.listen()
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        cmd = [sys.executable, "-m", "viewer", "--category", "car", "--data", str(viewer_args.data), "--out", str(viewer_args.out),
               "--features", "offline", "--port", str(port), "--no-pose"]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
        try:
            lines = []
            end = time.time() + 120
            while time.time() < end:
                line = proc.stdout.readline()
                if not line:
                    break
                lines.append(line)
                if "http://" in line and "inspector" in line:
                    break
            text = "".join(lines)
            assert f"port {port} is busy; using" in text, text
            assert "uns-pose inspector for car" in text and f":{port}\n" not in text
        finally:
            proc.kill()
            proc.wait()


def test_an_untrained_pose_model_trains_behind_a_served_page(viewer_args, tmp_path):
    import viser

    from viewer.app import build_app
    from viewer.training import BackgroundTraining

    args = replace(viewer_args, out=tmp_path / "out", train=replace(viewer_args.train, seed=7))
    shutil.copytree(viewer_args.out, args.out)
    shutil.rmtree(CategoryLayout(args.out, args.category).pose_model.parent)  # the alignment is there, no model is
    state, training = load(args, progress=False, background=True)
    assert isinstance(training, BackgroundTraining) and not training.done.is_set()
    recording = CategoryLayout(args.out, args.category).train_recording
    recording.unlink(missing_ok=True)
    seen = []
    training.subscribe(seen.append, lambda _: None, lambda _: None)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        app = build_app(server, state, training)
        assert app.pose is None and app.training.visible  # the page is up, the pose view says it is training
        assert app.heldout is not None and not app.heldout.visible  # two videos: none is held out, so no check to show
        assert (
            set(app.preview) == {"frame", "template", "forward", "up", "label"} and state.reference in app.preview["label"].text
        )  # and shows the template
        app.alignment.alpha.value = 1.0  # and the alignment tab is live
        assert wait_for(lambda: state.alpha == 1.0)
        training.start()
        assert training.done.wait(600) and training.error is None
        assert wait_for(lambda: app.pose is not None)
        assert not app.training.visible and seen and seen[-1].fraction == 1.0 and not app.preview
        assert recording.is_file()  # the viewer records its training as `train` does
        app.pose.image.value = training.result.order[0]
        assert wait_for(lambda: training.result.order[0] in app.pose.info.content)
        assert load(args, progress=False, background=True)[1].__class__.__name__ == "PoseState"  # cached now
        app.worker.wait_idle(300)
    finally:
        server.stop()


def test_a_damaged_pose_model_is_a_cache_miss(viewer_args, capsys):
    from uns_pose.pose.checkpoint import load_checkpoint

    load(viewer_args, progress=False)  # this config's model is the cached one (another test trains another)
    capsys.readouterr()
    path = CategoryLayout(viewer_args.out, viewer_args.category).pose_model
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    _, pose_state = load(viewer_args, progress=False)
    out = capsys.readouterr().out
    assert f"notice: cache {path} does not load" in out and "recomputing it" in out
    assert pose_state.checkpoint.category == "car" and load_checkpoint(path).category == "car"  # trained and saved again


def test_the_page_explains_its_colours_hypotheses_and_implausible_transforms(served):
    from dataclasses import replace as with_changes

    import numpy as np

    from viewer.state import plausibility_warning

    _, app, state, _, _ = served
    app.alignment.video.value = state.order[0]
    assert wait_for(lambda: f"**{state.order[0]}** ->" in app.alignment.loss.content)
    assert f"{state.num_hypotheses} RANSAC + " in app.alignment.loss.content and "geometric hypotheses" in app.alignment.loss.content
    app.alignment.colors.value = "appearance weight"  # the page opens on the videos' colours at tau = inf
    app.alignment.tau.value = 3.0  # the slider's end: tau = inf
    assert wait_for(lambda: app.alignment.legend.content.startswith("uniform weights (tau = inf)"))
    assert not app.alignment.colour_bar.visible
    app.alignment.tau.value = 0.0
    assert wait_for(lambda: "log scale" in app.alignment.legend.content and app.alignment.colour_bar.visible)
    assert app.worker.wait_idle(300)
    with state.lock:
        assert plausibility_warning(state) is None or "degenerate" in plausibility_warning(state)
        shrink = np.diag([0.05, 0.05, 0.05, 1.0])
        state.result = with_changes(state.result, reference_from_source=shrink @ state.result.reference_from_source)
        assert "0.05x the reference's size" in plausibility_warning(state)


def test_an_existing_alignment_is_shown_as_made_never_solved_again(five_cars, tmp_path, capsys):
    """`align --pairs anchors` (one round), then the viewer with its defaults (all pairs): the anchors' result
    is what the page shows, nothing is re-solved or rewritten, and a notice names the settings."""
    from uns_pose.cli import main as cli_main

    out = tmp_path / "out"
    assert cli_main(["align", "--category", "car", "--data", str(five_cars), "--out", str(out), "--features", "offline",
                     "--pairs", "anchors", "--anchors", "2", "--anchor-rounds", "1"]) == 0
    layout = CategoryLayout(out, "car")
    written = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in layout.alignment_dir.rglob("*") if p.is_file()}
    solved = json.loads(layout.alignment_summary.read_text())
    capsys.readouterr()
    args = ViewerArgs(category="car", data=five_cars, out=out, features=FeatureConfig(features="offline"), pose=False)
    state, _ = load(args, progress=False)
    notice = capsys.readouterr().out
    assert "--pairs anchors (this command: auto)" in notice and "--force" in notice, notice
    assert {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in layout.alignment_dir.rglob("*") if p.is_file()} == written
    assert state.reference == solved["reference"] and len(solved["pairwise"]) < len(state.meshes) * (len(state.meshes) - 1)
    assert len(state.meshes) == 5


def test_an_existing_pose_model_is_shown_as_trained_with_the_settings_that_differ(viewer_args, capsys):
    load(viewer_args, progress=False)
    capsys.readouterr()
    other = replace(viewer_args, train=replace(viewer_args.train, seed=viewer_args.train.seed + 3))
    state, pose_state = load(other, progress=False, background=True)
    notice = capsys.readouterr().out
    assert pose_state.__class__.__name__ == "PoseState"  # the model OUT holds, not a new training
    assert f"--train.seed {viewer_args.train.seed} (this command: {viewer_args.train.seed + 3})" in notice, notice


def test_a_held_out_check_reaches_the_page_as_frames_with_their_poses():
    import numpy as np
    import trimesh

    from uns_pose.pose.augment import ContextFrames
    from uns_pose.pose.template import Template
    from uns_pose.pose.validate import check_heldout
    from viewer.training import STRIP_HEIGHT, _ProgressLogger

    n = 3
    camera = np.eye(4)
    camera[2, 3] = 5.0
    K = np.array([[60.0, 0, 32], [0, 60, 32], [0, 0, 1]])
    frames = ContextFrames(np.full((n, 64, 64, 3), 90, np.uint8), np.zeros((n, 64, 64), np.uint8), np.stack([K] * n),
                           np.stack([camera] * n), np.zeros((n, 4)), ["held"] * n)
    box = trimesh.creation.box(extents=(2.0, 1.0, 1.0))
    template = Template(np.asarray(box.vertices), np.asarray(box.faces), np.array([0.0, 0.0, 1.0]), np.zeros(3), 2.45, "ref")

    class Turned:  # an estimator that is always 90 degrees off about z
        def estimate_many(self, images, Ks):
            from types import SimpleNamespace

            T = camera.copy()
            T[:2, :2] = [[0, -1], [1, 0]]
            return [SimpleNamespace(camera_from_object=T) for _ in images]

    published = []
    _ProgressLogger(published.append).heldout(5, frames, check_heldout(Turned(), frames, 2), template)
    epoch, caption, strip = published[-1].heldout
    assert epoch == 5 and caption.startswith("held-out video held after epoch 5: errors 90°, 90°")
    assert strip.shape == (STRIP_HEIGHT, 2 * STRIP_HEIGHT + 4, 3)
    assert (strip[:, :STRIP_HEIGHT] != 90).any(-1).mean() > 0.01  # the predicted outline and axes are drawn on the frame


def _served_page(args):
    """(server, page, pipeline, gate, seen): the page of ``args`` built and its pipeline started, every
    stage update held at ``gate`` until the test sets it (so what it checks cannot race the alignment)."""
    import viser

    from viewer.app import build_page
    from viewer.pipeline import BackgroundPipeline

    pipeline = BackgroundPipeline(args, terminal=False)
    gate, seen = threading.Event(), []
    pipeline.progress.listen(lambda stages: (seen.append(stages), gate.wait(600)))
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    page = build_page(server, pipeline)
    pipeline.start()
    return server, page, pipeline, gate, seen


def test_the_page_is_served_while_the_alignment_runs_then_becomes_the_inspector(viewer_args, tmp_path, capsys):
    args = replace(viewer_args, out=tmp_path / "out", pose=False)  # an empty OUT: every stage to compute
    server, page, pipeline, gate, seen = _served_page(args)
    try:
        assert wait_for(lambda: seen)  # the first stage has begun, and waits on the gate
        assert not pipeline.done.is_set() and page.inspector is None
        with urllib.request.urlopen(f"http://127.0.0.1:{server.get_port()}/", timeout=60) as response:
            assert response.status == 200  # the page answers while the alignment is under way
        assert page.stages.content.startswith("- prepare 0/")
        gate.set()
        assert pipeline.done.wait(600) and pipeline.error is None
        assert wait_for(lambda: page.inspector is not None)
        names = [stage.name for stage in pipeline.stages]
        assert names == ["prepare", "neural meshes", "pairs", "consensus and repair"] and all(s.finished for s in pipeline.stages)
        assert page.inspector.alignment is not None and page.inspector.pose is None
        assert CategoryLayout(args.out, args.category).alignment_summary.is_file()
        printed = []  # the terminal says when the page is usable
        assert wait_for(lambda: printed.append(capsys.readouterr().out) or "inspector ready for car" in "".join(printed))
    finally:
        gate.set()
        pipeline.done.wait(600)
        if page.inspector is not None:
            page.inspector.worker.wait_idle(300)
        server.stop()


def test_a_failed_stage_says_so_in_the_page_which_stays_up(viewer_args, tmp_path, capsys):
    args = replace(viewer_args, out=tmp_path / "out", pose=False, reference="car_999")  # not a video of the category
    server, page, pipeline, gate, _ = _served_page(args)
    try:
        gate.set()
        assert pipeline.done.wait(600) and pipeline.error is not None
        assert wait_for(lambda: "car_999" in page.stages.content)
        assert "**error: reference 'car_999'" in page.stages.content and not page.bar.visible and page.inspector is None
        assert "error: reference 'car_999'" in capsys.readouterr().err  # the terminal says it too
        with urllib.request.urlopen(f"http://127.0.0.1:{server.get_port()}/", timeout=60) as response:
            assert response.status == 200
    finally:
        server.stop()
