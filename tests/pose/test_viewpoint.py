"""The viewpoint head's geometry: where a camera stands about up, its soft targets, the prior at
inference, and the dense per-cell vertex targets of training."""

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.distance import pdist

from uns_pose.geometry.rasterizer import rasterize
from uns_pose.geometry.transforms import look_at, to_screen
from uns_pose.pose.config import PoseInferenceConfig
from uns_pose.pose.inference import PoseEstimator
from uns_pose.pose.model import NeuralMeshPoseModel
from uns_pose.pose.template import Template, horizontal_axes
from uns_pose.pose.train import azimuth_targets, dense_targets, elevation_targets, viewpoint_loss


def _box_template(up=(0.0, 0.0, 1.0)) -> Template:
    m = trimesh.creation.box(extents=[1.0, 0.6, 0.4]).subdivide()
    v = np.asarray(m.vertices) + [0.3, -0.2, 0.1]  # off the origin: azimuths are about the centre
    return Template(v, np.asarray(m.faces), np.asarray(up), v.mean(0), float(pdist(v).max()), "ref")


@pytest.mark.parametrize("up", [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 1.0, 1.0)])
def test_camera_viewpoints_recover_where_cameras_stand_about_up(up):
    template = _box_template(up)
    x, y = horizontal_axes(template.up)
    u = template.up / np.linalg.norm(template.up)
    assert abs(x @ y) < 1e-12 and abs(x @ u) < 1e-12 and abs(y @ u) < 1e-12
    truth = np.array([-3.0, -1.0, 0.0, 0.5, 2.0, 3.1])
    heights = np.array([0.1, 0.5, -0.2, 0.8, 0.3, 0.0])
    cams = []
    for a, e, s in zip(truth, heights, [1.0, 0.5, 2.0, 1.0, 3.0, 1.0]):
        eye = template.center + 4 * (np.cos(e) * (np.cos(a) * x + np.sin(a) * y) + np.sin(e) * u)
        cam = look_at(eye, template.center, up=u)
        cam[:3] *= s  # a similarity, as the alignment's cameras are
        cams.append(cam)
    azimuths, elevations = template.camera_viewpoints(np.stack(cams))
    np.testing.assert_allclose(azimuths, truth, atol=1e-9)
    np.testing.assert_allclose(elevations, heights, atol=1e-9)


def test_viewpoint_targets_peak_at_the_nearest_bin_and_azimuth_wraps_around():
    t = azimuth_targets(torch.tensor([0.0, np.pi / 2, 2 * np.pi - 0.05, np.pi / 6 * 4.4]), 12, 20.0)
    torch.testing.assert_close(t.sum(1), torch.ones(4))
    assert t.argmax(1).tolist() == [0, 3, 0, 4]
    assert float(t[0, 1]) == pytest.approx(float(t[0, 11]), rel=1e-5) and t[0, 1] < t[0, 0] and t[0, 6] < 1e-6
    right = viewpoint_loss(torch.log(t[:1] + 1e-9), t[:1])
    wrong = viewpoint_loss(torch.log(t[1:2] + 1e-9), t[:1])
    assert right < wrong
    e = elevation_targets(torch.tensor([-np.pi / 2, 0.0, np.radians(40.0)], dtype=torch.float32), 13, 20.0)
    torch.testing.assert_close(e.sum(1), torch.ones(3))
    assert e.argmax(1).tolist() == [0, 6, 9]  # bins at -90, -75, ..., 90 degrees; 40 is nearest 45


def test_the_prior_follows_the_grid_azimuths_and_interpolates_between_bins():
    template = _box_template()
    config = PoseInferenceConfig(refine_steps=2)
    torch.manual_seed(0)
    estimator = PoseEstimator(NeuralMeshPoseModel(0, len(template.vertices), use_stem=False, learned=True), template,
                              config=config, image_size=64)
    # the grid runs over elevations, then azimuths, then rolls; each pose's camera at its azimuth
    expected = np.tile(np.repeat(np.linspace(0, 2 * np.pi, config.azimuths, endpoint=False), len(config.in_plane)),
                       len(config.elevations))
    got = estimator.grid_viewpoints.numpy()
    np.testing.assert_allclose(np.angle(np.exp(1j * (got[:, 0] - expected))), 0, atol=1e-4)
    np.testing.assert_allclose(got[:, 1], np.repeat(np.radians(config.elevations), config.azimuths * len(config.in_plane)), atol=1e-4)
    log_probs = torch.full((25,), -10.0)
    log_probs[3] = 0.0  # azimuth 90 degrees
    log_probs[12 + 8] = 0.0  # elevation 30 degrees
    prior = estimator.viewpoint_prior(log_probs, estimator.grid_viewpoints)
    best = torch.nonzero(prior == prior.max()).squeeze(1).numpy()
    assert len(best) == len(config.in_plane)  # one azimuth, one elevation, every roll
    np.testing.assert_allclose(np.angle(np.exp(1j * (got[best, 0] - np.pi / 2))), 0, atol=1e-4)
    np.testing.assert_allclose(got[best, 1], np.radians(30.0), atol=1e-4)
    halfway = estimator.viewpoint_prior(log_probs, torch.tensor([[np.pi / 2 + np.pi / 12, np.radians(30.0)]]))
    assert halfway.item() == pytest.approx(config.viewpoint_rank_weight * -5.0, abs=1e-4)
    straight_up = estimator.viewpoint_prior(log_probs, torch.tensor([[np.pi / 2, np.pi / 2]]))  # the last bin, no wrap
    assert straight_up.item() == pytest.approx(config.viewpoint_rank_weight * -10.0, abs=1e-4)
    assert not estimator.viewpoint_prior(None, estimator.grid_viewpoints).any()


def test_dense_targets_give_every_covered_cell_a_vertex_of_its_visible_face():
    template = _box_template()
    verts = torch.tensor(template.vertices - template.center, dtype=torch.float32)
    faces = torch.tensor(template.faces)
    cam = verts @ torch.tensor(look_at(np.array([2.0, 1.5, 1.0]), np.zeros(3))[:3, :3].T, dtype=torch.float32)
    cam = cam + torch.tensor([0.0, 0.0, 3.0])
    K = torch.tensor([[60.0, 0, 16], [0, 60.0, 16], [0, 0, 1]])
    feature_map = torch.randn(8, 32, 32)
    keep = torch.zeros(32, 32, dtype=torch.bool)
    keep[:, :20] = True
    features, ids, uv = dense_targets(feature_map, cam, faces, K, keep)
    frags = rasterize(to_screen(cam, K), faces, (32, 32))
    covered = frags.mask & keep
    assert len(ids) == int(covered.sum()) > 50
    cells = (uv - 0.5).long()
    assert covered[cells[:, 1], cells[:, 0]].all()
    face = frags.face_index[cells[:, 1], cells[:, 0]]
    corner = frags.bary[cells[:, 1], cells[:, 0]].argmax(1)
    assert (faces[face, corner] == ids).all()  # the corner of the face seen there that weighs most
    torch.testing.assert_close(features, feature_map[:, cells[:, 1], cells[:, 0]].T)


def test_an_untrained_viewpoint_head_is_no_prior():
    template = _box_template()
    torch.manual_seed(0)
    model = NeuralMeshPoseModel(0, len(template.vertices), use_stem=False, learned=True)
    estimator = PoseEstimator(model, template, config=PoseInferenceConfig(refine_steps=2), image_size=64)
    crops = (np.random.default_rng(0).random((2, 64, 64, 3)) * 255).astype(np.uint8)
    assert estimator.features_and_viewpoint(crops)[1] is None  # a model built but not trained with the head
    model.viewpoint_trained.fill_(True)
    estimator = PoseEstimator(model, template, config=PoseInferenceConfig(refine_steps=2), image_size=64)  # its copy of the model now
    features, log_probs = estimator.features_and_viewpoint(crops)
    assert log_probs.shape == (2, 25)
    torch.testing.assert_close(log_probs[:, :12].exp().sum(1), torch.ones(2))
    torch.testing.assert_close(log_probs[:, 12:].exp().sum(1), torch.ones(2))
    torch.testing.assert_close(features, estimator.features(crops))


def test_the_viewpoint_record_names_the_heads_bins_and_the_poses_angles():
    log_probs = torch.full((25,), -20.0)
    log_probs[8] = 0.0  # azimuth bin 8: 240 degrees, i.e. -120
    log_probs[12 + 9] = 0.0  # elevation bin 9: 45 degrees
    v = PoseEstimator.describe_viewpoint(log_probs, torch.tensor([np.radians(-115.0), np.radians(40.0)]))
    assert v["head_azimuth"] == -120.0 and v["head_elevation"] == 45.0 and v["head_azimuth_p"] == pytest.approx(1.0, abs=1e-3)
    assert v["azimuth"] == pytest.approx(-115.0) and v["elevation"] == pytest.approx(40.0)


def test_the_score_adds_the_heads_log_probability_of_the_chosen_pose():
    template = _box_template()
    torch.manual_seed(0)
    model = NeuralMeshPoseModel(0, len(template.vertices), use_stem=False, learned=True)
    model.viewpoint_trained.fill_(True)
    image = np.random.default_rng(0).integers(0, 255, (96, 96, 3)).astype(np.uint8)
    K = np.array([[80.0, 0, 48], [0, 80.0, 48], [0, 0, 1]])
    predictions = [PoseEstimator(model, template, config=PoseInferenceConfig(refine_steps=2, score_viewpoint_weight=w),
                                 image_size=64).estimate(image, K, box=(10, 10, 80, 80)) for w in (0.0, 0.02, 0.05)]
    plain, light, heavy = predictions
    assert plain.score == plain.match_score
    for p in predictions:  # the weight changes the score, never the pose
        np.testing.assert_allclose(p.camera_from_object, plain.camera_from_object, atol=1e-6)
        assert p.match_score == pytest.approx(plain.match_score, abs=1e-6)
    log_prob = (light.score - light.match_score) / 0.02
    assert log_prob < 0  # two log-softmaxes: below 0 unless the head is certain
    assert (heavy.score - heavy.match_score) / 0.05 == pytest.approx(log_prob, abs=1e-4)
