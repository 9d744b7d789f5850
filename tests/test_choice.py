import math

import numpy as np
import torch

from uns_pose.choice import FLOAT32_RTOL, FLOAT64_RTOL, argmin_stable, argmin_stable_torch, lower, order_stable, tied, tolerance


def test_a_tie_goes_to_the_first_candidate_in_the_callers_order():
    assert argmin_stable([2.0, 1.0, 1.0], FLOAT64_RTOL) == 1
    # float noise below the tolerance does not decide: the first of the near-equal costs wins
    assert argmin_stable([1.0 + 1e-13, 1.0, 3.0], FLOAT64_RTOL) == 0
    assert tied([1.0 + 1e-13, 1.0, 3.0], FLOAT64_RTOL) == [0, 1]
    # a real difference, above the tolerance, does
    assert argmin_stable([1.0 + 1e-5, 1.0, 3.0], FLOAT64_RTOL) == 1 and tied([1.0 + 1e-5, 1.0, 3.0], FLOAT64_RTOL) == [1]


def test_the_tolerance_is_relative_to_the_given_scale_or_the_costs_magnitude():
    assert tolerance([1.0, -4.0, math.inf], 1e-5) == 4e-5
    assert tolerance([1e-14, 2e-14], FLOAT64_RTOL, scale=180.0) == FLOAT64_RTOL * 180.0
    # costs that are all float noise about zero (exactly consistent rotations) tie under an angle scale
    assert tied([3e-14, 1e-14, 2e-14], FLOAT64_RTOL, scale=180.0) == [0, 1, 2]
    assert tied([math.inf, math.nan], FLOAT64_RTOL) == [] and argmin_stable([math.inf, math.inf], FLOAT64_RTOL) == 0


def test_lower_needs_more_than_the_tolerance():
    assert lower(1.0, 2.0, FLOAT64_RTOL) and not lower(1.0, 1.0 + 1e-12, FLOAT64_RTOL) and not lower(2.0, 1.0, FLOAT64_RTOL)


def test_order_keeps_near_equal_costs_in_the_callers_order_and_infinite_ones_last():
    assert order_stable([3.0, 1.0, 1.0 - 1e-12, 0.5, math.inf, 2.0], FLOAT64_RTOL) == [3, 1, 2, 5, 0, 4]
    rng = np.random.default_rng(0)
    values = rng.normal(size=50)
    assert order_stable(values, FLOAT64_RTOL) == list(np.argsort(values, kind="stable"))  # distinct costs: a plain sort


def test_the_torch_argmin_is_the_numpy_one_row_by_row():
    rng = np.random.default_rng(1)
    costs = rng.uniform(1, 2, size=(40, 30)).astype(np.float32)
    costs[::3, 7] = costs[::3].min(1) * (1 + 2e-6)  # planted near-ties, above the true minimum by float32 noise
    costs[5, :4] = np.inf
    costs[6] = np.inf
    got = argmin_stable_torch(torch.from_numpy(costs), FLOAT32_RTOL, 1).numpy()
    assert list(got) == [argmin_stable(row, FLOAT32_RTOL) for row in costs]
    assert all(got[i] == min(7, int(costs[i].argmin())) for i in range(0, 40, 3) if i != 6)
    assert list(argmin_stable_torch(torch.from_numpy(costs), FLOAT32_RTOL, 0).numpy()) == [argmin_stable(c, FLOAT32_RTOL) for c in costs.T]
