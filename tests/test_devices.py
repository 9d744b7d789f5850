"""--device of every stage: resolved in one place, refused in one line where CUDA is absent, and
the pair solver, training and inference run with the device they are given (CPU here; the CUDA
equivalents are tests/cuda/)."""

import math

import numpy as np
import pytest
import torch

from uns_pose.devices import resolve_device
from uns_pose.errors import UnsPoseError


def test_auto_and_cpu():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA present: cuda is a valid device here")
def test_cuda_without_a_gpu_is_one_line():
    with pytest.raises(UnsPoseError, match="device 'cuda': torch sees no CUDA GPU here") as error:
        resolve_device("cuda")
    assert "\n" not in str(error.value) and "--device cpu" in str(error.value)


def test_unknown_device_names_the_choices():
    with pytest.raises(UnsPoseError, match="device 'gpu': expected auto, cpu or cuda"):
        resolve_device("gpu")


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA present")
def test_align_with_device_cuda_is_refused_before_any_work(tmp_path, capsys):
    from uns_pose.cli import main

    try:
        code = main(["align", "--category", "car", "--device", "cuda", "--out", str(tmp_path / "out")])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err[-1].startswith("error: device 'cuda'"), err
    assert not (tmp_path / "out").exists()


def test_pair_solver_keeps_its_tensors_on_its_device_and_hands_back_cpu_arrays():
    from tests.align.test_alignment import _mesh, _transformed_copy
    from uns_pose.align import AlignConfig, PairSolver

    source = _mesh()
    reference, _ = _transformed_copy(source)
    solver = PairSolver(source, reference, AlignConfig(num_hypotheses=64, tau=math.inf), device=torch.device("cpu"))
    assert solver.terms.source.device.type == "cpu" and solver.hypotheses.nn_source.device.type == "cpu"
    result = solver.solve()
    assert isinstance(result.reference_from_source, np.ndarray) and isinstance(result.losses, np.ndarray)
    assert solver.score(result.reference_from_source[None]).shape == (1,)


_STEP_FAULTS = """
import resource, torch
from uns_pose.devices import keep_freed_memory
assert keep_freed_memory()
def step():  # a training step's pattern: blocks of a few to tens of MB, allocated, used, freed
    held = [torch.ones(n) for n in (6 << 20, 2 << 20, 6 << 20, 1 << 20, 3 << 20)]  # 72 MB, 18,432 pages
    return sum(float(t[0]) for t in held)
step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    step()
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 10)
"""


@pytest.mark.skipif(__import__("platform").libc_ver()[0] != "glibc", reason="keep_freed_memory tunes glibc's malloc")
def test_freed_memory_is_reused_not_faulted_in_again():
    import subprocess
    import sys

    # Its own process: the setting is process-wide. Measured on 2-core machines of this project's
    # kind: 800-1,500 faults a step with it, 3,000-15,600 with glibc's defaults (which vary from
    # run to run); a step touches 18,432 pages.
    faults = subprocess.run([sys.executable, "-c", _STEP_FAULTS], capture_output=True, text=True, check=True).stdout
    assert float(faults) < 18_432 / 8
