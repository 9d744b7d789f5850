"""Damaged frames are skipped and named; a video left with too few is rejected with that reason;
outputs of videos a later run drops are removed."""

from __future__ import annotations

import json

from tests.faults.conftest import align


def _frames(data, sequence):
    return sorted((data / "car" / sequence / "images").glob("*.jpg"))


def test_a_truncated_frame_and_a_missing_mask_are_skipped_by_name(damaged, capsys):
    data, out = damaged
    frame = _frames(data, "car_001")[3]
    frame.write_bytes(frame.read_bytes()[:100])
    mask = sorted((data / "car" / "car_002" / "masks").glob("*.png"))[5]
    mask.unlink()
    assert align(data, out) == 0
    printed = capsys.readouterr().out
    skipped = [line for line in printed.splitlines() if line.startswith("skipped ")]
    assert any(line.startswith("skipped car_001 frame ") and f"{frame} cannot be decoded" in line for line in skipped), printed
    assert any(line.startswith("skipped car_002 frame ") and f"mask {mask} is missing" in line for line in skipped), printed
    record = json.loads((out / "car" / "car_001" / "prepare.json").read_text())
    assert record["report"]["kept"] and len(record["report"]["skipped_frames"]) == 1
    summary = json.loads((out / "car" / "alignment" / "summary.json").read_text())
    assert {"car_001", "car_002"} <= set(summary["reference_from_source"])  # still aligned, from their good frames


def test_a_video_with_too_few_readable_frames_is_rejected_and_its_old_outputs_removed(damaged, capsys):
    data, out = damaged
    record = out / "car" / "alignment" / "car_002.json"
    assert json.loads(record.read_text())["status"] in ("aligned", "reference")  # from the first run
    for frame in _frames(data, "car_002")[:4]:  # 4 of 8 left: fewer than prepare's 5
        frame.write_bytes(b"")
    assert align(data, out) == 0
    printed = capsys.readouterr().out
    assert "car_002" in printed and "rejected by prepare: only 4 of 8 frames are readable (at least 5 needed)" in printed
    assert not record.exists() and not (out / "car" / "alignment" / "car_002.ply").exists()
    assert "car_002" not in json.loads((out / "car" / "alignment" / "summary.json").read_text())["reference_from_source"]


def test_an_empty_point_cloud_is_reported_on_the_console(damaged, capsys):
    data, out = damaged
    (data / "car" / "car_000" / "pointcloud.ply").write_bytes(b"")
    assert align(data, out) == 0
    table = [line for line in capsys.readouterr().out.splitlines() if line.startswith("car_000 ")]
    assert table and "pointcloud.ply" in table[-1], table
