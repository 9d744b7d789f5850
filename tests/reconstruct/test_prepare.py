import gzip
import json
import shutil

import cv2
import numpy as np
import pytest
import trimesh

from uns_pose.cli import main as cli_main
from uns_pose.data.images import write_point_cloud
from uns_pose.reconstruct.prepare import PrepareConfig, format_table, prepare_category


def test_prepare_sample_car_end_to_end(sample_root, tmp_path):
    report = prepare_category(PrepareConfig(category="car", data=sample_root, out=tmp_path), progress=False)
    by_name = {v.sequence: v for v in report.videos}
    assert "object too far: mean span" in by_name["car_far"].reason and not by_name["car_far"].kept
    assert "not centred" in by_name["car_offcenter"].reason and not by_name["car_offcenter"].kept
    assert "viewpoints" in by_name["car_narrow"].reason and not by_name["car_narrow"].kept
    kept = [v for v in report.videos if v.kept]
    assert len(kept) >= 12
    for v in kept:
        mesh = trimesh.load(tmp_path / "car" / v.sequence / "mesh.ply", process=False)
        assert len(mesh.faces) <= 500 and mesh.is_watertight and v.watertight
        assert v.points_kept < v.points_in  # background points were cleaned away
    saved = json.loads((tmp_path / "car" / "filter.json").read_text())
    assert set(saved["videos"]) == set(by_name)
    assert saved["videos"]["car_narrow"]["rules"]["viewpoint_coverage"]["passed"] is False
    table = format_table(report)
    assert "car_far" in table and "watertight" in table


@pytest.fixture()
def broken(tiny_sample, tmp_path):
    """A copy of the tiny sample with one defect per video; returns (data root, out root)."""
    data = tmp_path / "data"
    shutil.copytree(tiny_sample / "car", data / "car")
    return data, tmp_path / "out"


def test_damaged_frames_are_skipped_by_name_and_resume_after_a_fix(broken):
    data, out = broken
    config = PrepareConfig(category="car", data=data, out=out)
    first = prepare_category(config, progress=False)
    assert all(v.error is None for v in first.videos)

    seq0, seq1 = data / "car" / "car_000", data / "car" / "car_001"
    frame = seq0 / "images" / "frame000002.jpg"
    original = frame.read_bytes()
    frame.write_bytes(original[: len(original) // 3])  # truncated JPEG
    mask = seq1 / "masks" / "frame000003.png"
    original_mask = mask.read_bytes()
    cv2.imwrite(str(mask), np.zeros((20, 20), np.uint8))

    second = prepare_category(config, progress=False)
    by_name = {v.sequence: v for v in second.videos}
    (why0,), (why1,) = by_name["car_000"].skipped_frames.values(), by_name["car_001"].skipped_frames.values()
    assert f"{frame} cannot be decoded" in why0 and by_name["car_000"].skipped() == [2]
    assert why1.startswith(f"mask {mask}: size does not match the annotated 96x128") and by_name["car_001"].skipped() == [3]
    assert by_name["car_000"].kept and by_name["car_001"].kept  # from their other 7 frames
    assert all(by_name[s].cached for s in ("car_far", "car_narrow", "car_offcenter"))
    assert f"skipped car_000 frame 2: {frame} cannot be decoded" in format_table(second)

    frame.unlink()
    missing = prepare_category(config, progress=False)
    assert "is missing" in {v.sequence: v for v in missing.videos}["car_000"].skipped_frames[2]

    frame.write_bytes(original)
    mask.write_bytes(original_mask)
    fixed = prepare_category(config, progress=False)
    by_name = {v.sequence: v for v in fixed.videos}
    assert by_name["car_000"].kept and by_name["car_001"].kept
    assert not by_name["car_000"].cached and by_name["car_far"].cached


def test_no_points_left_after_cleaning(broken):
    data, out = broken
    far_away = np.random.default_rng(0).normal(size=(500, 3)) * 0.01 + 1e4
    write_point_cloud(data / "car" / "car_000" / "pointcloud.ply", far_away)
    report = prepare_category(PrepareConfig(category="car", data=data, out=out), progress=False)
    error = {v.sequence: v for v in report.videos}["car_000"].error
    assert "sequence car_000" in error and "0 of 500 points left after cleaning" in error
    assert {v.sequence: v for v in report.videos}["car_001"].kept


def test_short_sequence_and_nan_camera_do_not_stop_the_others(broken):
    data, out = broken
    jgz = data / "car" / "frame_annotations.jgz"
    records = json.loads(gzip.decompress(jgz.read_bytes()))
    records = [r for r in records if not (r["sequence_name"] == "car_001" and r["frame_number"] > 2)]
    for r in records:
        if r["sequence_name"] == "car_000":
            r["viewpoint"]["T"][2] = float("nan")
    jgz.write_bytes(gzip.compress(json.dumps(records).encode()))
    report = prepare_category(PrepareConfig(category="car", data=data, out=out), progress=False)
    by_name = {v.sequence: v for v in report.videos}
    assert "non-finite camera" in by_name["car_000"].error
    assert "expected at least 3" in by_name["car_001"].error
    assert not by_name["car_far"].kept and by_name["car_far"].error is None
    assert set(json.loads((out / "car" / "filter.json").read_text())["videos"]) == set(by_name)


def test_cli_errors_are_one_line(broken, capsys):
    data, out = broken
    assert cli_main(["prepare", "--category", "bike", "--data", str(data), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: unknown category 'bike'") and "known categories: car" in err and "\n" not in err
    (data / "car" / "frame_annotations.jgz").write_bytes(b"")
    assert cli_main(["prepare", "--category", "car", "--data", str(data), "--out", str(out)]) == 2
    assert "frame_annotations.jgz" in capsys.readouterr().err
