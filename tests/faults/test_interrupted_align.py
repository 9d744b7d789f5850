"""``align`` stopped by SIGTERM after some pairs resumes from them: they are not solved again, and
the result is the one an uninterrupted run gives."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np

from tests.faults.conftest import align, stamps
from tests.viewer.conftest import wait_for


def test_a_terminated_align_resumes_from_its_solved_pairs(damaged):
    data, out = damaged
    alignment = out / "car" / "alignment"
    expected = json.loads((alignment / "summary.json").read_text())
    shutil.rmtree(alignment)  # align again from the cached neural meshes
    cmd = [sys.executable, "-m", "uns_pose", "align", "--category", "car", "--data", str(data), "--out", str(out), "--features", "offline"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert wait_for(lambda: any((alignment / "pairs").glob("*.json")) or proc.poll() is not None, timeout=600)
        proc.send_signal(signal.SIGTERM)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGTERM and not (alignment / "summary.json").exists(), "align finished before it was stopped"
    solved = stamps(alignment / "pairs", "*.json")
    assert 1 <= len(solved) < 3
    for path in (alignment / "pairs").glob("*.json"):
        json.loads(path.read_text())  # every file there is whole (atomic writes)

    assert align(data, out) == 0
    after = stamps(alignment / "pairs", "*.json")
    assert len(after) == 3 and all(after[name] == mtime for name, mtime in solved.items())  # reused, not solved again
    summary = json.loads((alignment / "summary.json").read_text())
    assert summary["reference"] == expected["reference"]
    for seq, T in expected["reference_from_source"].items():
        np.testing.assert_allclose(summary["reference_from_source"][seq], T, atol=1e-9)
