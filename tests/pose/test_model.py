import numpy as np
import pytest
import torch
import torch.nn.functional as F
import trimesh

from uns_pose.geometry.transforms import rotation_angle_deg
from uns_pose.pose.config import PoseInferenceConfig, PoseTrainConfig
from uns_pose.pose.inference import distinct_best, grid_rotations
from uns_pose.pose.model import NeuralMeshPoseModel, memory_cross_entropy, vmf_loss

T = PoseTrainConfig().temperature


def test_head_shapes_and_unit_features():
    model = NeuralMeshPoseModel(25, 40, use_stem=True).eval()
    with torch.no_grad():
        out = model(torch.randn(2, 25, 8, 8), torch.rand(2, 3, 112, 112))
    assert out.shape == (2, 128, 16, 16)
    assert torch.allclose(out.norm(dim=1), torch.ones(2, 16, 16), atol=1e-5)
    plain = NeuralMeshPoseModel(384, 40, use_stem=False).eval()
    with torch.no_grad():
        assert plain(torch.randn(1, 384, 32, 32)).shape == (1, 128, 64, 64)


def test_vmf_loss_prefers_the_true_vertex_and_masks_neighbours():
    V, C = 10, 16
    verts = F.normalize(torch.randn(V, C, generator=torch.Generator().manual_seed(0)), dim=1)
    bg = F.normalize(torch.randn(4, C, generator=torch.Generator().manual_seed(1)), dim=1)
    no_mask = torch.zeros(V, V, dtype=torch.bool)
    targets = torch.arange(V)
    good = vmf_loss(verts, targets, verts, bg, no_mask, T)
    bad = vmf_loss(verts.roll(1, 0), targets, verts, bg, no_mask, T)
    assert good < 0.5 < bad
    # A neighbour identical to the target costs nothing once it is masked out of the denominator.
    twins = verts.clone()
    twins[1] = twins[0]
    mask = no_mask.clone()
    mask[0, 1] = mask[1, 0] = True
    assert vmf_loss(twins[:1], targets[:1], twins, bg, mask, T) < vmf_loss(twins[:1], targets[:1], twins, bg, no_mask, T)
    # Background pixels matching a background feature are cheap, matching a vertex expensive.
    assert vmf_loss(verts, targets, verts, bg, no_mask, T, background_pixels=bg) < vmf_loss(
        verts, targets, verts, bg, no_mask, T, background_pixels=verts
    )


def test_momentum_memory_moves_towards_observed_features():
    model = NeuralMeshPoseModel(8, 3, use_stem=False, num_background=2)
    target = F.normalize(torch.ones(1, 128), dim=1)
    before = float(model.vertex_features[1] @ target[0])
    for _ in range(30):
        model.update_memory(target, torch.tensor([1]), target)
    assert float(model.normalized_memory()[0][1] @ target[0]) > max(before, 0.99)
    assert float(model.normalized_memory()[1].matmul(target[0]).max()) > 0.99


def test_pose_grid_has_144_distinct_rotations():
    R = grid_rotations(np.array([0.0, 0.0, 1.0]), PoseInferenceConfig())
    assert R.shape == (144, 3, 3)
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(144, 3, 3), atol=1e-5)
    angles = rotation_angle_deg(R[:, None].numpy(), R[None].numpy())
    picked = distinct_best(torch.arange(144.0), angles, 3)
    assert len(picked) == 3 and picked[0] == 143 and all(angles[i, j] >= 45 for i in picked for j in picked if i != j)


@pytest.mark.parametrize("stride", [1, 2])
def test_estimator_runs_end_to_end_with_a_given_box(stride):
    from scipy.spatial.distance import pdist

    from uns_pose.features.backbone import FeatureConfig, make_extractor
    from uns_pose.pose.inference import PoseEstimator
    from uns_pose.pose.template import Template

    m = trimesh.creation.box(extents=[1.0, 0.6, 0.4]).subdivide()
    v = np.asarray(m.vertices)
    template = Template(v, np.asarray(m.faces), np.array([0, 0, 1.0]), v.mean(0), float(pdist(v).max()), "ref")
    extractor = make_extractor(FeatureConfig(features="offline", image_size=112))
    torch.manual_seed(0)
    model = NeuralMeshPoseModel(extractor.dim, len(v), use_stem=True).eval()
    estimator = PoseEstimator(
        model, template, extractor=extractor, use_stem=True, config=PoseInferenceConfig(refine_steps=4, refine_stride=stride)
    )
    image = (np.random.default_rng(0).random((96, 128, 3)) * 255).astype(np.uint8)
    K = np.array([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]])
    p = estimator.estimate(image, K, box=(30, 20, 100, 80))
    R = p.camera_from_object[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and np.isfinite(p.camera_from_object).all()
    assert -1 <= p.score <= 1 and set(p.timings) >= {"features", "template_matching", "refine"}


@pytest.mark.parametrize("P", [1, 300, 1000])
def test_fused_memory_cross_entropy_equals_autograd(P):
    g = torch.Generator().manual_seed(P)
    V, N, C = 40, 3000, 16  # N large enough that the rows come in several blocks
    pixels = F.normalize(torch.randn(P, C, generator=g), dim=1)
    targets = torch.randint(0, V, (P,), generator=g)
    bank = F.normalize(torch.randn(N, C, generator=g), dim=1) / 0.07
    blocked = torch.rand(V, V, generator=g) < 0.2
    blocked.fill_diagonal_(False)
    fused_in, plain_in = pixels.clone().requires_grad_(), pixels.clone().requires_grad_()
    fused = memory_cross_entropy(fused_in, targets, bank, blocked)
    logits = plain_in @ bank.T
    plain = F.cross_entropy(logits.masked_fill(F.pad(blocked[targets], (0, N - V)), float("-inf")), targets)
    (2 * fused).backward()
    (2 * plain).backward()
    assert torch.allclose(fused, plain, rtol=1e-5)
    assert torch.allclose(fused_in.grad, plain_in.grad, atol=1e-6, rtol=1e-4)
    # A bank that takes gradients goes through autograd, to the same value.
    assert torch.allclose(memory_cross_entropy(pixels, targets, bank.clone().requires_grad_(), blocked), plain, rtol=1e-5)
