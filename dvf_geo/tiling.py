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
    """One tile: its core box in the projection plane (axes ``axes``)."""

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
        return {"index": self.index, "axes": list(self.axes), "lo": list(self.lo),
                "hi": list(self.hi)}


def projection_axes(lo: np.ndarray, hi: np.ndarray) -> tuple[int, int]:
    """The two axes spanning the face of largest area of the box (lo, hi)."""
    ext = np.maximum(hi - lo, 1e-9)
    faces = {0: ext[1] * ext[2], 1: ext[0] * ext[2], 2: ext[0] * ext[1]}
    normal = max(faces, key=faces.get)
    return tuple(a for a in range(3) if a != normal)  # type: ignore[return-value]


def plan_tiles(src: np.ndarray, tgt: np.ndarray, max_points: int) -> list[Tile]:
    """Bisect the joint bounding box until each tile holds fewer than ``max_points`` points
    of either epoch (halving the longer in-plane side each time).

    Parameters
    ----------
    src, tgt
        (N, 3) and (M, 3) points.
    max_points
        Largest number of points of either epoch in a tile core.
    """
    lo = np.minimum(src.min(axis=0), tgt.min(axis=0))
    hi = np.maximum(src.max(axis=0), tgt.max(axis=0))
    axes = projection_axes(lo, hi)
    ps, pt = src[:, list(axes)], tgt[:, list(axes)]
    boxes = []
    stack = [(lo[list(axes)].astype(float), hi[list(axes)].astype(float), (True, True),
              np.arange(len(ps)), np.arange(len(pt)))]
    while stack:
        blo, bhi, last, si, ti = stack.pop()
        if max(len(si), len(ti)) < max_points or np.max(bhi - blo) < 1e-3:
            boxes.append((blo, bhi, last))
            continue
        k = int(np.argmax(bhi - blo))
        mid = 0.5 * (blo[k] + bhi[k])
        lo_hi, hi_lo = bhi.copy(), blo.copy()
        lo_hi[k], hi_lo[k] = mid, mid
        last_lo = tuple(False if a == k else last[a] for a in range(2))
        s_low, t_low = ps[si, k] < mid, pt[ti, k] < mid
        stack.append((hi_lo, bhi, last, si[~s_low], ti[~t_low]))
        stack.append((blo, lo_hi, last_lo, si[s_low], ti[t_low]))
    boxes.sort(key=lambda b: (b[0][1], b[0][0]))
    return [Tile(i, axes, tuple(map(float, b[0])), tuple(map(float, b[1])), b[2])
            for i, b in enumerate(boxes)]
