"""A simplified Simple Morphological Filter (SMRF, Pingel et al. 2013) for ``filters.smrf``.

Steps, on a grid of ``cell`` metres over the processed points' x/y extent:

1. Minimum surface: the lowest Z per cell; empty cells filled by harmonic (Laplace,
   "spring") interpolation of the filled ones.
2. Progressive morphological opening of that surface with a diamond structuring element
   of radius r = 1 .. ceil(window / cell) cells (as PDAL, r erosions then r dilations by a
   3x3 cross); a cell is an object cell as soon as the opened surface drops by more than
   ``slope * r * cell`` with respect to the previous step's opened surface.
3. Provisional ground model: the minimum surface with the object cells re-interpolated
   the same harmonic way from the remaining cells.
4. A point is ground (class 2) when ``|z - DEM(x, y)| <= threshold + scalar * gradient``,
   DEM sampled bilinearly, gradient (rise over run) of the DEM in the point's cell.

Simplifications with respect to PDAL: no low-outlier pre-pass and no net cutting
(``cut`` > 0 is refused); empty and object cells are filled by one harmonic solve
(4-neighbour Laplace equation, close to the paper's spring-metaphor inpainting) instead
of PDAL's averaging of nearest neighbours; ``classbits`` must be empty.
As in PDAL, the processed points (``returns`` and not ``ignore``) are first set to
class 1, ground points then to 2; the others keep their class.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from scipy import ndimage
from scipy import sparse
from scipy.sparse.linalg import spsolve

from ..errors import ConfigError, InputError
from ..io import PointCloud
from .stages import range_mask

_CROSS = ndimage.generate_binary_structure(2, 1)


def _returns_mask(cloud: PointCloud, returns: tuple[str, ...]) -> np.ndarray:
    dims = {k.lower(): v for k, v in cloud.dims.items()}
    rn, nr = dims.get("return_number"), dims.get("number_of_returns")
    if rn is None or nr is None:
        return np.ones(len(cloud), dtype=bool)  # no return information: use every point
    rn, nr = rn.astype(np.int64), nr.astype(np.int64)
    kinds = {"first": (rn == 1) & (nr > 1), "last": (rn == nr) & (nr > 1),
             "intermediate": (rn > 1) & (rn < nr), "only": nr <= 1}
    mask = np.zeros(len(cloud), dtype=bool)
    for kind in returns:
        if kind not in kinds:
            raise ConfigError(f"filters.smrf: 'returns' values are first, last, "
                              f"intermediate and only, not {kind!r}")
        mask |= kinds[kind]
    return mask


def _inpaint(grid: np.ndarray, unknown: np.ndarray) -> np.ndarray:
    """Fill the ``unknown`` cells with the harmonic (spring / Laplace) interpolation of
    the known ones: each unknown cell is the mean of its 4 neighbours (one sparse solve)."""
    if not unknown.any():
        return grid
    if unknown.all():
        raise InputError("filters.smrf: no cell to interpolate from")
    rows, cols = grid.shape
    index = np.full(grid.shape, -1, dtype=np.int64)
    index[unknown] = np.arange(int(unknown.sum()))
    r, c = np.nonzero(unknown)
    n = len(r)
    diag = np.zeros(n)
    rhs = np.zeros(n)
    ri, ci, vals = [np.arange(n)], [np.arange(n)], []
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        rr, cc = r + dr, c + dc
        ok = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
        diag += ok
        j = np.where(ok, index[np.clip(rr, 0, rows - 1), np.clip(cc, 0, cols - 1)], -1)
        known = ok & (j < 0)
        rhs[known] += grid[rr[known], cc[known]]
        free = ok & (j >= 0)
        ri.append(np.flatnonzero(free))
        ci.append(j[free])
        vals.append(-np.ones(int(free.sum())))
    matrix = sparse.csr_matrix((np.concatenate([diag] + vals),
                                (np.concatenate(ri), np.concatenate(ci))), shape=(n, n))
    out = grid.copy()
    out[unknown] = spsolve(matrix.tocsc(), rhs)
    return out


def _opening(surface: np.ndarray, radius: int) -> np.ndarray:
    out = surface
    for _ in range(radius):
        out = ndimage.grey_erosion(out, footprint=_CROSS, mode="nearest")
    for _ in range(radius):
        out = ndimage.grey_dilation(out, footprint=_CROSS, mode="nearest")
    return out


def ground_mask(xyz: np.ndarray, cell: float = 1.0, slope: float = 0.15,
                threshold: float = 0.5, window: float = 18.0, scalar: float = 1.25
                ) -> np.ndarray:
    """Return the SMRF ground flag of each point (see the module's description)."""
    if not (cell > 0 and window > 0 and slope >= 0 and threshold >= 0 and scalar >= 0):
        raise ConfigError("filters.smrf: 'cell' and 'window' must be > 0, 'slope', "
                          "'threshold' and 'scalar' >= 0")
    lo = xyz[:, :2].min(axis=0)
    ij = np.floor((xyz[:, :2] - lo) / cell).astype(np.int64)
    cols, rows = ij[:, 0].max() + 1, ij[:, 1].max() + 1
    if rows * cols > 50_000_000:
        raise InputError(f"filters.smrf: a {rows} x {cols} grid is too large; use a larger "
                         "'cell' or crop first")
    flat = ij[:, 1] * cols + ij[:, 0]
    zmin = np.full(rows * cols, np.inf)
    np.minimum.at(zmin, flat, xyz[:, 2])
    zmin = zmin.reshape(rows, cols)
    zmin = _inpaint(zmin, ~np.isfinite(zmin))

    objects = np.zeros((rows, cols), dtype=bool)
    previous = zmin
    for radius in range(1, int(np.ceil(window / cell)) + 1):
        opened = _opening(zmin, radius)
        objects |= (previous - opened) > slope * radius * cell
        previous = opened

    dem = _inpaint(zmin, objects) if not objects.all() else zmin
    gy, gx = np.gradient(dem, cell) if min(rows, cols) > 1 else (np.zeros_like(dem),) * 2
    grad = np.hypot(gx, gy)

    # bilinear sample of the DEM at the points (cell centres at (i + 0.5) * cell)
    u = np.clip((xyz[:, 0] - lo[0]) / cell - 0.5, 0, cols - 1)
    v = np.clip((xyz[:, 1] - lo[1]) / cell - 0.5, 0, rows - 1)
    i0, j0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    i1, j1 = np.minimum(i0 + 1, cols - 1), np.minimum(j0 + 1, rows - 1)
    fu, fv = u - i0, v - j0
    z_dem = (dem[j0, i0] * (1 - fu) * (1 - fv) + dem[j0, i1] * fu * (1 - fv)
             + dem[j1, i0] * (1 - fu) * fv + dem[j1, i1] * fu * fv)
    limit = threshold + scalar * grad[ij[:, 1], ij[:, 0]]
    return np.abs(xyz[:, 2] - z_dem) <= limit


def smrf(cloud: PointCloud, opt: dict[str, Any]) -> PointCloud:
    """``filters.smrf``: classify ground (2) among the selected returns, others 1."""
    if opt["cut"]:
        raise ConfigError("filters.smrf: net cutting ('cut' > 0) is not supported by the "
                          "built-in executor")
    if opt["classbits"]:
        raise ConfigError("filters.smrf: 'classbits' is not supported by the built-in "
                          "executor")
    cls = (cloud.classification.copy() if cloud.classification is not None
           else np.zeros(len(cloud), np.uint8))
    use = _returns_mask(cloud, opt["returns"])
    if opt["ignore"]:
        use &= ~range_mask(cloud, opt["ignore"])
    if not use.any():
        raise InputError("filters.smrf: no returns to process")
    ground = ground_mask(cloud.xyz[use], opt["cell"], opt["slope"], opt["threshold"],
                         opt["window"], opt["scalar"])
    sel = np.flatnonzero(use)
    cls[sel] = 1
    cls[sel[ground]] = 2
    return replace(cloud, classification=cls)
