"""The filters of the built-in PDAL executor (vectorised numpy / scipy).

Each filter takes one point view (a :class:`~dvf_geo.io.PointCloud`) and its resolved
options (:func:`dvf_geo.pdal.options.resolve`) and returns a list of views: one for most
filters, one per tile for ``filters.splitter``, one per bounds for ``filters.crop``.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import replace
from typing import Any, Callable

import numpy as np
from pyproj import CRS, Transformer
from scipy.spatial import cKDTree

from ..errors import ConfigError, InputError
from ..io import PointCloud
from ..io.cloud import in_bounds
from .options import dimension

__all__ = ["FILTERS", "parse_ranges", "range_mask", "outlier", "crop", "transformation",
           "reprojection", "split_tiles", "splitter"]

_RANGE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(!?)\s*([\[(])\s*([^:\[\]()]*?)\s*:"
                    r"\s*([^:\[\]()]*?)\s*([\])])\s*$")


def _classification(cloud: PointCloud) -> np.ndarray:
    if cloud.classification is None:
        return np.zeros(len(cloud), dtype=np.uint8)
    return cloud.classification.copy()


# ---------------------------------------------------------------- filters.range


def parse_ranges(limits: str) -> list[tuple[str, bool, float, float, bool, bool]]:
    """Parse PDAL range specifications, e.g. ``"Z[0:100],Classification![7:7]"``.

    Returns
    -------
    list of (dimension, negate, low, high, low_inclusive, high_inclusive)
        An omitted end is -inf / +inf.
    """
    parts = [p for p in re.split(r"(?<=[\])])\s*,", limits) if p.strip()]
    if not parts:
        raise ConfigError(f"filters.range: empty 'limits' {limits!r}")
    out = []
    for part in parts:
        m = _RANGE.match(part)
        if not m:
            raise ConfigError(f"filters.range: invalid range {part.strip()!r} (expected e.g. "
                              "'Classification![7:7]', 'Z[0:100]', 'Intensity(10:]')")
        dim, neg, lb, lo, hi, rb = m.groups()
        try:
            low = float(lo) if lo else -np.inf
            high = float(hi) if hi else np.inf
        except ValueError:
            raise ConfigError(f"filters.range: invalid number in {part.strip()!r}") from None
        out.append((dim, neg == "!", low, high, lb == "[", rb == "]"))
    return out


def range_mask(cloud: PointCloud, limits: str) -> np.ndarray:
    """Points selected by PDAL ``limits``: ranges of one dimension ORed, dimensions ANDed."""
    by_dim: dict[str, np.ndarray] = {}
    for dim, neg, low, high, linc, hinc in parse_ranges(limits):
        v = dimension(cloud, dim).astype(np.float64)
        inside = (v >= low if linc else v > low) & (v <= high if hinc else v < high)
        if neg:
            inside = ~inside
        by_dim[dim] = by_dim[dim] | inside if dim in by_dim else inside
    keep = np.ones(len(cloud), dtype=bool)
    for mask in by_dim.values():
        keep &= mask
    return keep


def _range(cloud: PointCloud, opt: dict[str, Any]) -> list[PointCloud]:
    return [cloud.subset(range_mask(cloud, opt["limits"]))]


# ---------------------------------------------------------------- filters.outlier


def outlier(cloud: PointCloud, opt: dict[str, Any]) -> list[PointCloud]:
    """``filters.outlier``: mark outliers with class ``class`` (7); nothing is removed.

    statistical: mu_i = mean distance to the ``mean_k`` nearest neighbours (the point
    itself excluded); outlier if mu_i > mean(mu) + ``multiplier`` * std(mu) (ddof=1).
    radius: outlier if fewer than ``min_k`` points (the point itself included, as in
    PDAL's radius query) lie within ``radius``.
    """
    method = str(opt["method"]).lower()
    n = len(cloud)
    cls = _classification(cloud)
    if n == 0:
        return [cloud]
    tree = cKDTree(cloud.xyz)
    if method == "statistical":
        if opt["mean_k"] < 1:
            raise ConfigError("filters.outlier: 'mean_k' must be at least 1")
        k = min(opt["mean_k"] + 1, n)
        dist, _ = tree.query(cloud.xyz, k=k)
        mu = dist.reshape(n, -1)[:, 1:].mean(axis=1) if k > 1 else np.zeros(n)
        spread = mu.std(ddof=1) if n > 1 else 0.0
        bad = mu > mu.mean() + opt["multiplier"] * spread
    elif method == "radius":
        counts = tree.query_ball_point(cloud.xyz, r=opt["radius"], return_length=True)
        bad = np.asarray(counts) < opt["min_k"]
    else:
        raise ConfigError(f"filters.outlier: 'method' must be 'statistical' or 'radius', "
                          f"got {opt['method']!r}")
    cls[bad] = opt["class"]
    return [replace(cloud, classification=cls)]


# ---------------------------------------------------------------- filters.crop


def crop(cloud: PointCloud, opt: dict[str, Any]) -> list[PointCloud]:
    """``filters.crop``: keep the points inside each bounds (inclusive), or outside with
    ``outside``; one output view per bounds, as PDAL does. 3-D bounds also test Z."""
    out = []
    for bounds in opt["bounds"]:
        inside = in_bounds(cloud.xyz, bounds)
        out.append(cloud.subset(~inside if opt["outside"] else inside))
    return out


# ---------------------------------------------------------------- filters.transformation


def transformation(cloud: PointCloud, opt: dict[str, Any]) -> list[PointCloud]:
    """``filters.transformation``: p' = M p in homogeneous float64 coordinates (row-major
    ``matrix``; divided by w only when w is not exactly 1); ``invert`` applies M^-1."""
    m = np.asarray(opt["matrix"], dtype=np.float64)
    if opt["invert"]:
        try:
            m = np.linalg.inv(m)
        except np.linalg.LinAlgError:
            raise ConfigError("filters.transformation: the matrix is singular, it cannot "
                              "be inverted") from None
    xyz = cloud.xyz
    out = xyz @ m[:3, :3].T + m[:3, 3]
    w = xyz @ m[3, :3] + m[3, 3]
    if np.any(w != 1.0):
        if np.any(w == 0.0):
            raise InputError("filters.transformation: the matrix sends points to infinity")
        out = out / w[:, None]
    return [replace(cloud, xyz=out, offset=None)]


# ---------------------------------------------------------------- filters.reprojection


def reprojection(cloud: PointCloud, opt: dict[str, Any]) -> list[PointCloud]:
    """``filters.reprojection`` with pyproj in float64, x/y in GIS order (lon, lat) as
    PDAL; ``in_srs`` defaults to the view's CRS. Points PROJ cannot transform are dropped
    (an error with ``error_on_failure``)."""
    try:
        src = CRS.from_user_input(opt["in_srs"]) if opt["in_srs"] else cloud.crs
        dst = CRS.from_user_input(opt["out_srs"])
    except Exception as exc:  # pyproj.exceptions.CRSError and friends
        raise ConfigError(f"filters.reprojection: invalid spatial reference ({exc})") from None
    if src is None:
        raise ConfigError("filters.reprojection: 'in_srs' is required, the input has no CRS")
    tr = Transformer.from_crs(src, dst, always_xy=True)
    x, y, z = tr.transform(cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2])
    xyz = np.column_stack([x, y, z]).astype(np.float64)
    ok = np.isfinite(xyz).all(axis=1)
    out = replace(cloud, xyz=xyz, crs=dst, offset=None)
    if not ok.all():
        if opt["error_on_failure"]:
            raise InputError(f"filters.reprojection: {int((~ok).sum())} points could not "
                             "be reprojected")
        warnings.warn(f"filters.reprojection: {int((~ok).sum())} points could not be "
                      "reprojected and were dropped")
        out = out.subset(ok)
    return [out]


# ---------------------------------------------------------------- filters.splitter


def split_tiles(xy: np.ndarray, length: float, buffer: float = 0.0,
                origin: tuple[float, float] | None = None
                ) -> list[tuple[tuple[int, int], np.ndarray]]:
    """Square tiles of side ``length`` from ``origin``, each grown by ``buffer`` on every
    side.

    A point belongs to the core of tile (i, j) when ``ox + i*length <= x < ox + (i+1)*length``
    (same in y); the buffered tile holds the points within ``buffer`` of its core, so the
    cores partition the input and neighbouring buffered tiles overlap by 2 * buffer.

    Returns
    -------
    list of ((i, j), indices)
        Tiles in (i, j) order, each with the sorted indices of its points.
    """
    if not length > 0 or buffer < 0:
        raise ConfigError("filters.splitter: 'length' must be > 0 and 'buffer' >= 0")
    if len(xy) == 0:
        return []
    ox, oy = origin if origin is not None else (xy[:, 0].min(), xy[:, 1].min())
    rel = xy[:, :2] - np.array([ox, oy])
    lo = np.floor((rel - buffer) / length).astype(np.int64)
    hi = np.floor((rel + buffer) / length).astype(np.int64)
    span = int((hi - lo).max()) + 1
    idx, ti, tj = [], [], []
    for di in range(span):  # a few offsets per axis, not a loop over points
        for dj in range(span):
            i, j = lo[:, 0] + di, lo[:, 1] + dj
            ok = (i <= hi[:, 0]) & (j <= hi[:, 1])
            idx.append(np.nonzero(ok)[0])
            ti.append(i[ok])
            tj.append(j[ok])
    idx, ti, tj = np.concatenate(idx), np.concatenate(ti), np.concatenate(tj)
    order = np.lexsort((idx, tj, ti))
    idx, ti, tj = idx[order], ti[order], tj[order]
    starts = np.flatnonzero(np.r_[True, (np.diff(ti) != 0) | (np.diff(tj) != 0)])
    ends = np.r_[starts[1:], len(idx)]
    return [((int(ti[s]), int(tj[s])), idx[s:e]) for s, e in zip(starts, ends)]


def splitter(cloud: PointCloud, opt: dict[str, Any]) -> list[PointCloud]:
    """``filters.splitter``: one view per tile (see :func:`split_tiles`); without
    ``origin_x``/``origin_y`` the origin is the view's minimum x / y (PDAL: arbitrary)."""
    origin = None
    if opt["origin_x"] is not None or opt["origin_y"] is not None:
        mins = cloud.xyz.min(axis=0) if len(cloud) else np.zeros(3)
        origin = (opt["origin_x"] if opt["origin_x"] is not None else mins[0],
                  opt["origin_y"] if opt["origin_y"] is not None else mins[1])
    tiles = split_tiles(cloud.xyz, opt["length"], opt["buffer"], origin)
    return [cloud.subset(ids) for _, ids in tiles]


def _smrf(cloud: PointCloud, opt: dict[str, Any]) -> list[PointCloud]:
    from .smrf import smrf

    return [smrf(cloud, opt)]


#: filter type -> implementation
FILTERS: dict[str, Callable[[PointCloud, dict[str, Any]], list[PointCloud]]] = {
    "filters.outlier": outlier, "filters.range": _range, "filters.smrf": _smrf,
    "filters.crop": crop, "filters.transformation": transformation,
    "filters.reprojection": reprojection, "filters.splitter": splitter,
}
