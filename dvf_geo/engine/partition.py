"""Hierarchical partition of a tile into patches (superpoints) at three levels.

Point features (pgeof: linearity, planarity, scattering, verticality; grey value when
colours exist; scaled coordinates) are piecewise-constant approximated on a k-NN graph by
the l0 cut pursuit of ``pycut-pursuit`` (``cp_d0_dist``); increasing regularisation gives
coarser patches. Level 1 is cut on the points; levels 2 and 3 are cut on the graph of the
previous level's patches (as the authors' code does), so the levels are truly hierarchical
(a patch is a union of finer ones) and the coarse cuts cost little. Patches with fewer than
``min_patch_points`` points get the label -1.

Cut pursuit splits its components in parallel when it runs on two or more OpenMP threads and
in series on one, and the two give different partitions (any number from 2 up gives the same
one). It therefore always runs on at least two threads, also where ``OMP_NUM_THREADS=1`` (a
batch job, a Dask worker of many): the result does not depend on the machine's cores.
"""

from __future__ import annotations

import ctypes
from contextlib import contextmanager
from functools import partial

import numpy as np
from scipy.spatial import cKDTree

from ..config import PartitionConfig
from ..parallel import by_rows
from .groups import heavy_labels


def point_features(xyz: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """pgeof features and the k-NN graph of local (float64) coordinates.

    Returns
    -------
    features
        (N, 7) float32: linearity, planarity, scattering, verticality, normal (x, y, z).
    neighbours
        (N, k) int64 neighbour indices (without the point itself).
    distances
        (N, k) float64 neighbour distances.
    """
    import pgeof

    k = int(min(k, len(xyz) - 1))
    dist, idx = cKDTree(xyz).query(xyz, k=k + 1, workers=-1)
    nn = idx.astype(np.uint32).ravel()
    ptr = np.arange(0, len(xyz) * (k + 1) + 1, k + 1, dtype=np.uint32)
    centred = (xyz - xyz.mean(axis=0)).astype(np.float32)
    feats = pgeof.compute_features(centred, nn, ptr, k_min=3)
    return feats[:, :7].astype(np.float32), idx[:, 1:], dist[:, 1:]


def local_planes(xyz: np.ndarray, k: int, support: np.ndarray | None = None,
                 tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The plane of each point's ``k`` nearest support points: its centre and unit normal.

    Parameters
    ----------
    xyz
        (N, 3) points.
    k
        Number of support points defining each plane.
    support
        (M, 3) points the planes are fitted to (default: ``xyz``).
    tree
        KD-tree of ``support``, if one exists already.

    Returns
    -------
    mean, normal
        (N, 3) centres and normals (the least principal axis, oriented to +z).
    """
    support = xyz if support is None else support
    k = int(min(k, len(support)))
    tree = cKDTree(support) if tree is None else tree
    _, idx = tree.query(xyz, k=k, workers=-1)
    return by_rows(partial(_planes, support), idx.reshape(len(xyz), k))


def _planes(support: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The centre and +z unit normal of the plane of each row of ``support[idx]``."""
    k = idx.shape[1]
    mean, normal = np.empty((len(idx), 3)), np.empty((len(idx), 3))
    step = max(1, 2_000_000 // k)
    for s in range(0, len(idx), step):             # chunks bound the (n, k, 3) memory
        nb = support[idx[s:s + step]]
        mean[s:s + step] = nb.mean(axis=1)
        c = nb - mean[s:s + step, None, :]
        cov = np.einsum("nki,nkj->nij", c, c) / k
        nrm = np.linalg.eigh(cov)[1][:, :, 0]
        normal[s:s + step] = nrm * np.where(nrm[:, 2:3] < 0, -1.0, 1.0)
    return mean, normal


def _graph(neighbours: np.ndarray, distances: np.ndarray, k_graph: int, n: int):
    """Undirected edge list (i < j, unique, in (i, j) order) with weights
    1 / (1 + d / mean d)."""
    k = min(k_graph, neighbours.shape[1])
    src = np.repeat(np.arange(n), k)
    dst = neighbours[:, :k].ravel()
    d = distances[:, :k].ravel()
    # an edge found from both ends (the same distance both times) is kept from its lower
    # end: a downward edge goes where its upper end is not among the lower end's neighbours
    keep = src <= dst
    down = np.flatnonzero(~keep)
    keep[down] = ~(neighbours[dst[down], :k] == src[down, None]).any(axis=1)
    a, b, d = np.minimum(src, dst)[keep], np.maximum(src, dst)[keep], d[keep]
    order = np.argsort(a.astype(np.int64) * n + b)
    a, b, d = a[order], b[order], d[order]
    w = 1.0 / (1.0 + d / max(d.mean(), 1e-12))
    return a, b, w


#: Cut pursuit's fewest OpenMP threads (see the module notes).
_MIN_THREADS = 2
#: Partition-and-update iterations of each cut-pursuit split step (``split_iter_num``).
_SPLIT_ITERATIONS = 2


@contextmanager
def _openmp_threads_at_least(n: int):
    """At least ``n`` OpenMP threads for parallel regions started by the calling thread."""
    from threadpoolctl import threadpool_info

    libs = [ctypes.CDLL(i["filepath"]) for i in threadpool_info()
            if i["user_api"] == "openmp" and i["internal_api"] == "openmp"]
    raised = [(lib, b) for lib in libs if (b := lib.omp_get_max_threads()) < n]
    try:
        for lib, _ in raised:
            lib.omp_set_num_threads(n)
        yield
    finally:
        for lib, b in raised:
            lib.omp_set_num_threads(b)


def _cut(values: np.ndarray, a: np.ndarray, b: np.ndarray, w: np.ndarray,
         vertex_weights: np.ndarray, reg: float, min_weight: float, iterations: int,
         threads: int) -> np.ndarray:
    """Cut pursuit on a graph; returns the component of each vertex."""
    from pycut_pursuit.cp_d0_dist import cp_d0_dist

    n = len(values)
    order = np.argsort(a, kind="stable")
    a, b, w = a[order], b[order], w[order]
    first_edge = np.searchsorted(a, np.arange(n + 1)).astype(np.uint32)
    y = np.asfortranarray(values.T.astype(np.float32))
    with _openmp_threads_at_least(_MIN_THREADS):
        comp, _ = cp_d0_dist(
            values.shape[1], y, first_edge, b.astype(np.uint32),
            edge_weights=(w * reg).astype(np.float32),
            vert_weights=vertex_weights.astype(np.float32),
            min_comp_weight=float(min_weight), cp_it_max=iterations,
            split_iter_num=_SPLIT_ITERATIONS, verbose=False,
            max_num_threads=threads if threads != 1 else _MIN_THREADS, balance_parallel_split=True)
    return np.asarray(comp, dtype=np.int64)


def partition(xyz: np.ndarray, voxel: float, cfg: PartitionConfig,
              grey: np.ndarray | None = None, weights: np.ndarray | None = None,
              threads: int = 0) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Partition points into patches at three levels.

    Parameters
    ----------
    xyz
        (N, 3) local coordinates (voxel centroids).
    voxel
        Voxel size (m): coordinates are scaled by it.
    cfg
        Partition settings.
    grey
        Optional (N,) grey values in [0, 1].
    weights
        Optional (N,) vertex weights (original points per voxel); patch sizes count them.
    threads
        Threads for cut pursuit (0: all; never fewer than 2, see above).

    Returns
    -------
    levels
        Three (N,) int64 label arrays (-1: point in a dropped patch).
    normals
        (N, 3) unit normals (pgeof, oriented to +z).
    neighbours
        (N, k) k-NN indices (the partition graph).
    """
    n = len(xyz)
    weights = np.ones(n) if weights is None else weights.astype(np.float64)
    if n < max(cfg.min_patch_points, cfg.k_features + 1):
        return ([np.full(n, -1, dtype=np.int64) for _ in range(3)], np.tile([0.0, 0, 1], (n, 1)),
                np.zeros((n, 0), dtype=np.int64))
    feats, nbr, dist = point_features(xyz, cfg.k_features)
    cols = [feats[:, :4]]
    if grey is not None:
        cols.append(cfg.grey_weight * grey[:, None].astype(np.float32))
    base = np.hstack(cols)
    pos = ((xyz - xyz.mean(axis=0)) / voxel).astype(np.float32)
    a, b, w = _graph(nbr, dist, cfg.k_graph, n)
    levels: list[np.ndarray] = []
    current = np.arange(n)          # vertex of each point in the graph being cut
    va, vb, vw, vweights = a, b, w, weights
    for level in range(3):
        vals = np.hstack([base, cfg.spatial_weight[level] * pos])
        if level > 0:               # the previous level's patches are the vertices
            vals = _component_means(vals, current, weights)
        comp = _cut(vals, va, vb, vw, vweights, cfg.regularization[level],
                    cfg.min_patch_points, cfg.iterations[level], threads)
        point_label = comp[current]
        levels.append(heavy_labels(point_label, weights, cfg.min_patch_points))
        if level < 2:               # the next level's graph
            current = np.unique(point_label, return_inverse=True)[1]
            va, vb, vw, vweights = _contract(a, b, w, current, weights)
    return levels, feats[:, 4:7].astype(np.float64), nbr


def _component_means(values: np.ndarray, comp: np.ndarray, weights: np.ndarray) -> np.ndarray:
    m = comp.max() + 1
    tot = np.bincount(comp, weights=weights, minlength=m)
    return np.column_stack([np.bincount(comp, weights=values[:, j] * weights, minlength=m)
                            for j in range(values.shape[1])]) / tot[:, None]


def _contract(a, b, w, comp, weights):
    """The graph between components: summed edge weights, component sizes."""
    ca, cb = comp[a], comp[b]
    keep = ca != cb
    lo, hi = np.minimum(ca[keep], cb[keep]), np.maximum(ca[keep], cb[keep])
    m = comp.max() + 1
    key = lo * m + hi
    uniq, inv = np.unique(key, return_inverse=True)
    ew = np.bincount(inv, weights=w[keep])
    return uniq // m, uniq % m, ew / max(ew.mean(), 1e-12), np.bincount(comp, weights=weights,
                                                                       minlength=m)
