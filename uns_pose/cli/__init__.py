"""``python -m uns_pose <stage>``: one subcommand per pipeline stage, options from its config."""

from __future__ import annotations

import signal
import sys
import threading
from typing import Annotated, Union

import tyro

from uns_pose.cli.commands import Align, Evaluate, MakeSample, Predict, Prepare, Sfm, Train
from uns_pose.errors import UnsPoseError

Command = Union[
    Annotated[MakeSample, tyro.conf.subcommand("make-sample", description=MakeSample.__doc__)],
    Annotated[Sfm, tyro.conf.subcommand("sfm", description=Sfm.__doc__)],
    Annotated[Prepare, tyro.conf.subcommand("prepare", description=Prepare.__doc__)],
    Annotated[Align, tyro.conf.subcommand("align", description=Align.__doc__)],
    Annotated[Train, tyro.conf.subcommand("train", description=Train.__doc__)],
    Annotated[Predict, tyro.conf.subcommand("predict", description=Predict.__doc__)],
    Annotated[Evaluate, tyro.conf.subcommand("evaluate", description=Evaluate.__doc__)],
]


def main(argv: list[str] | None = None) -> int:
    command = tyro.cli(Command, args=argv, prog="python -m uns_pose",
                       description="uns-pose: category-level 3D pose from object-centric videos, without pose labels.")
    if hasattr(signal, "SIGXFSZ") and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a file-size limit is then an error we report, not a kill
    try:
        command.main()
    except UnsPoseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
