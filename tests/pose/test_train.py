"""The training loop's helpers: the epochs of an images budget, batches made ahead in a worker thread."""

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
