"""Shared fixtures: paths to the embedded sample and to the real data in ../shared/data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_data"
SHARED_DATA = Path(os.environ.get("UNS_POSE_SHARED_DATA", REPO.parent / "shared" / "data"))

torch.set_num_threads(min(2, os.cpu_count() or 1))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data not found at {SHARED_DATA} (set UNS_POSE_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def sample_root() -> Path:
    assert (SAMPLE / "car" / "frame_annotations.jgz").is_file(), "sample_data/ is missing; run python -m uns_pose make-sample"
    return SAMPLE


@pytest.fixture(scope="session")
def tiny_sample(tmp_path_factory) -> Path:
    """A tiny generated dataset: 2 good videos + the 3 failing ones of 'car', 8 frames each."""
    from uns_pose.synthetic.generate import SampleConfig, make_sample

    root = tmp_path_factory.mktemp("tiny_sample")
    make_sample(SampleConfig(out=root, categories=("car",), videos_per_category=2, frames_per_video=8, wild_per_category=2,
                             image_sizes=((96, 128),)))
    return root


@pytest.fixture(scope="session")
def five_cars(tmp_path_factory) -> Path:
    """Five good generated cars (and the three the filters reject), 10 small frames each: enough
    videos for anchors to leave pairs out."""
    from uns_pose.synthetic.generate import SampleConfig, make_sample

    root = tmp_path_factory.mktemp("five_cars")
    make_sample(SampleConfig(out=root, categories=("car",), videos_per_category=5, frames_per_video=10, wild_per_category=1,
                             image_sizes=((96, 128),)))
    return root
