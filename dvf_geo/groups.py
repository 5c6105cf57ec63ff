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
