"""C2C: the vector from each source point to its nearest target point."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def c2c_displacements(source: np.ndarray, target: np.ndarray,
                      max_displacement: float = np.inf) -> np.ndarray:
    """Nearest-neighbour (cloud-to-cloud) displacement vectors.

    Parameters
    ----------
    source, target
        (N, 3) and (M, 3) float64 points.
    max_displacement
        Vectors longer than this are NaN.

    Returns
    -------
    np.ndarray
        (N, 3) vectors, NaN where the nearest target point is too far.
    """
    origin = source.min(axis=0)
    tree = cKDTree(target - origin)
    dist, idx = tree.query(source - origin, k=1, distance_upper_bound=max_displacement,
                           workers=-1)
    out = np.full(source.shape, np.nan)
    ok = np.isfinite(dist)
    out[ok] = target[idx[ok]] - source[ok]
    return out
