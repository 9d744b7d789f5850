import json
import math
import os

import numpy as np
import pytest

from uns_pose.errors import UnsPoseError
from uns_pose.io import atomic_write_json, config_key, file_digest, json_float, read_mesh, to_jsonable, write_mesh
from uns_pose.layout import CategoryLayout


def test_json_is_strict_and_inf_has_one_encoding(tmp_path):
    payload = {"tau": math.inf, "low": -math.inf, "x": np.float32(0.5), "a": np.array([1.0, np.inf]), "p": tmp_path}
    atomic_write_json(tmp_path / "x.json", payload)
    text = (tmp_path / "x.json").read_text()
    data = json.loads(text, parse_constant=lambda name: pytest.fail(f"non-standard JSON constant {name}"))
    assert data["tau"] == "inf" and data["low"] == "-inf" and data["a"] == [1.0, "inf"] and data["p"] == str(tmp_path)
    assert json_float(data["tau"]) == math.inf and json_float(data["low"]) == -math.inf and json_float(0.25) == 0.25
    assert to_jsonable(float("nan")) == "nan"


def test_config_key_changes_with_the_config():
    assert config_key({"tau": 0.1}) == config_key({"tau": 0.1})
    assert config_key({"tau": 0.1}) != config_key({"tau": math.inf})


def test_mesh_round_trip_and_errors(tmp_path):
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    path = write_mesh(tmp_path / "m.ply", vertices, faces)
    v, f = read_mesh(path)
    np.testing.assert_array_equal(v, vertices)
    np.testing.assert_array_equal(f, faces)
    assert read_mesh(write_mesh(tmp_path / "m.glb", vertices, faces, np.full((4, 3), 200, np.uint8)))[1].shape == (4, 3)
    with pytest.raises(UnsPoseError, match="mesh file is missing"):
        read_mesh(tmp_path / "none.ply")
    (tmp_path / "bad.ply").write_text("not a mesh")
    with pytest.raises(UnsPoseError, match="bad.ply: not a readable mesh"):
        read_mesh(tmp_path / "bad.ply")


def test_file_digest_sees_a_rewrite_and_not_a_copy(tmp_path):
    assert file_digest(tmp_path / "none") is None
    (tmp_path / "f").write_bytes(b"abc")
    first = file_digest(tmp_path / "f")
    (tmp_path / "f").write_bytes(b"abcd")
    assert file_digest(tmp_path / "f") != first
    (tmp_path / "g").write_bytes(b"abc")  # another file (path, inode, mtime) with the first content
    assert file_digest(tmp_path / "g") == first
    os.utime(tmp_path / "g", ns=(1, 1))  # touched: the same content, the same digest
    assert file_digest(tmp_path / "g") == first


def test_layout_names_every_output_under_the_category():
    layout = CategoryLayout("out", "car")
    paths = [layout.filter_report, layout.prepare_config, layout.mesh("s"), layout.points_clean("s"), layout.prepare_record("s"),
             layout.neural_mesh("s"), layout.neural_mesh_key("s"), layout.alignment_summary, layout.alignment_record("s"),
             layout.canonical_mesh("s"), layout.overrides, layout.align_config, layout.pose_model, layout.train_record,
             layout.train_recording, layout.exports_dir]
    assert all(p.parts[:2] == ("out", "car") for p in paths) and len(set(paths)) == len(paths)
    assert layout.canonical_mesh("s") != layout.mesh("s")  # the canonical copy never overwrites the world-frame mesh
