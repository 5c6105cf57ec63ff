"""The products of ``dvfgeo series``: ``series.laz`` and ``series.gpkg`` (contracts.md).

:class:`SeriesField` holds the adjusted history of the reference points (duck-typed: any
object with the attributes of ``workflow.trajectories.Trajectories``) and derives the
per-epoch dimensions from it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from datetime import datetime
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..dimensions import COVARIANCE_NAMES, DETERMINED_LIMIT, packed_covariance, significance
from ..io import PointCloud, write_points
from ..parallel import by_rows
from .gis import default_styles, grid_pick, grid_size_for, write_layers

#: Most features of the time-enabled point layer (all epochs together) and of the
#: trajectories layer.
MAX_FEATURES, MAX_TRAJECTORIES = 200_000, 20_000


@dataclass
class SeriesField:
    """The reference epoch's points with their adjusted history.

    ``times``: the n + 1 epochs' UTC date-times; ``traj``: the adjustment (x, cov, velocity,
    acceleration, chi2, dof, closure); ``normal``: (N, 3) upward normals of E0 (NaN where
    none); ``unit``: the time unit of the rates ("year" or "epoch step"); ``direct_normal``:
    the direct pairs' own normal distances and LoD95 (N, n), given where the adjustment
    leaves the normal undetermined (so the series has a normal distance wherever its direct
    pairs have one).
    """

    cloud: PointCloud
    times: list[datetime]
    traj: object
    normal: np.ndarray
    unit: str
    direct_normal: tuple[np.ndarray, np.ndarray] | None = None
    _cache: dict = dataclass_field(default_factory=dict, repr=False)

    @property
    def n(self) -> int:
        return len(self.times) - 1

    def epoch(self, i: int) -> dict[str, np.ndarray]:
        """Epoch i's (1..n) cumulative displacement, where all three directions are
        determined, its rank, LoD95, significance and normal distance with its LoD95."""
        if i not in self._cache:
            x, cov = self.traj.x[:, i - 1], self.traj.cov[:, i - 1]
            given = None if self.traj.vector is None else self.traj.vector[:, i - 1]
            e = _vector(x, cov, given) | _normal_part(x, cov, self.normal)
            if self.direct_normal is not None:
                nd, lod = (a[:, i - 1] for a in self.direct_normal)
                use = ~np.isfinite(e["nd"]) & np.isfinite(nd) & np.isfinite(lod)
                e["nd"], e["nlod"] = np.where(use, nd, e["nd"]), np.where(use, lod, e["nlod"])
            self._cache[i] = e
        return self._cache[i]

    def rate(self, name: str) -> dict[str, np.ndarray]:
        """``velocity`` or ``acceleration`` as :meth:`epoch` gives a displacement."""
        if name not in self._cache:
            self._cache[name] = _vector(getattr(self.traj, name),
                                        getattr(self.traj, name + "_cov"))
        return self._cache[name]

    def for_report(self) -> SeriesField:
        """A copy holding only what the report reads (the points' positions, each epoch's
        vector, LoD95 and significance, the velocity and the closure test): a fifth of the
        field, for another process to draw it from."""
        cache = {i: {k: self.epoch(i)[k] for k in ("d", "lod", "sig")}
                 for i in range(1, self.n + 1)}
        cache["velocity"] = {"d": self.rate("velocity")["d"]}
        traj = SimpleNamespace(dof=self.traj.dof, closure=self.traj.closure)
        return SeriesField(PointCloud(self.cloud.xyz, crs=self.cloud.crs), self.times, traj,
                           np.empty((0, 3)), self.unit, None, cache)

    def counts(self) -> dict:
        """Points with a vector, a normal distance, a significant vector per epoch, and the
        closure test's results."""
        out = {"points": len(self.cloud), "epochs": {}}
        for i in range(1, self.n + 1):
            e = self.epoch(i)
            out["epochs"][f"E{i}"] = {
                "vectors": int(np.isfinite(e["d"]).all(1).sum()),
                "normal_distances": int(np.isfinite(e["nd"]).sum()),
                "significant": int(e["sig"].sum())}
        tested = self.traj.dof > 0
        fail = self.traj.closure
        v = self.rate("velocity")
        out["closure"] = {"tested": int(tested.sum()), "failed": int(fail.sum()),
                          "passed_share": (float(1 - fail[tested].mean()) if tested.any()
                                           else None)}
        out["velocity"] = {"vectors": int(np.isfinite(v["d"]).all(1).sum()),
                           "significant": int(v["sig"].sum()), "unit": f"m/{self.unit}"}
        return out


def _vector(x: np.ndarray, cov: np.ndarray, given: np.ndarray | None = None
            ) -> dict[str, np.ndarray]:
    """A vector where ``given`` (default: where all three directions are determined), with
    its rank, LoD95 and significance over the determined directions."""
    rank, lod, sig = by_rows(significance, x, cov)          # on two threads where free
    given = (rank == 3) if given is None else given
    return {"d": np.where(given[:, None], x, np.nan), "rank": rank,
            "lod": np.where(given, lod, np.nan), "sig": np.where(given, sig, 0).astype(np.uint8)}


def _normal_part(x, cov, normal) -> dict[str, np.ndarray]:
    """The displacement along the reference normal, where that direction is determined."""
    with np.errstate(invalid="ignore"):
        var = np.einsum("ni,nij,nj->n", normal, cov, normal)
        nd = np.einsum("ni,ni->n", normal, x)
    ok = np.isfinite(var) & (var < DETERMINED_LIMIT) & np.isfinite(nd)
    return {"nd": np.where(ok, nd, np.nan), "nlod": np.where(ok, 1.96 * np.sqrt(
        np.maximum(var, 0.0)), np.nan)}


def series_dimensions(field: SeriesField) -> tuple[dict, dict]:
    """The extra dimensions of ``series.laz`` and their descriptions."""
    dims, desc = {}, {}

    def put(name, value, dtype, text):
        dims[name], desc[name] = np.asarray(value).astype(dtype), text

    for i in range(1, field.n + 1):
        e = field.epoch(i)
        for k, c in enumerate("XYZ"):
            put(f"E{i}Displacement{c}", e["d"][:, k], np.float64, f"E0-E{i} displacement {c} (m)")
        put(f"E{i}LoD95", e["lod"], np.float32, f"E{i} LoD95 (m)")
        put(f"E{i}Significant", e["sig"], np.uint8, f"E{i} 1: significant at 95%")
        put(f"E{i}Rank", e["rank"], np.uint8, f"E{i} determined directions")
        put(f"E{i}NormalDistance", e["nd"], np.float32, f"E{i} along the E0 normal (m)")
        put(f"E{i}NormalLoD95", e["nlod"], np.float32, f"E{i} normal LoD95 (m)")
        cov = packed_covariance(field.traj.cov[:, i - 1])
        for k, name in enumerate(COVARIANCE_NAMES):
            put(f"E{i}{name[3:]}", np.where(np.isfinite(e["d"]).all(1), cov[:, k], np.nan),
                np.float64, f"E{i} covariance {name[-2:].lower()} (m2)")
    unit = "yr" if field.unit == "year" else "step"
    for name in ("velocity", "acceleration"):
        r = field.rate(name)
        cap = name.capitalize()
        power = "" if name == "velocity" else "2"
        for k, c in enumerate("XYZ"):
            put(f"{cap}{c}", r["d"][:, k], np.float64, f"{name} {c} (m/{unit}{power})")
        put(f"{cap}LoD95", r["lod"], np.float32, f"{name} LoD95 (m/{unit}{power})")
        put(f"{cap}Significant", r["sig"], np.uint8, f"{name} significant at 95%")
    t = field.traj
    put("DVFClosure", t.closure, np.uint8, "1: direct and chained disagree")
    put("DVFClosureChi2", t.chi2, np.float32, "closure test statistic")
    put("DVFClosureDof", t.dof, np.uint8, "closure degrees of freedom")
    return dims, desc


def write_series_laz(path: str | os.PathLike, field: SeriesField) -> Path:
    """Every reference point, its coordinates unchanged, with the series' dimensions."""
    dims, desc = series_dimensions(field)
    return write_points(path, field.cloud, dims, desc)


def _thin(xyz: np.ndarray, valid: np.ndarray, target: int) -> np.ndarray:
    idx = np.flatnonzero(valid)
    if len(idx) <= target:
        return idx
    return idx[grid_pick(xyz[idx], grid_size_for(xyz[idx], target))]


def write_series_gpkg(path: str | os.PathLike, field: SeriesField) -> dict:
    """Write ``series.gpkg`` atomically: the time-enabled POINTZ layer ``epochs`` (one
    feature per thinned point and epoch, E0 included at zero, ``epoch_time`` the epoch's UTC
    date-time, geometry at the E0 position) and the LINESTRINGZ layer ``trajectories``
    (p + x_i through the epochs with a full vector); what they hold."""
    layers, styles, info = _series_layers(field)
    write_layers(path, layers, {"epochs": "Point Z", "trajectories": "LineString Z"}, styles)
    return info


def _series_layers(field: SeriesField) -> tuple[dict, dict, dict]:
    import geopandas as gpd
    import pandas as pd
    import shapely

    xyz = field.cloud.xyz
    epochs = [field.epoch(i) for i in range(1, field.n + 1)]
    full = np.column_stack([np.isfinite(e["d"]).all(1) for e in epochs])
    seen = full | np.column_stack([np.isfinite(e["nd"]) for e in epochs])
    keep = _thin(xyz, seen.any(1), MAX_FEATURES // (field.n + 1))
    zero = {"d": np.zeros((len(xyz), 3)), "rank": np.full(len(xyz), 3, np.uint8),
            "lod": np.zeros(len(xyz)), "sig": np.zeros(len(xyz), np.uint8),
            "nd": np.zeros(len(xyz)), "nlod": np.zeros(len(xyz))}
    closure = field.traj.closure.astype(np.uint8)
    frames = []
    for i, e in enumerate([zero] + epochs):
        d = e["d"][keep]
        frames.append(pd.DataFrame({
            "point": keep, "epoch": i,
            "epoch_time": pd.Timestamp(field.times[i]).tz_convert("UTC"),
            "dx": d[:, 0], "dy": d[:, 1], "dz": d[:, 2],
            "magnitude": np.linalg.norm(d, axis=1), "lod95": e["lod"][keep],
            "significant": e["sig"][keep], "rank": e["rank"][keep],
            "normal_distance": e["nd"][keep], "normal_lod95": e["nlod"][keep],
            "closure": closure[keep]}))
    table = pd.concat(frames, ignore_index=True)
    p = xyz[table["point"].to_numpy()]
    points = gpd.GeoDataFrame(table, geometry=shapely.points(p), crs=field.cloud.crs)
    lines = _trajectories(field, epochs, full)
    layers = {"epochs": points, "trajectories": lines}
    styles = default_styles(layers, "series_")
    return layers, styles, {"epoch_features": len(points), "points": len(keep),
                            "trajectories": len(lines), "styles": sorted(styles)}


def _trajectories(field: SeriesField, epochs: list[dict], full: np.ndarray):
    import geopandas as gpd
    import shapely

    xyz = field.cloud.xyz
    keep = _thin(xyz, full.sum(1) >= 1, MAX_TRAJECTORIES)
    verts = [xyz[keep][:, None, :]] + [(xyz[keep] + np.nan_to_num(e["d"][keep]))[:, None, :]
                                       for e in epochs]
    verts = np.concatenate(verts, axis=1)                 # (k, n + 1, 3)
    use = np.column_stack([np.ones(len(keep), bool), full[keep]])
    coords = verts[use]
    lines = shapely.linestrings(coords, indices=np.repeat(np.arange(len(keep)), use.sum(1)))
    v = field.rate("velocity")
    last = epochs[-1]["d"][keep]
    return gpd.GeoDataFrame({
        "point": keep, "vertices": use.sum(1),
        "total": np.linalg.norm(last, axis=1),
        "velocity": np.linalg.norm(v["d"][keep], axis=1), "velocity_lod95": v["lod"][keep],
        "closure": field.traj.closure[keep].astype(np.uint8)},
        geometry=lines, crs=field.cloud.crs)
