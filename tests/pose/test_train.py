"""The training loop's helpers: the epochs of an images budget, batches and their vertex correspondences made ahead in a worker thread."""

import numpy as np
import pytest

from uns_pose.pose.config import LearnedNetworkConfig
from uns_pose.pose.train import made_ahead


def test_the_images_budget_sets_the_epochs_unless_they_are_given():
    budget = LearnedNetworkConfig(images=21_600)
    assert budget.epochs_for(360) == 60  # a sample category
    assert budget.epochs_for(9000) == 2  # 300 videos of 30 frames: the same number of images
    assert budget.epochs_for(90_000) == 1
    assert LearnedNetworkConfig(epochs=7, images=21_600).epochs_for(360) == 7


def test_batches_made_ahead_equal_those_made_in_line():
    def make(rng):
        return lambda n: rng.normal(size=n)  # each batch draws from one shared generator, as augmentation does

    sizes = [3, 1, 4, 1, 5]
    ahead = list(made_ahead(sizes, make(np.random.default_rng(0))))
    inline = list(map(make(np.random.default_rng(0)), sizes))
    assert [len(a) for a in ahead] == sizes
    assert all(np.array_equal(a, b) for a, b in zip(ahead, inline))
    assert list(made_ahead([], make(np.random.default_rng(0)))) == []


def test_a_failing_batch_raises_in_the_caller():
    def make(i):
        if i == 2:
            raise ValueError("frame 2 is broken")
        return i

    seen = []
    with pytest.raises(ValueError, match="frame 2 is broken"):
        for value in made_ahead(range(5), make):
            seen.append(value)
    assert seen == [0, 1]


def test_correspondences_made_ahead_give_the_same_targets():
    import torch
    import trimesh

    from uns_pose.geometry.transforms import look_at
    from uns_pose.pose.train import Batch, batch_correspondences, pixel_targets

    box = trimesh.creation.box(extents=[1.0, 0.6, 0.4]).subdivide()
    verts, faces = torch.tensor(box.vertices, dtype=torch.float32), torch.tensor(box.faces)
    cams = torch.tensor(np.stack([look_at(np.array(eye), np.zeros(3)) for eye in ([2.0, 1.5, 1.0], [-1.5, 2.0, 0.5])]),
                        dtype=torch.float32)
    K = torch.tensor([[60.0, 0, 32], [0, 60.0, 32], [0, 0, 1]]).expand(2, 3, 3)
    batch = Batch(None, torch.rand(2, 3, 64, 64), torch.ones(2, 64, 64), cams, K)
    out = torch.nn.functional.normalize(torch.randn(2, 8, 16, 16), dim=1)
    visible = batch_correspondences(batch, verts, faces, 64, 16)
    torch.manual_seed(0)
    inline = pixel_targets(out, cams, K, batch.masks, verts, faces, 64, 4, on_object_only=True)
    torch.manual_seed(0)
    ahead = pixel_targets(out, cams, K, batch.masks, verts, faces, 64, 4, on_object_only=True, visible=visible)
    assert sum(len(t) for t in inline[1]) > 0
    for a, b in zip(inline, ahead):
        assert all(torch.equal(x, y) for x, y in zip(a, b))
