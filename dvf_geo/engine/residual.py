"""Patches re-cut from what the levels leave unexplained (moving boulders and the like).

A small object that moves on its own (a boulder rolling over stable ground) is often
smaller than one level-1 patch, so every patch that holds it also holds the ground around
it and no single rigid motion fits: its points end without an estimate. Such objects show
up twice: as source voxels without an estimate, and as target voxels that no estimated
source voxel explains (the object at its new place). The connected components of both sets
are new patches, matched and fitted like the levels' patches. A component can still hold
ground that the object hides at its new place; the engine gives a component's motion only
to the voxels it fits (:func:`dvf_geo.engine.integrate.window_residual`).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .fine import apply
from .groups import heavy_labels


def unexplained_target(src_xyz: np.ndarray, R: np.ndarray, t: np.ndarray,
                       estimated: np.ndarray, tgt_xyz: np.ndarray,
                       distance: float) -> np.ndarray:
    """Target voxels farther than ``distance`` from every moved, estimated source voxel.

    Parameters
    ----------
    src_xyz
        (V, 3) source voxels; ``R``, ``t`` their motions, ``estimated`` (V,) which have one.
    tgt_xyz
        (W, 3) target voxels.
    distance
        Distance (m) within which a moved source voxel explains a target voxel.
    """
    idx = np.flatnonzero(estimated)
    if len(idx) == 0:
        return np.ones(len(tgt_xyz), bool)
    moved = apply(R[idx], t[idx], np.arange(len(idx)), src_xyz[idx])
    d, _ = cKDTree(moved).query(tgt_xyz, k=1, distance_upper_bound=distance, workers=-1)
    return ~np.isfinite(d)


def components(mask: np.ndarray, xyz: np.ndarray, neighbours: np.ndarray,
               weights: np.ndarray, max_edge: float, min_weight: float) -> np.ndarray:
    """Connected components of the ``mask`` voxels on their k-NN graph.

    Parameters
    ----------
    mask
        (V,) bool: the voxels to group.
    xyz, neighbours
        (V, 3) voxels and (V, k) their nearest voxels.
    weights
        (V,) original points per voxel.
    max_edge
        Longest edge (m) that connects two voxels.
    min_weight
        Components holding fewer original points are dropped.

    Returns
    -------
    np.ndarray
        (V,) int64 component label (consecutive from 0), -1 outside ``mask`` or dropped.
    """
    n = len(mask)
    labels = np.full(n, -1, np.int64)
    sel = np.flatnonzero(mask)
    if len(sel) == 0 or neighbours.shape[1] == 0:
        return labels
    a = np.repeat(sel, neighbours.shape[1])
    b = neighbours[sel].ravel()
    ok = mask[b] & (np.linalg.norm(xyz[a] - xyz[b], axis=1) <= max_edge)
    graph = coo_matrix((np.ones(int(ok.sum())), (a[ok], b[ok])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    labels[sel] = heavy_labels(comp[sel], weights[sel], min_weight)
    return labels


def patch_adjacency(labels: np.ndarray, neighbours: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique pairs (a, b) of adjacent patches (both directions)."""
    if neighbours.shape[1] == 0:
        e = np.zeros(0, np.int64)
        return e, e
    a = np.repeat(labels, neighbours.shape[1])
    b = labels[neighbours.ravel()]
    ok = (a >= 0) & (b >= 0) & (a != b)
    n = labels.max() + 1
    key = np.unique(a[ok] * n + b[ok])
    return key // n, key % n
