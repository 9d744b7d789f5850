"""Where the tensors of a stage live: ``--device auto|cpu|cuda`` of every stage resolves here.

``auto`` is CUDA when torch sees a GPU, else the CPU; ``cuda`` where there is none is refused in
one line before any work. Results leave a device only at a stage's boundary (transforms,
checkpoints, predictions are handed back on the CPU), never inside its loops.
"""

from __future__ import annotations

from typing import Literal

import torch

from uns_pose.errors import UnsPoseError

DeviceName = Literal["auto", "cpu", "cuda"]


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
