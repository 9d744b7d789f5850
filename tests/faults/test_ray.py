"""The per-video and per-pair stages on Ray (a local Ray of 2 CPUs on 127.0.0.1, started here):
the same alignment as ``local``, an interrupted or killed run that resumes from its solved pairs, a video
whose task fails skipped by name, a task that raises stopping the run by name, and an address
where no Ray answers refused in one line before anything is written."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.faults.conftest import stamps
from uns_pose.align.pairs import DiskPairCache
from uns_pose.cli import main as cli_main
from uns_pose.errors import UnsPoseError
from uns_pose.execution import ExecutorConfig, TaskError, make_executor

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, configure_logging=False, _node_ip_address="127.0.0.1")
    yield
    ray.shutdown()


def ray_align(data, out, *extra) -> int:
    return cli_main(["align", "--category", "car", "--data", str(data), "--out", str(out), "--features", "offline", "--executor", "ray",
                     *extra])


def transforms(out) -> dict:
    return json.loads((out / "car" / "alignment" / "summary.json").read_text())["reference_from_source"]


def test_ray_aligns_a_category_exactly_as_local(three_cars, tmp_path, local_ray):
    data, local_out = three_cars
    assert ray_align(data, tmp_path / "out") == 0  # prepare, neural meshes and pairs all as Ray tasks
    expected, got = transforms(local_out), transforms(tmp_path / "out")
    assert sorted(got) == sorted(expected)
    for seq, T in expected.items():
        np.testing.assert_array_equal(np.asarray(got[seq]), np.asarray(T), err_msg=seq)


def test_an_interrupted_ray_align_resumes_without_solving_its_pairs_again(damaged, monkeypatch, local_ray):
    data, out = damaged
    alignment = out / "car" / "alignment"
    expected = transforms(out)
    shutil.rmtree(alignment)
    put = DiskPairCache.put

    def stop_after_the_first(self, *args):
        put(self, *args)
        raise KeyboardInterrupt  # as Ctrl-C in the driver, with tasks still running

    monkeypatch.setattr(DiskPairCache, "put", stop_after_the_first)
    with pytest.raises(KeyboardInterrupt):
        ray_align(data, out, "--pairs-per-task", "1")
    solved = stamps(alignment / "pairs", "*.json")
    assert len(solved) == 1 and not (alignment / "summary.json").exists()

    monkeypatch.setattr(DiskPairCache, "put", put)
    assert ray_align(data, out, "--pairs-per-task", "1") == 0
    after = stamps(alignment / "pairs", "*.json")
    assert len(after) == 3 and all(after[name] == mtime for name, mtime in solved.items())  # reused, not solved again
    for seq, T in expected.items():
        np.testing.assert_array_equal(np.asarray(transforms(out)[seq]), np.asarray(T), err_msg=seq)


def test_a_killed_ray_align_process_resumes_without_solving_its_pairs_again(damaged, local_ray):
    """SIGKILL of the whole driver process (no handler, no atexit runs), as an OOM kill or a lost
    machine would stop it: the pairs it wrote are kept and reused, the rerun finishes the rest."""
    data, out = damaged
    alignment = out / "car" / "alignment"
    expected = transforms(out)
    shutil.rmtree(alignment)
    command = [sys.executable, "-m", "uns_pose", "align", "--category", "car", "--data", str(data), "--out", str(out),
               "--features", "offline", "--executor", "ray", "--num-cpus", "1", "--pairs-per-task", "1"]
    driver = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pairs = alignment / "pairs"
    while not (pairs.is_dir() and any(pairs.glob("*.json"))):  # atomic writes: a .json here is complete
        assert driver.poll() is None, "align ended before it wrote a pair"
        time.sleep(0.002)
    driver.kill()
    driver.wait()
    solved = stamps(pairs, "*.json")
    # Killed within milliseconds of its first pair, while the next ones take ~0.1 s each; on a
    # stalled machine it may have got further, and the rerun must still reuse whatever it wrote.
    assert solved
    assert ray_align(data, out, "--pairs-per-task", "1") == 0
    after = stamps(pairs, "*.json")
    assert len(after) == 3 and all(after[name] == mtime for name, mtime in solved.items())
    for seq, T in expected.items():
        np.testing.assert_array_equal(np.asarray(transforms(out)[seq]), np.asarray(T), err_msg=seq)


def test_a_video_whose_ray_task_fails_is_reported_and_skipped(damaged, capsys, local_ray):
    data, out = damaged
    (data / "car" / "car_000" / "pointcloud.ply").write_bytes(b"")
    assert ray_align(data, out) == 0
    table = [line for line in capsys.readouterr().out.splitlines() if line.startswith("car_000 ")]
    assert table and "pointcloud.ply" in table[-1], table
    assert "car_000" not in transforms(out) and len(transforms(out)) == 2


def _task(name: str) -> str:
    if name == "bad input":
        raise UnsPoseError("bad input: expected something else")
    if name == "bug":
        raise ValueError("a bug")
    return name.upper()


def test_a_ray_task_that_raises_names_its_item_and_stops(local_ray):
    executor = make_executor(ExecutorConfig(executor="ray"))
    names = ["a", "bad input", "b"]
    results = dict(executor.map(_task, [(n,) for n in names], names, desc="test"))
    assert results[0] == "A" and results[2] == "B" and isinstance(results[1], UnsPoseError)  # bad input comes back as data
    with pytest.raises(TaskError, match="test: bug failed: ValueError: a bug") as failure:
        list(executor.map(_task, [(n,) for n in ["a", "bug", "b"]], ["a", "bug", "b"], desc="test"))
    assert failure.value.name == "bug"


def test_a_ray_address_that_does_not_answer_is_one_line_and_writes_nothing(damaged, capsys):
    data, out = damaged
    before = stamps(out, "*")
    assert ray_align(data, out, "--ray-address", "127.0.0.1:1") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [err[-1]] and "ray address '127.0.0.1:1': no Ray cluster answers there" in err[-1], err
    assert stamps(out, "*") == before


def test_two_rounds_of_anchors_on_ray_solve_the_second_round_as_tasks_and_equal_local(tmp_path, local_ray):
    from uns_pose.synthetic.generate import SampleConfig, make_sample

    data = tmp_path / "data"
    make_sample(SampleConfig(out=data, categories=("car",), videos_per_category=4, frames_per_video=8, wild_per_category=1,
                             failing_videos=False, image_sizes=((96, 128),)))
    anchors = ["--pairs", "anchors", "--anchors", "2"]
    assert cli_main(["align", "--category", "car", "--data", str(data), "--out", str(tmp_path / "local"), "--features", "offline",
                     *anchors]) == 0
    assert ray_align(data, tmp_path / "ray", *anchors) == 0
    expected, got = transforms(tmp_path / "local"), transforms(tmp_path / "ray")
    assert sorted(got) == sorted(expected) and len(got) == 4
    for seq, T in expected.items():
        np.testing.assert_array_equal(np.asarray(got[seq]), np.asarray(T), err_msg=seq)
    # 2 anchors align 5 of the 6 pairs; with 2 anchors no anchor can be scored, so both other videos join and the 6th is solved
    for out in ("local", "ray"):
        assert len(list((tmp_path / out / "car" / "alignment" / "pairs").glob("*.json"))) == 6, out


def test_ray_scores_the_repairs_pairs_as_this_process_does(three_cars, local_ray):
    from uns_pose.align.config import AlignConfig
    from uns_pose.align.pairs import DiskPairCache, ExecutorPairTasks
    from uns_pose.align.solvers import pair_loss_of
    from uns_pose.align.stage import AlignStageConfig
    from uns_pose.features.backbone import FeatureConfig
    from uns_pose.features.neural_mesh import NeuralMesh

    data, out = three_cars
    config = AlignStageConfig(category="car", data=data, out=out, features=FeatureConfig(features="offline"),
                              execution=ExecutorConfig(executor="ray", pairs_per_task=1))
    names = sorted(p.parent.name for p in (out / "car").glob("*/neural_mesh.npz"))
    assert len(names) == 3
    meshes = {s: NeuralMesh.load(config.layout.neural_mesh(s)) for s in names}
    rng = np.random.default_rng(0)
    requests = []
    for source, target in [(names[0], names[1]), (names[1], names[0]), (names[2], names[0]), (names[0], names[1])]:
        T = np.tile(np.eye(4), (3, 1, 1))
        T[:, :3, 3] = rng.normal(scale=0.05, size=(3, 3))
        requests.append((source, target, T))
    tasks = ExecutorPairTasks(config, make_executor(config.execution), DiskPairCache(config.layout, AlignConfig(), "offline"),
                              progress=False)
    got = tasks.score(requests, 1.0, float("inf"))
    here = pair_loss_of({}, 1.0, float("inf"), meshes, AlignConfig())  # no solvers: every pair from its terms, as the tasks do
    for (source, target, T), loss in zip(requests, got):
        np.testing.assert_allclose(loss, here(source, target, T), rtol=1e-6, err_msg=f"{source} -> {target}")
