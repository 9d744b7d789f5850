"""Discrete choices that rounding cannot turn: the one rule every stage compares costs by.

A choice among candidates (a reference, a loss variant, a path, a repair, a hypothesis, a pose) is
made on costs that carry float noise: the last bits of a sum depend on the order it was added in,
and a transcendental function's on the SIMD kernel that computed it (numpy's AVX-512 ``arccos``,
``exp`` and ``cbrt`` differ from its AVX2 ones in the last bit; torch's reductions add in an order
that depends on the vector width). A plain ``argmin`` lets that noise pick among candidates whose
costs are equal but for it. Here a candidate wins only by more than a tolerance that is relative
to the costs' scale; candidates within it of the best are *tied*, and a tie goes to the first of
them in the order the caller fixes (names sorted, the direct transform before the paths, the
lower hypothesis index), so the same inputs give the same choice on every machine.

The tolerances, and why:

* :data:`FLOAT64_RTOL` (1e-7) for costs computed in float64 from rotations: angles in degrees and
  their sums. The geodesic angle's worst error is near 180 degrees, where it is about
  sqrt(eps) = 1.5e-8 rad = 1e-6 degrees per angle; the callers give the costs' range as the
  scale (n x 180 degrees for a sum of n angles, n x cap for capped ones), so the tolerance is
  1.8e-5 degrees per angle: 18 times that worst error, and 500 times below 0.01 degree, less than
  any difference the method could mean.
* :data:`FLOAT32_RTOL` (1e-5) for costs computed in float32: the pair losses (weighted means over
  ~1000 distances), the hypotheses' scores, the pose scores. float32 rounds at 6e-8; a sum of n
  terms added in another order moves by about sqrt(n) x 6e-8, 2e-6 for n = 1000; the scale is the
  costs' own magnitude (the largest |cost| of the candidates).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

FLOAT64_RTOL = 1e-7
"""Relative tolerance of float64 costs (angles and their sums), relative to the costs' range (module doc)."""
FLOAT32_RTOL = 1e-5
"""Relative tolerance of float32 costs (losses, scores), relative to the costs' magnitude (module doc)."""


def tolerance(costs: Sequence[float] | np.ndarray, rtol: float, scale: float | None = None) -> float:
    """The absolute tolerance ``rtol x scale``; ``scale`` defaults to the largest finite |cost|."""
    if scale is None:
        values = np.asarray(costs, np.float64)
        finite = np.abs(values[np.isfinite(values)])
        scale = float(finite.max()) if len(finite) else 0.0
    return rtol * float(scale)


def tied(costs: Sequence[float] | np.ndarray, rtol: float, scale: float | None = None) -> list[int]:
    """Indices (in order) of the costs within the tolerance of the lowest: the candidates a choice
    cannot tell apart. Empty when no cost is finite."""
    values = np.asarray(costs, np.float64)
    finite = np.isfinite(values)
    if not finite.any():
        return []
    best = values[finite].min()
    return [int(i) for i in np.flatnonzero(finite & (values <= best + tolerance(values, rtol, scale)))]


def argmin_stable(costs: Sequence[float] | np.ndarray, rtol: float, scale: float | None = None) -> int:
    """The first index (in the caller's order) whose cost is within the tolerance of the lowest;
    0 when no cost is finite."""
    close = tied(costs, rtol, scale)
    return close[0] if close else 0


def lower(a: float, b: float, rtol: float, scale: float | None = None) -> bool:
    """Whether cost ``a`` is lower than ``b`` by more than the tolerance (scale: max(|a|, |b|))."""
    return a < b - tolerance([a, b], rtol, scale)


def order_stable(costs: Sequence[float] | np.ndarray, rtol: float, scale: float | None = None) -> list[int]:
    """Indices from the lowest cost to the highest, each step :func:`argmin_stable` of the rest (so
    costs within the tolerance keep the caller's order); infinite and NaN costs last, in order.
    The tolerance is set once, from all the costs (or ``scale``)."""
    values = np.asarray(costs, np.float64)
    tol = tolerance(values, rtol, scale)
    rest = np.isfinite(values)
    out = []
    for _ in range(int(rest.sum())):
        pick = int(np.argmax(rest & (values <= values[rest].min() + tol)))  # argmax of booleans: the first True
        out.append(pick)
        rest[pick] = False
    return out + [int(i) for i in np.flatnonzero(~np.isfinite(values))]


def argmin_stable_torch(costs: torch.Tensor, rtol: float, dim: int = -1) -> torch.Tensor:
    """Along ``dim``, the first index whose cost is within ``rtol`` x the slice's largest finite
    |cost| of the slice's lowest (``torch.argmin`` with the tolerance of :func:`argmin_stable`).
    A slice without a finite cost gives 0."""
    finite = torch.isfinite(costs)
    big = torch.finfo(costs.dtype).max
    best = torch.where(finite, costs, big).amin(dim, keepdim=True)
    scale = torch.where(finite, costs.abs(), 0).amax(dim, keepdim=True)
    close = finite & (costs <= best + rtol * scale)
    return close.to(torch.uint8).argmax(dim)  # argmax of a 0/1 tensor: the first 1
