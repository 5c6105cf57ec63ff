"""Vectorised per-group selections (group ids with a cost or key per element)."""

from __future__ import annotations

import numpy as np


def argmin_by(group: np.ndarray, cost: np.ndarray, n: int) -> np.ndarray:
    """Per group id in [0, n), the index of its element of smallest cost (-1 if none).

    Ties go to the earlier element.
    """
    order = np.lexsort((cost, group))
    first = np.ones(len(order), bool)
    first[1:] = group[order[1:]] != group[order[:-1]]
    out = np.full(n, -1, dtype=np.int64)
    out[group[order[first]]] = order[first]
    return out


def rank_in_group(group: np.ndarray, key: np.ndarray) -> np.ndarray:
    """The rank (0, 1, ...) of each element within its group, by ascending ``key``."""
    order = np.lexsort((key, group))
    g = group[order]
    start = np.r_[0, np.flatnonzero(g[1:] != g[:-1]) + 1]
    first = np.repeat(start, np.diff(np.r_[start, len(g)]))
    rank = np.empty(len(group), dtype=np.int64)
    rank[order] = np.arange(len(group)) - first
    return rank


def pair_of_matches(pair_s: np.ndarray, pair_t: np.ndarray, ms: np.ndarray, mt: np.ndarray,
                    nt: int) -> tuple[np.ndarray, np.ndarray]:
    """For point matches with patch labels (ms, mt): (their patch pair, match index)."""
    if len(pair_s) == 0 or len(ms) == 0:
        e = np.zeros(0, np.int64)
        return e, e
    ckey = pair_s * nt + pair_t
    order = np.argsort(ckey)
    mkey = ms * nt + mt
    pos = np.minimum(np.searchsorted(ckey[order], mkey), len(order) - 1)
    inside = np.flatnonzero((ms >= 0) & (mt >= 0) & (ckey[order][pos] == mkey))
    return order[pos[inside]], inside


def expand_groups(ptr: np.ndarray, groups: np.ndarray, cap: int | None = None):
    """Rows of sorted elements of each group: (row's group slot, element position)."""
    size = ptr[groups + 1] - ptr[groups]
    if cap is not None:
        size = np.minimum(size, cap)
    h = np.repeat(np.arange(len(groups)), size)
    start = np.repeat(np.cumsum(size) - size, size)
    return h, np.repeat(ptr[groups], size) + np.arange(len(h)) - start


def group_sums(group: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """(n, ...) sums of ``values`` (Q, ...) per group id in [0, n)."""
    out = np.zeros((n, *values.shape[1:]))
    np.add.at(out, group, values)
    return out


def group_outer_sums(group: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """(n, k, k) sums of the outer products of ``rows`` (Q, k) per group id in [0, n)."""
    k = rows.shape[1]
    H = np.empty((n, k, k))
    for i in range(k):
        for j in range(i, k):
            H[:, i, j] = H[:, j, i] = np.bincount(group, rows[:, i] * rows[:, j], minlength=n)
    return H


def heavy_labels(key: np.ndarray, weights: np.ndarray, min_weight: float) -> np.ndarray:
    """Consecutive labels 0, 1, ... of the distinct values of ``key``; groups whose summed
    ``weights`` fall below ``min_weight`` get -1."""
    uniq, inv = np.unique(key, return_inverse=True)
    inv = inv.ravel()
    size = np.bincount(inv, weights=weights, minlength=len(uniq))
    keep = size >= min_weight
    new = np.full(len(uniq), -1, np.int64)
    new[keep] = np.arange(int(keep.sum()))
    return new[inv]


def window_sums(r: np.ndarray, r_near: np.ndarray, same: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Per element, the sum of its residual ``r`` (Q,) times those of its neighbours
    ``r_near`` (Q, k) that ``same`` marks, and their number (row by row: for
    :func:`window_inflation`)."""
    return np.where(same, r[:, None] * r_near, 0.0).sum(1), same.sum(1)


def window_inflation(group: np.ndarray, sums: np.ndarray, counts: np.ndarray, k: int,
                     var: np.ndarray, n: int) -> np.ndarray:
    """Per group id in [0, n), 1 + k x the mean correlation (clipped to [0, 1]) of an
    element's residual with those of its k neighbours that are of its group and measured
    (``sums``, ``counts``: :func:`window_sums`), ``var`` (n,) each group's residual
    variance: the factor by which residuals correlated over such a window widen a
    least-squares fit's variance (its effective number of points is N over it)."""
    pairs = np.bincount(group, counts, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = np.bincount(group, sums, minlength=n) / (pairs * var)
    return 1.0 + k * np.clip(np.nan_to_num(rho), 0.0, 1.0)
