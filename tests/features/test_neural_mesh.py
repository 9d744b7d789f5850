import numpy as np
import pytest
import torch
import trimesh

from uns_pose.data.co3d import read_video
from uns_pose.errors import UnsPoseError
from uns_pose.features.backbone import FeatureConfig, make_extractor
from uns_pose.features.dinov2 import DinoV2
from uns_pose.features.neural_mesh import NeuralMesh, NeuralMeshConfig, build_neural_mesh, visible_vertices
from uns_pose.features.offline import DIM, offline_descriptors
from uns_pose.geometry.crop import crop_around_mask


def test_offline_descriptors_on_the_patch_grid():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (448, 448, 3), dtype=np.uint8)
    mask = np.zeros((448, 448), np.float32)
    mask[100:300, 120:330] = 1
    d = offline_descriptors(image, mask)
    assert d.shape == (DIM, 32, 32) and torch.isfinite(d).all()
    assert d[-1, 0, 0] == 0 and d[-1, 14, 15] == pytest.approx(2.0)  # mask-value channel (x2 weight)
    assert offline_descriptors(image, None)[-3:].abs().sum() == 0


def test_auto_falls_back_to_offline_with_a_notice(monkeypatch, tmp_path):
    from uns_pose.features import backbone, imagenet

    monkeypatch.setenv("UNS_POSE_OFFLINE", "1")
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    monkeypatch.setattr(imagenet, "shipped_weights_path", lambda arch: None)  # no ImageNet CNN installed either
    monkeypatch.setattr(backbone, "_NOTIFIED", set())
    notes = []
    extractor = make_extractor(FeatureConfig(features="auto"), notify=notes.append)
    assert extractor.name == "offline" and len(notes) == 1 and "offline" in notes[0]
    make_extractor(FeatureConfig(features="auto"), notify=notes.append)
    assert len(notes) == 1  # once per process, not once per stage
    with pytest.raises(UnsPoseError, match="no dinov2_s weights"):
        make_extractor(FeatureConfig(features="dinov2_s"))
    with pytest.raises(UnsPoseError, match="DINOv2 weights file is missing"):
        make_extractor(FeatureConfig(features="dinov2_s", weights=tmp_path / "nope.pth"))
    with pytest.raises(UnsPoseError, match="expected dinov2_vits14_reg4_pretrain.pth"):  # the register model's own checkpoint
        make_extractor(FeatureConfig(features="dinov2_s_reg", weights=tmp_path / "nope.pth"))
    plain = DinoV2("dinov2_s").state_dict()
    torch.save(plain, tmp_path / "plain.pth")
    with pytest.raises(UnsPoseError, match="not an official dinov2_s_reg checkpoint"):  # a checkpoint without registers is refused
        make_extractor(FeatureConfig(features="dinov2_s_reg", weights=tmp_path / "plain.pth"))
    with pytest.raises(UnsPoseError, match="expected one of"):
        make_extractor(FeatureConfig(features="resnet"))


def test_crop_keeps_the_projection_consistent():
    K = np.array([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]])
    image = np.zeros((96, 128, 3), np.uint8)
    mask = np.zeros((96, 128), np.float32)
    mask[20:60, 40:100] = 1
    crop, crop_mask, K_crop = crop_around_mask(image, mask, K, 112, 1.2)
    assert crop.shape == (112, 112, 3) and crop_mask.shape == (112, 112)
    point = np.array([0.1, -0.05, 2.0])
    uv = K @ point / point[2]
    uv_crop = K_crop @ point / point[2]
    side = 60 * 1.2
    np.testing.assert_allclose(uv_crop[:2], (uv[:2] - [70, 40]) * 112 / side + 56, atol=1e-9)


def test_visibility_hides_the_back_of_a_sphere():
    m = trimesh.creation.icosphere(2)
    v = torch.tensor(m.vertices, dtype=torch.float32) + torch.tensor([0, 0, 4.0])
    K = torch.tensor([[40.0, 0, 16], [0, 40.0, 16], [0, 0, 1]])
    visible, _ = visible_vertices(v, torch.tensor(m.faces), K, 32)
    front = torch.tensor(m.vertices[:, 2] < -0.3)
    back = torch.tensor(m.vertices[:, 2] > 0.3)
    assert visible[front].float().mean() > 0.9 and not visible[back].any()


def test_neural_mesh_on_a_sample_video(tiny_sample, tmp_path):
    video = read_video(tiny_sample, "car", "car_000")
    points, _ = video.point_cloud()
    from uns_pose.reconstruct.mesh import reconstruct_mesh

    mesh = reconstruct_mesh(points, video.camera_from_world, video.K, [video.mask(i) for i in range(len(video))])
    extractor = make_extractor(FeatureConfig(features="offline", image_size=112))
    neural = build_neural_mesh(video, mesh.vertices, mesh.faces, extractor, NeuralMeshConfig(max_views_per_vertex=4))
    V = len(mesh.vertices)
    assert neural.features.shape == (V, 4, DIM) and neural.features.dtype == np.float16
    assert neural.seen.mean() > 0.5 and (neural.view_ids[neural.valid] >= 0).all()
    neural.save(tmp_path / "n.npz")
    back = NeuralMesh.load(tmp_path / "n.npz")
    assert np.array_equal(back.features, neural.features) and back.backbone == "offline"
    with pytest.raises(UnsPoseError, match="at least 4"):
        build_neural_mesh(video, mesh.vertices[:3], mesh.faces[:0], extractor)
    far = mesh.vertices + 1e4
    with pytest.raises(UnsPoseError, match="no mesh vertex is visible"):
        build_neural_mesh(video, far, mesh.faces, extractor)


def _small_mesh(sequence: str, seed: int) -> NeuralMesh:
    rng = np.random.default_rng(seed)
    valid = rng.random((5, 3)) < 0.7
    return NeuralMesh(sequence=sequence, vertices=rng.normal(size=(5, 3)), faces=np.array([[0, 1, 2], [2, 3, 4]]),
                      features=(rng.normal(size=(5, 3, 4)) * valid[..., None]).astype(np.float16), valid=valid,
                      view_ids=np.where(valid, 0, -1).astype(np.int32), backbone="offline")


def test_neural_mesh_files_read_on_access_and_hold_at_most_capacity(tmp_path):
    from uns_pose.features.neural_mesh import NeuralMeshFiles

    paths = {}
    for i in range(4):
        paths[f"s{i}"] = tmp_path / f"s{i}.npz"
        _small_mesh(f"s{i}", i).save(paths[f"s{i}"])
    files = NeuralMeshFiles(paths, capacity=2)
    assert list(files) == ["s0", "s1", "s2", "s3"] and len(files) == 4 and "s2" in files and files.reads == 0
    assert np.array_equal(files["s1"].features, _small_mesh("s1", 1).features)
    files["s1"], files["s0"], files["s1"]  # the second s1 is held: no read
    assert files.reads == 2
    files["s2"]  # drops s0, the least recently used
    files["s1"]
    assert files.reads == 3
    files["s0"]
    assert files.reads == 4 and len(files._held) == 2
    with pytest.raises(KeyError):
        files["nope"]
    paths["s3"].write_bytes(b"damaged")
    with pytest.raises(UnsPoseError, match="s3.npz.*no longer readable"):
        files["s3"]



def test_vertex_colours_are_the_frames_colours_at_the_projections(tiny_sample, monkeypatch):
    """Each vertex's colour is the mean of its video's crops at its projections: frames of one
    colour give every seen vertex that colour, and the unseen ones grey."""
    from uns_pose.io import read_mesh
    from uns_pose.reconstruct.prepare import PrepareConfig, kept_videos, prepare_category

    config = PrepareConfig(category="car", data=tiny_sample, out=tiny_sample.parent / "colour_out")
    report = prepare_category(config, progress=False)
    video = kept_videos(config, report)[report.kept[0]]
    vertices, faces = read_mesh(config.layout.mesh(video.sequence))
    extractor = make_extractor(FeatureConfig(features="offline"))
    real = build_neural_mesh(video, vertices, faces, extractor)
    assert real.colors.shape == (len(vertices), 3) and real.colors.dtype == np.uint8 and real.colors[real.seen].std() > 5
    shape = video.image(0).shape
    monkeypatch.setattr(type(video), "image", lambda self, j: np.broadcast_to(np.array([200, 30, 40], np.uint8), shape).copy())
    flat = build_neural_mesh(video, vertices, faces, extractor)
    assert (flat.colors[flat.seen] == [200, 30, 40]).all() and (flat.colors[~flat.seen] == 128).all()
