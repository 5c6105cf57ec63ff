"""Nearest neighbours in descriptor space among the targets within a radius in space.

Both searches answer the same question: for each query point, its k cheapest targets
(cost ``2 - 2 cos`` of L2-normalised descriptors) that lie within ``radius`` of it.

- **exact**: every target in the spatial cells around the query. On a surface the number of
  targets within the radius, and with it the cost, grows with the square of the radius.
- **inverted file**: the targets are grouped by their nearest descriptor centroid (lists of
  about :data:`LIST_SIZE`); a query looks only at the lists of its :data:`PROBES` nearest
  centroids and keeps their targets within the radius. It looks at about
  :data:`CANDIDATES` targets per query whatever the radius, and misses a target only where
  that target's descriptor is not among the query's nearest lists.

``auto`` takes the exact search where it would look at no more than twice
:data:`CANDIDATES` targets per query on average (where the two cost about the same on this
machine), the inverted file elsewhere: the choice depends on the data
and the radius only. Both work in blocks of at most :data:`BLOCK` costs, so memory does not
grow with the radius either.
"""

from __future__ import annotations

import numpy as np

from .groups import rank_in_group

#: Targets per inverted list.
LIST_SIZE = 256
#: Lists each query looks at.
PROBES = 4
#: Targets a query looks at in the inverted file; the exact search's limit under ``auto``.
CANDIDATES = LIST_SIZE * PROBES
#: Largest block of query x target costs held at once (elements).
BLOCK = 1 << 22
#: Fewest targets per occupied cell of the exact search on average (cells grow to hold them).
MIN_CELL_TARGETS = 16
#: Lloyd iterations of the descriptor centroids.
LLOYD = 4
#: Spatial cells per radius of the exact search: the 5x5x5 cells of half the radius around
#: a query's cell hold every target within the radius, and 2.4 times fewer others than
#: 3x3x3 cells of the radius.
_CELLS_PER_RADIUS = 2


def _empty():
    e = np.zeros(0, dtype=np.int64)
    return e, e, np.zeros(0, np.float32)


def descriptor_neighbours(q_xyz: np.ndarray, q_f: np.ndarray, t_xyz: np.ndarray,
                          t_f: np.ndarray, radius: float, k: int = 1, search: str = "auto",
                          seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each query's ``k`` cheapest targets within ``radius`` in space.

    Returns flat (query index, target index, cost), sorted by query and cost.
    """
    if len(q_xyz) == 0 or len(t_xyz) == 0:
        return _empty()
    cells = _Cells(q_xyz, t_xyz, radius)
    if search == "auto":
        search = "exact" if cells.candidates() <= 2 * CANDIDATES * len(q_xyz) else "inverted"
    if search == "exact":
        blocks = cells.blocks()
    else:
        blocks = _inverted_blocks(q_f, t_f, seed)
    r2 = radius * radius
    t_sq = (t_xyz ** 2).sum(axis=1)
    out_q, out_t, out_c = [], [], []
    for qi, ti in blocks:
        step = max(1, BLOCK // len(ti))
        for a in range(0, len(qi), step):
            q = qi[a:a + step]
            cost = 2.0 - 2.0 * (q_f[q] @ t_f[ti].T)
            p = q_xyz[q]
            d2 = (p ** 2).sum(axis=1)[:, None] + t_sq[ti][None, :] - 2.0 * (p @ t_xyz[ti].T)
            cost[d2 > r2] = np.inf
            kk = min(k, len(ti))
            part = np.argpartition(cost, kk - 1, axis=1)[:, :kk]
            c = np.take_along_axis(cost, part, axis=1)
            ok = np.isfinite(c)
            out_q.append(np.repeat(q, kk)[ok.ravel()])
            out_t.append(ti[part][ok])
            out_c.append(c[ok])
    if not out_q:
        return _empty()
    qs, ts, cs = np.concatenate(out_q), np.concatenate(out_t), np.concatenate(out_c)
    keep = rank_in_group(qs, cs) < k          # the inverted file's lists each gave k
    qs, ts, cs = qs[keep], ts[keep], cs[keep]
    order = np.lexsort((ts, cs, qs))
    return qs[order], ts[order], cs[order]


class _Cells:
    """Queries and targets in spatial cells of half the radius."""

    def __init__(self, q_xyz: np.ndarray, t_xyz: np.ndarray, radius: float) -> None:
        origin = np.minimum(q_xyz.min(axis=0), t_xyz.min(axis=0))
        size = radius / _CELLS_PER_RADIUS
        # cells that hold few targets cost more in looping than they save: grow them
        # (each query still sees every target within the radius)
        for _ in range(8):
            ct = np.floor((t_xyz - origin) / size).astype(np.int64)
            if len(t_xyz) >= MIN_CELL_TARGETS * len(np.unique(ct, axis=0)):
                break
            size *= 2.0
        cq = np.floor((q_xyz - origin) / size).astype(np.int64)
        m = _CELLS_PER_RADIUS
        dims = np.maximum(cq.max(axis=0), ct.max(axis=0)) + 2 * m + 1
        lin = lambda c: ((c[:, 0] + m) * dims[1] + c[:, 1] + m) * dims[2] + c[:, 2] + m  # noqa
        lq, lt = lin(cq), lin(ct)
        self.t_order = np.argsort(lt, kind="stable")
        self.lt_sorted = lt[self.t_order]
        span = range(-m, m + 1)
        self.offsets = np.array([(dx * dims[1] + dy) * dims[2] + dz for dx in span
                                 for dy in span for dz in span])
        self.q_order = np.argsort(lq, kind="stable")
        self.cells, starts = np.unique(lq[self.q_order], return_index=True)
        self.ranges = np.column_stack([starts, np.r_[starts[1:], len(self.q_order)]])

    def _around(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        keys = cells[:, None] + self.offsets[None, :]
        return (np.searchsorted(self.lt_sorted, keys, "left"),
                np.searchsorted(self.lt_sorted, keys, "right"))

    def candidates(self) -> int:
        """Query-target pairs the exact search looks at."""
        lo, hi = self._around(self.cells)
        return int(((hi - lo).sum(axis=1) * np.diff(self.ranges, axis=1)[:, 0]).sum())

    def blocks(self):
        """(queries, targets around them) per query cell."""
        for n, (a, b) in enumerate(self.ranges):
            lo, hi = self._around(self.cells[n:n + 1])
            ti = np.concatenate([self.t_order[x:y] for x, y in zip(lo[0], hi[0])])
            if len(ti):
                yield self.q_order[a:b], ti


def _inverted_blocks(q_f: np.ndarray, t_f: np.ndarray, seed: int):
    """(queries that probe a list, the list's targets) per inverted list."""
    n_lists = max(1, int(round(len(t_f) / LIST_SIZE)))
    centre = _centroids(t_f.astype(np.float64), n_lists, seed)
    own = _nearest(t_f, centre, 1)[:, 0]
    probes = _nearest(q_f, centre, min(PROBES, n_lists))
    t_order = np.argsort(own, kind="stable")
    t_ptr = np.searchsorted(own[t_order], np.arange(n_lists + 1))
    lists, queries = probes.ravel(), np.repeat(np.arange(len(q_f)), probes.shape[1])
    q_order = np.argsort(lists, kind="stable")
    q_ptr = np.searchsorted(lists[q_order], np.arange(n_lists + 1))
    for c in range(n_lists):
        ti = t_order[t_ptr[c]:t_ptr[c + 1]]
        qi = queries[q_order[q_ptr[c]:q_ptr[c + 1]]]
        if len(ti) and len(qi):
            yield qi, ti


def _centroids(f: np.ndarray, n: int, seed: int) -> np.ndarray:
    """``n`` descriptor centroids: a seeded sample, moved by a few Lloyd iterations."""
    rng = np.random.default_rng(seed)
    centre = f[np.sort(rng.choice(len(f), n, replace=False))]
    for _ in range(LLOYD):
        own = _nearest(f, centre, 1)[:, 0]
        cnt = np.bincount(own, minlength=n)
        sums = np.zeros_like(centre)
        np.add.at(sums, own, f)
        moved = cnt > 0
        centre[moved] = sums[moved] / cnt[moved, None]
    return centre


def _nearest(f: np.ndarray, centre: np.ndarray, k: int) -> np.ndarray:
    """Indices of each row's ``k`` nearest centroids (squared distance, ties by index)."""
    out = np.empty((len(f), k), np.int64)
    step = max(1, BLOCK // len(centre))
    c2 = (centre ** 2).sum(axis=1)
    for a in range(0, len(f), step):
        d = c2[None, :] - 2.0 * (f[a:a + step].astype(np.float64) @ centre.T)
        if k == 1:
            out[a:a + step, 0] = np.argmin(d, axis=1)
        elif k < len(centre):
            out[a:a + step] = np.argpartition(d, k - 1, axis=1)[:, :k]
        else:
            out[a:a + step] = np.arange(len(centre))
    return out
