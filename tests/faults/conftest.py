"""Fault injection: a small generated category, copied per test so each damages its own data and
outputs, and the real CLI run on it."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from uns_pose.cli import main as cli_main


@pytest.fixture(scope="session")
def three_cars(tmp_path_factory) -> tuple[Path, Path]:
    """(data, out): 3 good car videos (+ the 3 built to fail), 8 frames each, already aligned once."""
    from uns_pose.synthetic.generate import SampleConfig, make_sample

    root = tmp_path_factory.mktemp("three_cars")
    data, out = root / "data", root / "out"
    make_sample(SampleConfig(out=data, categories=("car",), videos_per_category=3, frames_per_video=8, wild_per_category=1,
                             image_sizes=((96, 128),)))
    assert cli_main(["align", "--category", "car", "--data", str(data), "--out", str(out), "--features", "offline"]) == 0
    return data, out


@pytest.fixture
def damaged(three_cars, tmp_path) -> tuple[Path, Path]:
    """A private copy of (data, out) for one test to damage."""
    data, out = three_cars
    shutil.copytree(data, tmp_path / "data")
    shutil.copytree(out, tmp_path / "out")
    return tmp_path / "data", tmp_path / "out"


def align(data: Path, out: Path) -> int:
    return cli_main(["align", "--category", "car", "--data", str(data), "--out", str(out), "--features", "offline"])


def stamps(folder: Path, pattern: str) -> dict[str, int]:
    """{relative path: mtime_ns} of the files matching ``pattern`` under ``folder``."""
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in sorted(folder.rglob(pattern))}
