"""The same answer under both of numpy's SIMD dispatch paths.

On a CPU with AVX-512, numpy takes its AVX-512 kernels, whose transcendental functions differ from
the AVX2 ones in the last bit; ``NPY_DISABLE_CPU_FEATURES`` switches them off. The alignment and
the pose model are run end to end in two processes, one on each path, and must agree bit for bit:
the neural meshes, every pair, every choice, the trained weights and the predicted pose. (On a CPU
without AVX-512 both processes take the same path and the test holds trivially.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

AVX512 = "X86_V4 AVX512_ICL AVX512_SPR"
TIMINGS = {"timings", "key"}  # wall-clock times and the cache key (which holds file times) may differ


def _uns_pose(args: list[str], avx512_off: bool) -> None:
    env = {k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}
    if avx512_off:
        env["NPY_DISABLE_CPU_FEATURES"] = AVX512
    run = subprocess.run([sys.executable, "-m", "uns_pose", *args], env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]


def _without_timings(record):
    if isinstance(record, dict):
        return {k: _without_timings(v) for k, v in record.items() if k not in TIMINGS}
    if isinstance(record, list):
        return [_without_timings(v) for v in record]
    return record


@pytest.mark.slow
def test_alignment_and_pose_are_bit_for_bit_the_same_on_both_numpy_dispatch_paths(five_cars, tmp_path):
    image = sorted((five_cars / "wild" / "car").glob("*.jpg"))[0]
    outs = {}
    for avx512_off in (False, True):
        out = outs[avx512_off] = tmp_path / ("avx512_off" if avx512_off else "default")
        common = ["--category", "car", "--data", str(five_cars), "--out", str(out), "--features", "offline"]
        _uns_pose(["align", *common], avx512_off)
        _uns_pose(["train", *common, "--train.learned.epochs", "2", "--train.image-size", "64", "--train.frames-per-video", "4"],
                  avx512_off)
        _uns_pose(["predict", str(image), "--category", "car", "--out", str(out), "--predictions", str(out / "predictions")], avx512_off)
    a, b = outs[False], outs[True]
    for mesh in sorted((a / "car").glob("*/neural_mesh.npz")):
        with np.load(mesh) as x, np.load(b / mesh.relative_to(a)) as y:
            assert all(np.array_equal(x[k], y[k]) for k in x.files), mesh.parent.name
    for record in ["car/alignment/summary.json", *(str(p.relative_to(a)) for p in sorted((a / "car/alignment/pairs").glob("*.json"))),
                   f"predictions/{image.stem}.json"]:
        assert _without_timings(json.loads((a / record).read_text())) == _without_timings(json.loads((b / record).read_text())), record
    assert (a / "car/pose/model.pt").read_bytes() == (b / "car/pose/model.pt").read_bytes()
