"""Adaptive voxel downsampling that keeps the link between voxels and original points."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from ..parallel import by_rows
from ..resolution import voxel_keys


@dataclass
class Downsampled:
    """Voxel centroids of a cloud and the voxel of every original point.

    Parameters
    ----------
    xyz
        (V, 3) float64 centroids (local coordinates of the tile).
    grey
        (V,) mean grey value in [0, 1], or None.
    point_voxel
        (N,) index of the voxel of each original point.
    counts
        (V,) number of original points per voxel.
    size
        Voxel edge length (m).
    """

    xyz: np.ndarray
    grey: np.ndarray | None
    point_voxel: np.ndarray
    counts: np.ndarray
    size: float

    def __len__(self) -> int:
        return len(self.xyz)


def voxel_downsample(xyz: np.ndarray, size: float, grey: np.ndarray | None = None,
                     origin: np.ndarray | None = None) -> Downsampled:
    """Average points per voxel of edge ``size``.

    Parameters
    ----------
    xyz
        (N, 3) float64 points (already relative to a local origin).
    size
        Voxel edge (m), typically the tile's mean scan resolution.
    grey
        Optional (N,) grey values to average.
    origin
        Grid origin (shared by both epochs of a tile so their voxels align).
    """
    keys = voxel_keys(xyz, size, origin)
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    n = len(counts)
    centroid = np.column_stack([np.bincount(inverse, xyz[:, k], minlength=n)
                                for k in range(3)]) / counts[:, None]
    g = None if grey is None else (np.bincount(inverse, grey, minlength=n) / counts)
    return Downsampled(centroid, g, inverse.astype(np.int64), counts.astype(np.int64), size)


def local_reach(xyz: np.ndarray, neighbours: np.ndarray, distance: float) -> np.ndarray:
    """(V,) ``distance`` per voxel, widened where the voxels lie sparser than the tile's
    typical spacing (by the ratio of the voxel's spacing to the median)."""
    if neighbours.shape[1] == 0 or len(xyz) == 0:
        return np.full(len(xyz), distance)
    k = min(3, neighbours.shape[1])
    spacing = by_rows(partial(_spacing, xyz), neighbours[:, :k], xyz)
    typical = max(float(np.median(spacing)), 1e-12)
    return distance * np.maximum(spacing / typical, 1.0)


def _spacing(xyz: np.ndarray, neighbours: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The median distance of each of ``points`` to its (up to 3) ``neighbours`` in
    ``xyz`` (row by row)."""
    nb = np.clip(neighbours, 0, len(xyz) - 1)
    d = np.linalg.norm(xyz[nb] - points[:, None, :], axis=2)
    if d.shape[1] != 3:
        return np.median(d, axis=1)
    a, b, c = d.T                               # the median of three, without sorting
    return np.maximum(np.minimum(a, b), np.minimum(np.maximum(a, b), c))
