"""Training killed with SIGKILL resumes from its last finished epoch and ends where an uninterrupted
run ends; alignment outputs are left intact by the kill."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys

import torch

from tests.viewer.conftest import wait_for
from uns_pose.cli import main as cli_main
from uns_pose.layout import CategoryLayout


def _train_command(data, out):
    return [sys.executable, "-m", "uns_pose", "train", "--category", "car", "--data", str(data), "--out", str(out), "--features", "offline",
            "--train.learned.epochs", "10", "--train.image-size", "64", "--train.frames-per-video", "4"]


def test_a_killed_training_resumes_and_ends_as_an_uninterrupted_one(tiny_sample, tmp_path):
    first, second = tmp_path / "uninterrupted", tmp_path / "killed"
    assert cli_main(["align", "--category", "car", "--data", str(tiny_sample), "--out", str(first), "--features", "offline"]) == 0
    shutil.copytree(first, second)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    subprocess.run(_train_command(tiny_sample, first), check=True, capture_output=True, env=env)

    layout = CategoryLayout(second, "car")
    proc = subprocess.Popen(_train_command(tiny_sample, second), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env)
    try:
        assert wait_for(lambda: layout.train_state.is_file() or proc.poll() is not None, timeout=600)
        saved = layout.train_state.stat().st_mtime_ns if layout.train_state.is_file() else None
        assert wait_for(lambda: saved is None or proc.poll() is not None or layout.train_state.stat().st_mtime_ns != saved, 600)
        proc.send_signal(signal.SIGKILL)  # mid-run, after at least one more epoch was saved
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, "training ended before it could be killed; give it more epochs"
    assert not layout.pose_model.exists() and layout.train_state.is_file()
    done = torch.load(layout.train_state, weights_only=True)["epoch"]
    assert 1 <= done < 10

    resumed = subprocess.run(_train_command(tiny_sample, second), check=True, capture_output=True, text=True, env=env)
    assert f"resuming the car pose model's training after epoch {done}" in resumed.stdout
    assert not layout.train_state.exists()  # removed once the model is saved
    a = torch.load(CategoryLayout(first, "car").pose_model, weights_only=True)["state_dict"]
    b = torch.load(layout.pose_model, weights_only=True)["state_dict"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
