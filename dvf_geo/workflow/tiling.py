"""Tiling: recursive bisection of both epochs in the projection plane of largest footprint.

The same cuts apply to both epochs. Each tile has a core (its source points are estimated
there and only there) and a context grown by the margin (the maximum displacement), from
which both epochs' points are taken, so motions across tile borders are found.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Tile:
    """One tile: its core box in the projection plane (axes ``axes``; outer edges infinite)."""

    index: int
    axes: tuple[int, int]
    lo: tuple[float, float]
    hi: tuple[float, float]
    last: tuple[bool, bool]      # the core includes its upper bound on that axis

    def core_mask(self, xyz: np.ndarray) -> np.ndarray:
        """Points whose projection falls in the core (half-open, closed at the outer edge)."""
        m = np.ones(len(xyz), bool)
        for k, ax in enumerate(self.axes):
            c = xyz[:, ax]
            m &= c >= self.lo[k]
            m &= (c <= self.hi[k]) if self.last[k] else (c < self.hi[k])
        return m

    def context_mask(self, xyz: np.ndarray, margin: float) -> np.ndarray:
        """Points within ``margin`` of the core in the projection plane."""
        m = np.ones(len(xyz), bool)
        for k, ax in enumerate(self.axes):
            c = xyz[:, ax]
            m &= (c >= self.lo[k] - margin) & (c <= self.hi[k] + margin)
        return m

    def to_dict(self) -> dict:
        """JSON-ready description."""
        finite = lambda v: [float(x) if np.isfinite(x) else None for x in v]  # noqa: E731
        return {"index": self.index, "axes": list(self.axes), "lo": finite(self.lo),
                "hi": finite(self.hi)}


def projection_axes(lo: np.ndarray, hi: np.ndarray) -> tuple[int, int]:
    """The two axes spanning the face of largest area of the box (lo, hi)."""
    ext = np.maximum(hi - lo, 1e-9)
    faces = {0: ext[1] * ext[2], 1: ext[0] * ext[2], 2: ext[0] * ext[1]}
    normal = max(faces, key=faces.get)
    return tuple(a for a in range(3) if a != normal)  # type: ignore[return-value]


@dataclass(frozen=True)
class CountGrid:
    """A grid in the projection plane on which both epochs' points are counted.

    Tile cuts fall on its cell edges, so tile point counts come from the grid alone and
    the tile plan never needs the points themselves.
    """

    axes: tuple[int, int]
    lo: np.ndarray          # (2,) lower corner
    cell: np.ndarray        # (2,) cell size
    shape: tuple[int, int]

    @classmethod
    def covering(cls, lo: np.ndarray, hi: np.ndarray, cells: int = 1024) -> "CountGrid":
        """The grid over the 3-D box (lo, hi) in its plane of largest area, with at most
        ``cells`` cells along its longer side (grown by 1 mm, so no point lies on its edge)."""
        axes = projection_axes(lo, hi)
        pad = 1e-3                                   # every point strictly inside
        l2 = np.asarray(lo, float)[list(axes)] - pad
        h2 = np.asarray(hi, float)[list(axes)] + pad
        ext = np.maximum(h2 - l2, 1e-6)
        side = ext.max() / cells
        shape = tuple(int(max(1, np.ceil(e / side))) for e in ext)
        return cls(axes, l2, ext / np.asarray(shape), shape)  # type: ignore[arg-type]

    def count(self, xyz: np.ndarray) -> np.ndarray:
        """Points of (N, 3) ``xyz`` per cell."""
        c = np.floor((xyz[:, list(self.axes)] - self.lo) / self.cell).astype(np.int64)
        c = np.clip(c, 0, np.asarray(self.shape) - 1)
        return np.bincount(c[:, 0] * self.shape[1] + c[:, 1],
                           minlength=self.shape[0] * self.shape[1]).reshape(self.shape)

    def edge(self, axis: int, i: int) -> float:
        """Coordinate of the ``i``-th cell edge along in-plane axis ``axis`` (0 or 1)."""
        return float(self.lo[axis] + i * self.cell[axis])


def plan_tiles(src: np.ndarray, tgt: np.ndarray, max_points: int) -> list[Tile]:
    """Tiles of two in-memory epochs (see :func:`plan_from_counts`)."""
    lo = np.minimum(src.min(axis=0), tgt.min(axis=0))
    hi = np.maximum(src.max(axis=0), tgt.max(axis=0))
    grid = CountGrid.covering(lo, hi)
    return plan_from_counts(grid, grid.count(src), grid.count(tgt), max_points)


def plan_from_counts(grid: CountGrid, count_src: np.ndarray, count_tgt: np.ndarray,
                     max_points: int) -> list[Tile]:
    """Bisect the grid until each tile holds fewer than ``max_points`` points of either
    epoch, halving the longer side each time (the cut on the cell edge nearest its middle).

    Parameters
    ----------
    grid
        The grid both epochs were counted on.
    count_src, count_tgt
        Points per cell of each epoch.
    max_points
        Largest number of points of either epoch in a tile core.
    """
    cs, ct = _summed(count_src), _summed(count_tgt)
    boxes = []
    stack = [(0, grid.shape[0], 0, grid.shape[1])]
    while stack:
        a0, a1, b0, b1 = stack.pop()
        n = max(_total(cs, a0, a1, b0, b1), _total(ct, a0, a1, b0, b1))
        size = ((a1 - a0) * grid.cell[0], (b1 - b0) * grid.cell[1])
        k = int(np.argmax(size))
        span = (a1 - a0, b1 - b0)[k]
        if n < max_points or span < 2:
            boxes.append((a0, a1, b0, b1))
            continue
        lo_k = (a0, b0)[k]
        mid = lo_k + span // 2
        if k == 0:
            stack += [(mid, a1, b0, b1), (a0, mid, b0, b1)]
        else:
            stack += [(a0, a1, mid, b1), (a0, a1, b0, mid)]
    boxes.sort(key=lambda b: (b[2], b[0]))
    tiles = []
    for i, (a0, a1, b0, b1) in enumerate(boxes):
        # the grid's outer edges are open, so no point is lost whatever the headers say
        lo = (-np.inf if a0 == 0 else grid.edge(0, a0), -np.inf if b0 == 0 else grid.edge(1, b0))
        hi = (np.inf if a1 == grid.shape[0] else grid.edge(0, a1),
              np.inf if b1 == grid.shape[1] else grid.edge(1, b1))
        tiles.append(Tile(i, grid.axes, lo, hi, (a1 == grid.shape[0], b1 == grid.shape[1])))
    return tiles


def _summed(counts: np.ndarray) -> np.ndarray:
    """The summed-area table of a count grid (one row and column of zeros in front)."""
    return np.pad(counts, ((1, 0), (1, 0))).cumsum(0).cumsum(1)


def _total(table: np.ndarray, a0: int, a1: int, b0: int, b1: int) -> int:
    return int(table[a1, b1] - table[a0, b1] - table[a1, b0] + table[a0, b0])


def context_points(grid: CountGrid, counts: np.ndarray, tiles: list[Tile],
                   margin: float) -> list[int]:
    """An upper bound of the points of each tile's context (core grown by ``margin``): the
    points of every grid cell the context touches."""
    table = _summed(counts)
    out = []
    for t in tiles:
        span = []
        for k in range(2):
            lo = np.floor((t.lo[k] - margin - grid.lo[k]) / grid.cell[k]) \
                if np.isfinite(t.lo[k]) else 0
            hi = np.ceil((t.hi[k] + margin - grid.lo[k]) / grid.cell[k]) \
                if np.isfinite(t.hi[k]) else grid.shape[k]
            span += [int(np.clip(lo, 0, grid.shape[k])), int(np.clip(hi, 0, grid.shape[k]))]
        out.append(_total(table, *span))
    return out
