"""The app on a real viser server, driven through its typed handles (no browser), and the launcher."""

import os
import subprocess
import sys
import time

from tests.browser import free_port
from tests.viewer.conftest import wait_for
from uns_pose.errors import UnsPoseError
from viewer.__main__ import main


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
    assert wait_for(lambda: pose_state.order[1] in app.pose.info.content and app.scene.value == "pose")
    assert app.pose.overlay.image.shape == pose_state.images[pose_state.order[1]].image.shape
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
