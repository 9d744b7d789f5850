"""Inference from the image alone: the PnP start from predicted correspondences, the
class-balanced foreground that finds the object and the detector's agreement across scales."""

import cv2
import numpy as np
import torch
import torch.nn.functional as F
import trimesh
from scipy.spatial.distance import pdist

from uns_pose.features.backbone import FeatureConfig, make_extractor
from uns_pose.geometry.transforms import look_at, rotation_angle_deg
from uns_pose.pose.config import PoseInferenceConfig
from uns_pose.pose.inference import PoseEstimator
from uns_pose.pose.model import NeuralMeshPoseModel
from uns_pose.pose.render_compare import render_features
from uns_pose.pose.template import Template


def _estimator(subdivisions: int = 2) -> PoseEstimator:
    m = trimesh.creation.box(extents=[1.0, 0.6, 0.4])
    for _ in range(subdivisions):
        m = m.subdivide()
    v = np.asarray(m.vertices)
    template = Template(v, np.asarray(m.faces), np.array([0, 0, 1.0]), v.mean(0), float(pdist(v).max()), "ref")
    torch.manual_seed(0)
    model = NeuralMeshPoseModel(0, len(v), use_stem=False, learned=True)
    return PoseEstimator(model, template, config=PoseInferenceConfig(refine_steps=4), image_size=128)


def _distinct_features(estimator: PoseEstimator) -> None:
    """Every vertex its own direction, the clutter another: each cell's best vertex is then the
    one whose feature dominates the rendered mix there."""
    gen = torch.Generator().manual_seed(1)
    V, C = estimator.vertex_f.shape
    estimator.vertex_f = F.normalize(torch.randn(V, C, generator=gen), dim=1)
    estimator.background_f = F.normalize(torch.randn(4, C, generator=gen), dim=1)
    estimator.gram = estimator.vertex_f @ estimator.vertex_f.T


def test_pnp_start_recovers_the_pose_the_features_were_rendered_at():
    estimator = _estimator()
    _distinct_features(estimator)
    G = estimator.grid
    K = torch.tensor([[40.0, 0, G / 2], [0, 40.0, G / 2], [0, 0, 1]])
    R = torch.tensor(look_at(np.array([0.8, -1.0, 0.6]), np.zeros(3), up=np.array([0, 0, 1.0]))[:3, :3], dtype=torch.float32)
    t = torch.tensor([0.1, -0.05, 2.5])
    with torch.no_grad():
        rendered, cover = render_features(estimator.verts, estimator.faces, estimator.vertex_f, R, t, K, G)
    F_map = torch.where(cover, rendered, estimator.background_f[0][:, None, None])
    bg = torch.einsum("cij,bc->bij", F_map, estimator.background_f).amax(0)
    similarity = torch.einsum("cij,vc->vij", F_map, estimator.vertex_f)
    start = estimator._pnp_start(similarity, bg, K)
    assert start is not None
    R_pnp, t_pnp = start
    assert rotation_angle_deg(R_pnp.numpy(), R.numpy()) < 5.0
    # Each cell snaps to a vertex, up to half an edge away: a start, not the answer.
    assert torch.linalg.norm(t_pnp - t) < 0.1 * float(t[2])
    # OpenCV's RANSAC is reseeded: the same features give the same start whatever drew before.
    cv2.randu(np.zeros(100), 0.0, 1.0)
    again = estimator._pnp_start(similarity, bg, K)
    assert torch.equal(again[0], R_pnp) and torch.equal(again[1], t_pnp)


def test_no_start_without_enough_object_cells():
    estimator = _estimator()
    _distinct_features(estimator)
    G = estimator.grid
    F_map = estimator.background_f[0][:, None, None].expand(-1, G, G).clone()
    bg = torch.einsum("cij,bc->bij", F_map, estimator.background_f).amax(0)
    K = torch.tensor([[40.0, 0, G / 2], [0, 40.0, G / 2], [0, 0, 1]])
    assert estimator._pnp_start(torch.einsum("cij,vc->vij", F_map, estimator.vertex_f), bg, K) is None


def test_foreground_odds_do_not_grow_with_the_number_of_vertices():
    estimator = _estimator(subdivisions=1)
    _distinct_features(estimator)
    G = estimator.grid
    gen = torch.Generator().manual_seed(2)
    F_map = F.normalize(torch.randn(estimator.vertex_f.shape[1], G, G, generator=gen), dim=0)
    F_map[:, :4, :4] = estimator.vertex_f[0][:, None, None]  # object here
    F_map[:, -4:, -4:] = estimator.background_f[1][:, None, None]  # clutter there
    odds = estimator.foreground(F_map)
    # A template with every vertex twice has twice the components, not a stronger object.
    estimator.vertex_f = torch.cat([estimator.vertex_f, estimator.vertex_f])
    assert torch.allclose(estimator.foreground(F_map), odds, atol=1e-4)
    assert (odds[:4, :4] > 0).all() and (odds[-4:, -4:] < 0).all()


def test_detector_sides_follow_the_scales():
    estimator = _estimator(subdivisions=0)
    assert estimator.detect_sides == [128]  # the default: the pose crop's side alone
    estimator.config = PoseInferenceConfig(detect_scales=(1.0, 2.0))
    assert estimator.detect_sides == [128, 256]
    estimator.config = PoseInferenceConfig(detect_scales=(1.0, 1.4))
    assert estimator.detect_sides == [128, 176]  # 179.2 px to the nearest multiple of 16
    # A frozen backbone's sides are multiples of its own input side.
    extractor = make_extractor(FeatureConfig(features="offline", image_size=224))
    frozen = NeuralMeshPoseModel(extractor.dim, len(estimator.template.vertices), use_stem=False)
    config = PoseInferenceConfig(detect_scales=(1.0, 2.0))
    assert PoseEstimator(frozen, estimator.template, extractor=extractor, config=config).detect_sides == [224, 448]


def _blob(shape: tuple, box: tuple) -> np.ndarray:
    """(H, W) log-odds: +3 inside ``box`` (x0, y0, x1, y1), -3 elsewhere."""
    out = np.full(shape, -3.0, np.float32)
    out[box[1]:box[3], box[0]:box[2]] = 3.0
    return out


def test_the_first_pass_keeps_only_what_every_scale_calls_object():
    estimator = _estimator(subdivisions=0)
    estimator.config = PoseInferenceConfig(detect_scales=(1.0, 2.0))
    h, w = 120, 160
    wall, mug, speck = (0, 0, 90, 60), (110, 70, 140, 110), (10, 90, 20, 100)
    first = {128: np.maximum(_blob((h, w), wall), _blob((h, w), mug)),  # the wall outgrows the mug here ...
             256: np.maximum(_blob((h, w), mug), _blob((h, w), speck))}  # ... and is gone at twice the side
    calls = []

    def maps(images, Ks, regions, margin, side):
        calls.append((margin, side))
        if margin == 1.0:
            return [first[side]] * len(images)
        return [np.where(r > 0.5, 3.0, -3.0).astype(np.float32) for r in regions]  # the second look keeps the box

    estimator._foreground_maps = maps
    assert estimator.locate_many([], []) == [] and calls == []  # every box given: nothing to look at
    image, K = np.zeros((h, w, 3), np.uint8), np.array([[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]])
    assert estimator.locate(image, K) == tuple(map(float, mug))
    assert calls == [(1.0, 128), (1.0, 256), (estimator.crop_margin * 1.25, 128)]
    # Where the scales agree on nothing, the first scale alone decides (a small object one of them misses).
    first[256] = _blob((h, w), speck)
    assert estimator.locate(image, K) == tuple(map(float, wall))
    estimator.config = PoseInferenceConfig(detect_scales=(1.0,))
    first[256] = None  # never asked for
    assert estimator.locate(image, K) == tuple(map(float, wall))
