"""Fixtures of the inspector's tests: the tiny sample aligned and a one-epoch pose model (cached
once per session), a fresh state per test, a viser server on a free port."""

from __future__ import annotations

import time

import pytest

from uns_pose.features.backbone import FeatureConfig
from uns_pose.pose.config import FrozenHeadConfig, LearnedNetworkConfig, PoseTrainConfig
from viewer.__main__ import ViewerArgs, load
from viewer.headless import free_port

TINY_TRAIN = PoseTrainConfig(image_size=64, frozen=FrozenHeadConfig(epochs=1), frames_per_video=4, augment_variants=1,
                             learned=LearnedNetworkConfig(epochs=1))


@pytest.fixture(scope="session")
def viewer_args(tiny_sample, tmp_path_factory) -> ViewerArgs:
    args = ViewerArgs(category="car", data=tiny_sample, out=tmp_path_factory.mktemp("viewer_out"),
                      features=FeatureConfig(features="offline"), train=TINY_TRAIN)
    load(args, progress=False)  # runs prepare, align and train once; later loads hit the caches
    return args


@pytest.fixture
def states(viewer_args):
    """(AppState, PoseState), freshly loaded from the caches."""
    return load(viewer_args, progress=False)


def wait_for(condition, timeout: float = 120.0) -> bool:
    """Poll ``condition()`` until it holds (True) or ``timeout`` seconds pass (False). Generous:
    CI shares its machine, and a test waits on what happens, never on how fast."""
    end = time.time() + timeout
    while time.time() < end:
        if condition():
            return True
        time.sleep(0.02)
    return False


@pytest.fixture
def served(states):
    """(server, inspector, app state, pose state, url) of an app on a free port."""
    import viser

    from viewer.app import build_app

    state, pose_state = states
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    inspector = build_app(server, state, pose_state)
    inspector.worker.wait_idle(300)
    yield server, inspector, state, pose_state, f"http://127.0.0.1:{server.get_port()}"
    inspector.worker.wait_idle(300)  # no draw may land on a stopped server
    server.stop()

