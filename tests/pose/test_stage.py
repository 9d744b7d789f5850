import json

import cv2
import numpy as np
import pytest
import torch

from uns_pose.cli import main as cli_main
from uns_pose.errors import UnsPoseError
from uns_pose.pose.checkpoint import load_checkpoint


@pytest.fixture(scope="module")
def trained(tiny_sample, tmp_path_factory):
    out = tmp_path_factory.mktemp("pose_out")
    rrd = out / "run.rrd"
    # Two epochs over 4 frames a video train too few of a subdivided template's vertices for its
    # scores to mean anything: the alignment's mesh as it is.
    code = cli_main(
        [
            "train",
            "--category",
            "car",
            "--data",
            str(tiny_sample),
            "--out",
            str(out),
            "--features",
            "offline",
            "--train.network",
            "frozen",
            "--train.image-size",
            "112",
            "--train.frozen.epochs",
            "2",
            "--train.template-edge",
            "None",
            "--train.frames-per-video",
            "4",
            "--rerun-out",
            str(rrd),
        ]
    )
    assert code == 0
    return tiny_sample, out, rrd


def test_the_learned_network_trains_saves_and_predicts(tiny_sample, tmp_path, capsys):
    """The default with the offline descriptors: a dense network trained end to end from the frames."""
    rrd = tmp_path / "learned.rrd"
    args = ["--category", "car", "--data", str(tiny_sample), "--out", str(tmp_path), "--features", "offline"]
    assert cli_main(["train", *args, "--train.learned.epochs", "2", "--train.image-size", "64", "--train.frames-per-video", "4",
                     "--rerun-out", str(rrd)]) == 0
    ckpt = load_checkpoint(tmp_path / "car" / "pose" / "model.pt")
    frames = ckpt.train_config["training_frames"]
    # the learned network's epochs, not the frozen head's
    assert f"(learned_efficientnet_lite0 features, 64 px, 2 epochs over {frames} frames)" in capsys.readouterr().out
    assert ckpt.backbone == "learned_efficientnet_lite0" and ckpt.image_size == 64 and not ckpt.use_stem and ckpt.model.learned
    assert bool(ckpt.model.viewpoint_trained)  # the viewpoint head was fitted and is saved as such
    image = sorted((tiny_sample / "wild" / "car").glob("*.jpg"))[0]
    assert cli_main(["predict", str(image), "--category", "car", "--out", str(tmp_path), "--predictions", str(tmp_path / "pred")]) == 0
    record = json.loads((tmp_path / "pred" / f"{image.stem}.json").read_text())
    assert -1.0 <= record["score"] <= 1.0 and np.asarray(record["R"]).shape == (3, 3)
    # "no object" from the training frames' appearance, calibrated label-free, carried in the checkpoint
    bank = ckpt.presence
    assert bank.embeddings.shape == (len(bank.sequences), 1280) and len(bank.present) == len(bank.absent) == len(bank.sequences)
    np.testing.assert_allclose(np.linalg.norm(bank.embeddings, axis=1), 1, atol=1e-2)  # unit, as stored in float16
    assert 0 <= bank.auroc <= 1 and record["appearance_threshold"] == bank.threshold
    if record["score"] > -1:
        assert record["object_found"] == (record["appearance"] >= bank.threshold)
    else:
        assert record["object_found"] is False and record["appearance"] is None
    if record["score"] > -1:  # an object was found: the pose's viewpoint beside the head's
        v = record["viewpoint"]
        assert set(v) == {"azimuth", "elevation", "head_azimuth", "head_azimuth_p", "head_elevation"}
        assert -180 <= v["head_azimuth"] < 180 and -90 <= v["head_elevation"] <= 90 and 0 < v["head_azimuth_p"] <= 1


def test_training_writes_a_checkpoint_that_loads_with_weights_only(trained):
    _, out, _ = trained
    path = out / "car" / "pose" / "model.pt"
    torch.load(path, weights_only=True)
    ckpt = load_checkpoint(path)
    assert ckpt.backbone == "offline" and ckpt.image_size == 112 and ckpt.use_stem
    assert ckpt.model.vertex_features.shape == (len(ckpt.template.vertices), 128)


def test_rerun_recording_reads_back(trained):
    import rerun.chunk as rc

    _, _, rrd = trained
    summary = rc.RrdReader(rrd).store().summary()
    rows, counts = {}, {}
    for line in summary.splitlines():  # one line per chunk; an entity may span several
        entity = line.split()[0]
        rows[entity] = rows.get(entity, "") + line
        counts[entity] = counts.get(entity, 0) + int(line.split("rows=")[1].split()[0])
    assert "/train/loss" in rows and "/train/lr" in rows and "/template/mesh" in rows
    assert "/samples/image" in rows and "/samples/image/correspondences" in rows
    n_loss = counts["/train/loss"]
    assert n_loss >= 2  # 2 epochs x 1 batch at least
    assert "Mesh3D:vertex_colors" in rows["/template/mesh"]
    assert "/eval/acc30" in rows  # per-epoch metrics on the sample's labelled test images


def test_predict_writes_pose_and_overlay(trained, tmp_path):
    data, out, _ = trained
    images = sorted((data / "wild" / "car").glob("*.jpg"))
    assert cli_main(["predict", *map(str, images), "--category", "car", "--out", str(out), "--predictions", str(tmp_path)]) == 0
    record = json.loads((tmp_path / f"{images[0].stem}.json").read_text())
    R = np.asarray(record["R"])
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and len(record["t"]) == 3 and np.asarray(record["K"]).shape == (3, 3)
    assert -1.0 <= record["score"] <= 1.0
    overlay = cv2.imread(str(tmp_path / f"{images[0].stem}_overlay.png"))
    assert overlay is not None and overlay.shape[:2] == cv2.imread(str(images[0])).shape[:2]


def test_odd_images_and_bad_checkpoints(trained, tmp_path):
    data, out, _ = trained
    base = cv2.imread(str(sorted((data / "wild" / "car").glob("*.jpg"))[0]))
    cv2.imwrite(str(tmp_path / "gray.png"), cv2.cvtColor(base, cv2.COLOR_BGR2GRAY))
    cv2.imwrite(str(tmp_path / "rgba.png"), cv2.cvtColor(base, cv2.COLOR_BGR2BGRA))
    cv2.imwrite(str(tmp_path / "deep.png"), base.astype(np.uint16) * 257)
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((120, 160, 3), 127, np.uint8))
    cv2.imwrite(str(tmp_path / "tiny.png"), base[:8, :8])
    args = ["--category", "car", "--out", str(out), "--predictions", str(tmp_path / "pred")]
    assert cli_main(["predict", *(str(tmp_path / n) for n in ("gray.png", "rgba.png", "deep.png", "blank.png")), *args]) == 0
    blank = json.loads((tmp_path / "pred" / "blank.json").read_text())
    gray = json.loads((tmp_path / "pred" / "gray.json").read_text())
    assert blank["score"] < 0.5 and blank["score"] <= gray["score"]  # no object: an honest low score
    assert cli_main(["predict", str(tmp_path / "tiny.png"), *args]) == 2
    torch.save({"format": "something else"}, tmp_path / "bad.pt")
    with pytest.raises(UnsPoseError, match="not a uns_pose pose checkpoint"):
        load_checkpoint(tmp_path / "bad.pt")
    torch.save({"format": "uns_pose.pose/1"}, tmp_path / "old.pt")
    with pytest.raises(UnsPoseError, match="older network.*train again"):
        load_checkpoint(tmp_path / "old.pt")
    (tmp_path / "corrupt.pt").write_bytes(b"garbage")
    with pytest.raises(UnsPoseError, match="cannot load checkpoint"):
        load_checkpoint(tmp_path / "corrupt.pt")
    payload = torch.load(out / "car" / "pose" / "model.pt", weights_only=True)
    payload["backbone_dim"] = 99
    torch.save(payload, tmp_path / "mismatch.pt")
    with pytest.raises(UnsPoseError, match="does not match the model"):
        load_checkpoint(tmp_path / "mismatch.pt")
    # A model of another category is refused by name.
    image = str(tmp_path / "gray.png")
    checkpoint = str(out / "car" / "pose" / "model.pt")
    assert cli_main(["predict", image, "--category", "chair", "--checkpoint", checkpoint, "--predictions", str(tmp_path / "pred")]) == 2


def test_predict_fails_per_image_and_keeps_the_good_ones(trained, tmp_path, capsys):
    data, out, _ = trained
    good = sorted((data / "wild" / "car").glob("*.jpg"))[:2]
    (tmp_path / "notes.jpg").write_text("not an image")
    images = [str(good[0]), str(tmp_path / "notes.jpg"), str(good[1])]
    code = cli_main(["predict", *images, "--category", "car", "--out", str(out), "--predictions", str(tmp_path / "pred")])
    captured = capsys.readouterr()
    assert code == 2
    assert all((tmp_path / "pred" / f"{p.stem}.json").is_file() and (tmp_path / "pred" / f"{p.stem}_overlay.png").is_file() for p in good)
    assert not (tmp_path / "pred" / "notes.json").exists()
    errors = [line for line in captured.err.splitlines() if line.startswith("error:")]
    assert len(errors) == 2 and "notes.jpg" in errors[0] and errors[1].startswith("error: 1 of 3 images failed")
    assert sum(f"{p}: score" in captured.out for p in good) == 2


def test_evaluate_pose_on_the_sample_and_a_pascal3d_fixture(trained, tmp_path, capsys):
    import shutil

    from scipy.io import savemat

    data, out, _ = trained
    args = ["--category", "car", "--data", str(data), "--out", str(out)]
    assert cli_main(["evaluate", "--task", "pose", *args]) == 0
    table = capsys.readouterr().out
    assert "| car | sample | ours |" in table and "| car | sample | paper |" in table
    image = sorted((data / "wild" / "car").glob("*.jpg"))[0]
    (tmp_path / "Images" / "car_imagenet").mkdir(parents=True)
    (tmp_path / "Annotations" / "car_imagenet").mkdir(parents=True)
    shutil.copy(image, tmp_path / "Images" / "car_imagenet" / "x.jpg")
    savemat(tmp_path / "Annotations" / "car_imagenet" / "x.mat", {"record": {"filename": "x.jpg", "objects": {
        "class": "car", "bbox": np.array([10.0, 10.0, 120.0, 100.0]), "truncated": 0, "occluded": 0, "difficult": 0,
        "viewpoint": {"azimuth": 30.0, "elevation": 10.0, "theta": 0.0, "distance": 5.0}}}})
    reference = load_checkpoint(out / "car" / "pose" / "model.pt").template.reference
    label = data / "labels" / "car" / f"{reference}.json"
    assert (
        cli_main(["evaluate", "--task", "pose", "--dataset", "pascal3d", "--root", str(tmp_path), "--reference-label", str(label), *args])
        == 0
    )
    assert "| car | pascal3d | GT box | 1 |" in capsys.readouterr().out
    assert cli_main(["evaluate", "--task", "pose", "--dataset", "pascal3d", *args]) == 2
