"""Colours that show features: the similar-features-look-alike view of the inspector and the
training recording."""

from __future__ import annotations

import numpy as np


def pca_colors(features: np.ndarray) -> np.ndarray:
    """(V, 3) uint8 colours from the first three principal components of (V, C) features.

    Fit on the features of several meshes stacked together, so that similar features get similar
    colours across meshes."""
    x = features - features.mean(0)
    _, _, Vt = np.linalg.svd(x, full_matrices=False)
    p = x @ Vt[:3].T
    p = (p - p.min(0)) / np.maximum(p.max(0) - p.min(0), 1e-9)
    return (p * 255).astype(np.uint8)
