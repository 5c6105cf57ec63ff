"""Refinement of patch matches by the MADD isometry test (paper, eq. MADD).

For the N point matches (p_i, q_i) of a patch match, E_ij = | |p_i - p_j| - |q_i - q_j| |;
MADD is the mean of E over the pairs i < j and the ratio is the share of pairs with
E <= delta1. A match is kept if MADD < delta1 and ratio > delta2. Up to ``max_pairs``
pairs per match the computation is exact; above, it uses that many random pairs, so
memory stays bounded whatever N.
"""

from __future__ import annotations

import numpy as np


def _pairs(ptr: np.ndarray, max_pairs: int, rng: np.random.Generator):
    """Flat (group, i, j) index pairs: all pairs of small groups, sampled pairs of big ones."""
    n = np.diff(ptr)
    total = n * (n - 1) // 2
    exact = (total <= max_pairs) & (n >= 2)
    gs, ii, jj = [], [], []
    for size in np.unique(n[exact]):                 # loop over distinct sizes, not groups
        groups = np.flatnonzero(exact & (n == size))
        a, b = np.triu_indices(size, 1)
        gs.append(np.repeat(groups, len(a)))
        ii.append((ptr[groups][:, None] + a).ravel())
        jj.append((ptr[groups][:, None] + b).ravel())
    big = np.flatnonzero(~exact & (n >= 2))
    if len(big):
        g = np.repeat(big, max_pairs)
        size = n[g]
        i = (rng.random(len(g)) * size).astype(np.int64)
        j = (i + 1 + (rng.random(len(g)) * (size - 1)).astype(np.int64)) % size
        gs.append(g)
        ii.append(ptr[g] + i)
        jj.append(ptr[g] + j)
    if not gs:
        e = np.zeros(0, np.int64)
        return e, e, e
    return np.concatenate(gs), np.concatenate(ii), np.concatenate(jj)


def madd(p: np.ndarray, q: np.ndarray, group: np.ndarray, n_groups: int, delta1: float,
         max_pairs: int = 4096, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """MADD and inlier-pair ratio of each group of point matches.

    Parameters
    ----------
    p, q
        (M, 3) matched source and target points.
    group
        (M,) group (patch match) of each point match, in [0, n_groups).
    n_groups
        Number of groups.
    delta1
        Distance deviation threshold (m) for the ratio.
    max_pairs
        Most pairs evaluated per group.
    seed
        Seed of the pair sampling.

    Returns
    -------
    (madd, ratio)
        (n_groups,) arrays; NaN for groups with fewer than two matches.
    """
    order = np.argsort(group, kind="stable")
    p, q, group = p[order], q[order], group[order]
    ptr = np.searchsorted(group, np.arange(n_groups + 1))
    g, i, j = _pairs(ptr, max_pairs, np.random.default_rng(seed))
    e = np.abs(np.linalg.norm(p[i] - p[j], axis=1) - np.linalg.norm(q[i] - q[j], axis=1))
    cnt = np.bincount(g, minlength=n_groups).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.bincount(g, e, minlength=n_groups) / cnt
        r = np.bincount(g, (e <= delta1).astype(np.float64), minlength=n_groups) / cnt
    return m, r


def madd_accept(madd_values: np.ndarray, ratio: np.ndarray, delta1: float,
                delta2: float) -> np.ndarray:
    """The paper's test: MADD below delta1 and the share of consistent pairs above delta2."""
    with np.errstate(invalid="ignore"):
        return (madd_values < delta1) & (ratio > delta2)
