"""The stages on CUDA give what they give on the CPU (skipped without a GPU: run on the researcher's
machine with ``pytest tests/cuda``)."""

import math

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU here")


def test_pair_solver_on_cuda_equals_cpu():
    from tests.align.test_alignment import _mesh, _transformed_copy
    from uns_pose.align import AlignConfig, PairSolver

    source = _mesh()
    reference, _ = _transformed_copy(source)
    for tau in (0.01, math.inf):
        config = AlignConfig(tau=tau)
        cpu = PairSolver(source, reference, config, "cpu").solve()
        gpu_solver = PairSolver(source, reference, config, "cuda")
        assert gpu_solver.terms.source.is_cuda and gpu_solver.hypotheses.nn_source.is_cuda
        gpu = gpu_solver.solve()
        np.testing.assert_allclose(gpu.reference_from_source, cpu.reference_from_source, atol=1e-4)
        assert gpu.loss == pytest.approx(cpu.loss, rel=1e-4)


def test_rasterizer_on_cuda_equals_cpu():
    from uns_pose.geometry.rasterizer import rasterize

    torch.manual_seed(0)
    screen = torch.rand(60, 3) * torch.tensor([32.0, 32.0, 1.0]) + torch.tensor([0, 0, 1.0])
    faces = torch.randint(0, 60, (40, 3))
    cpu = rasterize(screen, faces, (32, 32))
    gpu = rasterize(screen.cuda(), faces.cuda(), (32, 32))
    assert torch.equal(gpu.face_index.cpu(), cpu.face_index)
    torch.testing.assert_close(gpu.bary.cpu(), cpu.bary, atol=1e-5, rtol=1e-5)


def test_learned_pose_model_trains_and_estimates_on_cuda(tmp_path):
    from tests.conftest import SAMPLE
    from uns_pose.data.images import read_rgb
    from uns_pose.data.labels import read_sample_labels
    from uns_pose.features.backbone import FeatureConfig
    from uns_pose.pose.config import LearnedNetworkConfig, PoseTrainConfig
    from uns_pose.pose.inference import PoseEstimator
    from uns_pose.pose.stage import TrainStageConfig, prepare_training
    from uns_pose.pose.train import train_learned_model

    learned = LearnedNetworkConfig(epochs=1, holdout=False)
    config = TrainStageConfig(category="car", data=SAMPLE, out=tmp_path, features=FeatureConfig(features="offline"),
                              train=PoseTrainConfig(network="learned", learned=learned))
    frames, template, _ = prepare_training(config, progress=False)
    frames = frames.select(np.arange(32))
    model = train_learned_model(frames, template, config.train, progress=False, device="cuda")
    assert next(model.parameters()).is_cuda
    wild = read_sample_labels(SAMPLE / "labels", "car")[1][0]
    image = read_rgb(wild.image_path)
    on_gpu = PoseEstimator(model, template, image_size=PoseTrainConfig().crop_size("learned"), device="cuda").estimate(image, wild.K)
    on_cpu = PoseEstimator(model, template, image_size=PoseTrainConfig().crop_size("learned"), device="cpu").estimate(image, wild.K)
    assert on_gpu.score == pytest.approx(on_cpu.score, abs=1e-2)
