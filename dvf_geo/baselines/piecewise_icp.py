"""Piecewise ICP: uniform tiles of the source, one ICP per tile, applied to its points.

Unlike the authors' baseline (which runs no ICP, see method-notes), every tile is really
registered: point-to-point ICP from no motion against the target, all tiles at once.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..config import PiecewiseICPConfig
from ..engine.fine import apply, icp


def piecewise_icp_displacements(source: np.ndarray, target: np.ndarray,
                                cfg: PiecewiseICPConfig) -> np.ndarray:
    """Displacements from a rigid ICP per uniform tile (square in x-y of ``tile_size``).

    Tiles with fewer than ``min_points`` points or a final inlier share below
    ``min_fitness`` get NaN.
    """
    origin = source.min(axis=0)
    s, t = source - origin, target - origin
    cell = np.floor(s[:, :2] / cfg.tile_size).astype(np.int64)
    _, tile = np.unique(cell, axis=0, return_inverse=True)
    tile = tile.ravel()
    n = int(tile.max()) + 1
    counts = np.bincount(tile, minlength=n)
    tree = cKDTree(t)
    R, tr, frac, _ = icp(s, tile, np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)), tree, t,
                         cfg.iterations, cfg.max_distance, cfg.inlier_distance)
    ok = (counts >= cfg.min_points) & (frac >= cfg.min_fitness)
    d = apply(R, tr, tile, s) - s
    d[~ok[tile]] = np.nan
    return d
