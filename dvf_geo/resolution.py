"""Scan resolution and voxel keys (the definitions of contracts.md)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: Points sampled to estimate a tile's mean scan resolution.
RESOLUTION_SAMPLE = 100_000


def mean_resolution(xyz: np.ndarray, sample: int | None = None, seed: int = 0) -> float:
    """Mean distance from a point to its nearest neighbour.

    Parameters
    ----------
    xyz
        (N, 3) float64 points.
    sample
        If given and smaller than N, average over this many random query points
        (the neighbours are still searched among all points).
    seed
        Seed of the sample.
    """
    if len(xyz) < 2:
        raise ValueError("need at least two points for a scan resolution")
    origin = xyz.min(axis=0)
    local = xyz - origin
    tree = cKDTree(local)
    query = local
    if sample is not None and sample < len(xyz):
        query = local[np.random.default_rng(seed).choice(len(xyz), sample, replace=False)]
    d, _ = tree.query(query, k=2, workers=-1)
    return float(d[:, 1].mean())


def voxel_keys(xyz: np.ndarray, size: float, origin: np.ndarray | None = None) -> np.ndarray:
    """Integer voxel index of each point packed into one int64 (21 bits per axis).

    Parameters
    ----------
    xyz
        (N, 3) points.
    size
        Voxel edge length.
    origin
        Grid origin; the points' minimum when omitted.
    """
    origin = xyz.min(axis=0) if origin is None else np.asarray(origin)
    ijk = np.floor((xyz - origin) / size).astype(np.int64)
    if len(ijk) and (ijk.min() < 0 or ijk.max() >= 1 << 21):
        raise ValueError("extent too large for the voxel size (more than 2^21 voxels per axis)")
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


def spatial_coverage(xyz: np.ndarray, valid: np.ndarray, size: float,
                     origin: np.ndarray | None = None) -> float:
    """contracts.md coverage: voxels holding a valid estimate over voxels holding points.

    Parameters
    ----------
    xyz
        (N, 3) source points.
    valid
        (N,) bool: the point has an estimate.
    size
        Voxel edge, the mean scan resolution.
    origin
        Grid origin (default: the points' minimum).
    """
    keys = voxel_keys(xyz, size, origin)
    return float(len(distinct(keys[valid])) / max(len(distinct(keys)), 1))


def distinct(keys: np.ndarray) -> np.ndarray:
    """The distinct values of a 1-D array, sorted: ``np.unique`` by one sort.

    (numpy 2.4's plain ``np.unique`` goes through a hash table that is about 15x slower
    than sorting on 0.5M int64 voxel keys.)
    """
    s = np.sort(np.ravel(keys))
    if len(s) < 2:
        return s
    return s[np.r_[True, s[1:] != s[:-1]]]
