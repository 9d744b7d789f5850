"""Label-free symmetry about the up axis: how ambiguous a category's alignment is.

An object that looks the same after a turn of 360/k degrees about its up axis (a bottle: any turn;
a rectangular table: a half turn) has k equally good alignments, and the paths through other
videos (:func:`uns_pose.align.graph.paths`) then disagree with the chosen transform by turns
about up. This module reads the order k from those disagreements, so it measures what the method
cannot tell apart with its features and meshes — an object's true symmetry, or a front/back the
features do not distinguish — and says so instead of reporting every such turn as a failure.

The order is 1 when few paths disagree (under ``min_ambiguous`` of them by more than ``big_deg``);
otherwise, when the disagreements are turns about up (their axes within ``axis_deg`` of it), 2 or
4 when nearly all of them (``min_on_grid``) are within ``grid_deg`` of a multiple of 180 or 90
degrees, and infinity (``math.inf``) when the turns spread over other angles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from uns_pose.geometry.transforms import rotation_angle_deg, rotation_of

SYMMETRY_ORDERS = (1, 2, 4, math.inf)
"""The orders this module tells apart: none, a half turn, a quarter turn, any turn about up."""


@dataclass(frozen=True)
class SymmetryConfig:
    """Thresholds of :func:`estimate_symmetry` (degrees and fractions of the paths)."""

    big_deg: float = 30.0
    """A path disagreeing with the chosen transform by more than this is an ambiguity (the protocol's Acc30 bound)."""
    min_ambiguous: float = 0.10
    """Order 1 unless at least this fraction of all paths disagree by more than ``big_deg``."""
    axis_deg: float = 20.0
    """A disagreement is a turn about up when its axis is within this angle of up (median over them)."""
    grid_deg: float = 15.0
    """A turn counts as a multiple of 360/k when within this angle of one. Turns spread evenly
    would put 1/6 of them on the half-turn grid and 1/3 on the quarter-turn grid."""
    min_on_grid: float = 0.8
    """Order k (2, then 4) when at least this fraction of the turns are multiples of 360/k: far above
    an even spread, since the 24 principal-axes hypotheses alone pull wrong turns towards quarter turns."""


@dataclass(frozen=True)
class SymmetryEstimate:
    """The estimated order about ``up`` (the reference's world) and the evidence behind it.

    Attributes:
        order: 1, 2, 4 or math.inf.
        up: (3,) unit up axis of the reference's world.
        ambiguous: fraction of all paths disagreeing by more than ``big_deg``.
        axis_alignment: median |cos| between those disagreements' axes and up (nan without any).
        on_grid: {2: fraction of the turns near a multiple of 180 deg, 4: ... of 90 deg}.
    """

    order: float
    up: np.ndarray
    ambiguous: float
    axis_alignment: float
    on_grid: dict

    def describe(self) -> str:
        """One line for tables and the viewer."""
        if self.order == 1:
            return f"not symmetric about up ({100 * self.ambiguous:.0f}% of paths disagree by > 30 deg)"
        return f"symmetric: pose ambiguous about up {fold_name(self.order)} ({100 * self.ambiguous:.0f}% of paths disagree, turns about up)"

    def to_json(self) -> dict:
        return {"order": self.order, "up": self.up, "ambiguous": self.ambiguous, "axis_alignment": self.axis_alignment,
                "on_grid": self.on_grid, "description": self.describe()}

    @staticmethod
    def from_json(record: dict) -> "SymmetryEstimate":
        """The estimate :meth:`to_json` wrote (``"inf"`` and ``"nan"`` as strict JSON writes them)."""
        return SymmetryEstimate(float(record["order"]), np.asarray(record["up"], float), float(record["ambiguous"]),
                                float(record["axis_alignment"]), {int(k): float(v) for k, v in record["on_grid"].items()})


def fold_name(order: float) -> str:
    """How an order reads in text: "none", "by 2-fold", "at any angle"."""
    return "none" if order == 1 else ("at any angle" if math.isinf(order) else f"by {order:g}-fold")


def turns_about(up: np.ndarray, order: float, steps: int = 360) -> np.ndarray:
    """(k, 3, 3) the rotations about ``up`` (3,) of the symmetry group of ``order``: k = order, or
    ``steps`` evenly spaced turns for math.inf (1-degree spacing by default)."""
    count = steps if math.isinf(order) else int(order)
    angles = 2 * np.pi * np.arange(count) / count
    return Rotation.from_rotvec(angles[:, None] * (np.asarray(up, float) / np.linalg.norm(up))[None]).as_matrix()


def angle_modulo_symmetry(R_a: np.ndarray, R_b: np.ndarray, up: np.ndarray, order: float) -> np.ndarray:
    """Rotation angle (degrees) from ``R_a`` (N, 3, 3) or (3, 3) to ``R_b`` (same), minimised over
    the turns g about ``up`` of the group: min_g angle(g R_a, R_b). Order 1 is the plain angle."""
    R_a, R_b = np.asarray(R_a, float), np.asarray(R_b, float)
    if order == 1:
        return rotation_angle_deg(R_a, R_b)
    G = turns_about(up, order)  # (k, 3, 3)
    turned = np.einsum("kij,...jl->...kil", G, R_a)  # (..., k, 3, 3)
    return rotation_angle_deg(turned, R_b[..., None, :, :]).min(-1)


def path_disagreements(reference_from_source: dict, candidates: dict) -> tuple[np.ndarray, np.ndarray]:
    """Angles (degrees) and unit axes (P, 3) of D = R_path R^T, the turn taking each video's
    rotation to each of its paths; ``reference_from_source`` {source: (4, 4)}, ``candidates`` {source: list
    of (4, 4)} (the reference left out of both)."""
    turns = [rotation_of(P) @ rotation_of(reference_from_source[s]).T for s, paths in candidates.items() for P in paths]
    if not turns:
        return np.zeros(0), np.zeros((0, 3))
    rotvec = Rotation.from_matrix(np.stack(turns)).as_rotvec()
    angle = np.linalg.norm(rotvec, axis=1)
    return np.degrees(angle), rotvec / np.maximum(angle, 1e-12)[:, None]


def estimate_symmetry(
    reference_from_source: dict, candidates: dict, up: np.ndarray, config: SymmetryConfig = SymmetryConfig()
) -> SymmetryEstimate:
    """The order of the category's ambiguity about ``up`` from its path disagreements (module doc).

    Args:
        reference_from_source: {source: (4, 4)} of the alignment (reference excluded).
        candidates: {source: [(4, 4) reference_from_source of each path]}.
        up: (3,) the reference world's up (e.g. :func:`uns_pose.geometry.transforms.camera_up` of its cameras).
    """
    up = np.asarray(up, float) / np.linalg.norm(up)
    angle, axis = path_disagreements(reference_from_source, candidates)
    big = angle > config.big_deg
    ambiguous = float(big.mean()) if len(angle) else 0.0
    if not big.any():
        return SymmetryEstimate(1, up, ambiguous, float("nan"), {})
    alignment = float(np.median(np.abs(axis[big] @ up)))
    # Signed turn about up in [0, 360): the axis may point down, which is the same turn the other way.
    signed = np.where(axis[big] @ up >= 0, angle[big], 360.0 - angle[big])
    on_grid = {}
    for k in (2, 4):
        step = 360.0 / k
        off = np.abs((signed + step / 2) % step - step / 2)
        on_grid[k] = float((off <= config.grid_deg).mean())
    if ambiguous < config.min_ambiguous or alignment < math.cos(math.radians(config.axis_deg)):
        order = 1
    elif on_grid[2] >= config.min_on_grid:
        order = 2
    elif on_grid[4] >= config.min_on_grid:
        order = 4
    else:
        order = math.inf
    return SymmetryEstimate(order, up, ambiguous, alignment, on_grid)


def disagreement_modulo_symmetry(reference_from_source: dict, candidates: dict, symmetry: SymmetryEstimate) -> dict[str, float]:
    """{source: median over its paths of the angle to its rotation modulo the symmetry}: the
    failure score with the turns the symmetry allows forgiven (equal to the plain one for order 1)."""
    out = {}
    for s, paths in candidates.items():
        R = rotation_of(np.stack(paths))
        out[s] = float(np.median(angle_modulo_symmetry(rotation_of(reference_from_source[s])[None], R, symmetry.up, symmetry.order)))
    return out
