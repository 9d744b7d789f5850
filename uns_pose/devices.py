"""Where the tensors of a stage live: ``--device auto|cpu|cuda`` of every stage resolves here.

``auto`` is CUDA when torch sees a GPU, else the CPU; ``cuda`` where there is none is refused in
one line before any work. Results leave a device only at a stage's boundary (transforms,
checkpoints, predictions are handed back on the CPU), never inside its loops.
On the CPU the numba kernels share the cores through :func:`launch_parallel_kernel`: one launch
at a time, on as many threads as torch may use.
"""

from __future__ import annotations

import threading
from typing import Literal

import torch

from uns_pose.errors import UnsPoseError

DeviceName = Literal["auto", "cpu", "cuda"]

# numba's default ("workqueue") threading layer must not be entered from two Python threads at
# once; the viewer scores in the background while the page re-scores, so launches are serialised.
_NUMBA_LAUNCH = threading.Lock()


def resolve_device(name: str) -> torch.device:
    """``auto``/``cpu``/``cuda`` (or ``cuda:N``) -> the torch device; UnsPoseError when CUDA is asked for and absent."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda" or name.startswith("cuda:"):
        if not torch.cuda.is_available():
            raise UnsPoseError(f"device {name!r}: torch sees no CUDA GPU here (torch {torch.__version__}, "
                               f"CUDA build {torch.version.cuda or 'none'}); use --device cpu or auto")
        return torch.device(name)
    raise UnsPoseError(f"device {name!r}: expected auto, cpu or cuda")


def launch_parallel_kernel(kernel, *arrays):
    """Run a numba ``parallel=True`` kernel on as many threads as torch may use (1 inside a Ray
    task of one CPU), never more than numba has, one launch at a time."""
    from numba import get_num_threads, set_num_threads

    with _NUMBA_LAUNCH:
        previous = get_num_threads()
        set_num_threads(max(1, min(torch.get_num_threads(), previous)))
        try:
            return kernel(*arrays)
        finally:
            set_num_threads(previous)


def cpu_kernels() -> str:
    """One line naming the SIMD kernels numpy and torch take on this CPU (benchmarks print it
    beside their figures; the project's results are the same on either path, see
    :mod:`uns_pose.choice`), e.g. "numpy X86_V3 X86_V4 AVX512_ICL, torch AVX512"."""
    import os

    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    numpy_paths = " ".join(k for k in __cpu_dispatch__ if __cpu_features__.get(k)) or "baseline only"
    disabled = os.environ.get("NPY_DISABLE_CPU_FEATURES")
    return (f"numpy {numpy_paths}" + (f" (NPY_DISABLE_CPU_FEATURES={disabled})" if disabled else "")
            + f", torch {torch.backends.cpu.get_cpu_capability()}")


# glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def keep_freed_memory(device: torch.device | str = "cpu", largest_mapped: int = 32 << 20, trim: int = 1 << 30) -> bool:
    """Where ``device`` is the CPU, have glibc's malloc reuse freed memory rather than hand it back
    to the kernel: blocks up to ``largest_mapped`` bytes come from the heap (glibc's ceiling, 32 MB)
    and the heap's free top is returned only past ``trim`` bytes. A training step frees and
    reallocates hundreds of MB of activations, which otherwise come back as fresh pages the kernel
    must zero (docs/decisions.md). Process-wide and idempotent; the numbers computed are unchanged.
    Returns False (and changes nothing) on another device or where the C library is not glibc."""
    import ctypes
    import platform

    if torch.device(device).type != "cpu" or platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(None)
    # The mmap threshold first: a trim threshold set alone pins it at 128 KB, and every large
    # block is then mapped afresh (1.0 s a step).
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, largest_mapped)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, trim))
