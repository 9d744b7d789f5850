"""Damaged caches are misses: one notice naming the file, the entry recomputed, the rest reused."""

from __future__ import annotations

import json
import shutil

from tests.faults.conftest import align, stamps


def test_a_truncated_neural_mesh_is_rebuilt_and_the_others_reused(damaged, capsys):
    data, out = damaged
    cache = out / "car" / "car_000" / "neural_mesh.npz"
    others = {k: v for k, v in stamps(out, "neural_mesh.npz").items() if "car_000" not in k}
    prepared = stamps(out, "prepare.json")
    cache.write_bytes(cache.read_bytes()[: cache.stat().st_size // 2])
    assert align(data, out) == 0
    printed = capsys.readouterr().out
    assert f"notice: cache {cache} does not load" in printed and "recomputing it" in printed
    assert {k: v for k, v in stamps(out, "neural_mesh.npz").items() if "car_000" not in k} == others  # reused, not rewritten
    assert stamps(out, "prepare.json") == prepared
    assert len(cache.read_bytes()) > 0 and "car_000" in printed.split("results in")[0]


def test_damaged_summary_prepare_record_and_mesh_key_are_recomputed(damaged, capsys):
    data, out = damaged
    summary = out / "car" / "alignment" / "summary.json"
    record = out / "car" / "car_001" / "prepare.json"
    key = out / "car" / "car_002" / "neural_mesh.key"
    summary.write_text('{"key": "abc", "reference"')  # truncated JSON
    record.write_text(json.dumps({"key": "x"}))  # valid JSON, missing fields
    key.write_bytes(b"\xff\xfe\x00")  # not text
    assert align(data, out) == 0
    printed = capsys.readouterr().out
    for path in (summary, record, key):
        assert f"notice: cache {path} does not load" in printed
    assert json.loads(summary.read_text())["reference"].startswith("car_")


def test_a_copied_and_moved_out_keeps_every_cache(three_cars, tmp_path, capsys):
    data, out = three_cars
    # As `cp -r` copies: every file new, with a new mtime (shutil.copytree's default copy2 would keep them)
    shutil.copytree(data, tmp_path / "data", copy_function=shutil.copyfile)
    shutil.copytree(out, tmp_path / "copied", copy_function=shutil.copyfile)
    moved = (tmp_path / "copied").rename(tmp_path / "moved")
    caches = {pattern: stamps(moved, pattern) for pattern in ("prepare.json", "neural_mesh.npz", "*__*.json", "summary.json")}
    assert all(caches.values())
    assert align(tmp_path / "data", moved) == 0
    assert "[cached]" in capsys.readouterr().out
    assert {pattern: stamps(moved, pattern) for pattern in caches} == caches  # nothing recomputed, nothing rewritten


def test_a_frame_whose_content_changed_rebuilds_that_videos_neural_mesh_only(damaged):
    from PIL import Image, ImageOps

    data, out = damaged
    frame = sorted((data / "car" / "car_000" / "images").iterdir())[0]
    ImageOps.invert(Image.open(frame).convert("RGB")).save(frame)  # the same size, other content
    meshes = stamps(out, "neural_mesh.npz")
    assert align(data, out) == 0
    after = stamps(out, "neural_mesh.npz")
    changed = {k for k in meshes if after[k] != meshes[k]}
    assert changed == {"car/car_000/neural_mesh.npz"}  # the features are sampled from the frames: a new frame, new features
