"""``dvfgeo compare``: displacement fields against GNSS / total-station check points.

Definitions (the paper's station tables; contracts.md), for a station's measured vector ``d``
and an estimate ``e``: ``dev_x``, ``dev_y``, ``dev_z`` = ``|e_x - d_x|``, ... (the paper's
``|ΔD_X|``, ...); ``dev_s`` = ``|S(e) - |d||``, the absolute difference of the *magnitudes* (the
paper's ``|ΔD_S|``, "the absolute deviation in the displacement magnitude"); besides,
``dev_vec`` = ``|e - d|``, the length of the difference vector.

Two estimates per station: ``nn_*``, the estimate at the source point nearest the station (3D
distance ``nn_distance``), with ``S(e) = |e|``; ``mean_*``, the mean of the ``n_radius``
estimates within ``radius`` (3D, 15 m by default), with ``S(e)`` the mean of their magnitudes
(the paper's mean magnitude), and ``mad_*``, their MAD: the paper's *mean absolute deviation*
about the mean, ``mean(|v - mean(v)|)``, of each component and of the magnitudes.
``status``: ``ok``; ``no_estimate_nearest`` (the nearest point has none; the mean is given);
``no_estimate`` (none within the radius); ``outside_cloud`` (no source point within it).

Where the field has covariances: ``nn_mahalanobis`` = sqrt(eᵀ(Σ + Σs)⁺e), the normalised error
of the nearest estimate, with Σ its covariance, Σs = diag(sx², sy², sz²) the station's own (the
optional columns sx, sy, sz; zero without them) and the pseudo-inverse over the r = ``nn_rank``
determined directions; ``nn_agree95`` = 1 where eᵀ(Σ + Σs)⁺e ≤ χ²_r (the two agree at 95 %).
"""

from __future__ import annotations

import csv
import math
import os
from collections import Counter
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ..atomic import atomic_path, prepare_out_dir, write_json
from ..dimensions import mahalanobis, stored_covariance, within_95
from ..errors import InputError
from ..io import read_points
from ..io.table import Table, iso, parse_time, read_table
from ..progress import silent
from .compare_series import is_series, plot_stations, series_table
from .gis import write_layers
from .laz import dvf_arrays

PRODUCTS = ("stations.csv", "stations.gpkg", "stations.png", "compare.json")
FIELDS = ("name", "x", "y", "z", "dx", "dy", "dz")
#: Optional columns: the 1σ of the measured displacement (m).
SIGMA = ("sx", "sy", "sz")
DEFAULT_RADIUS = 15.0
_DEV = ("dev_x", "dev_y", "dev_z", "dev_s", "dev_vec")
STATUS = ("ok", "no_estimate_nearest", "no_estimate", "outside_cloud")
#: The definitions above, as compare.json records them.
DEFINITIONS = " ".join((__doc__ or "\n\n").split("\n\n", 1)[1].replace("``", "").split())


@dataclass
class Stations:
    """Check points of a stations CSV (contracts.md)."""

    path: Path                   #: the file
    names: list[str]             #: (S,) unique names
    xyz: np.ndarray              #: (S, 3) float64 positions at epoch 1
    d: np.ndarray                #: (S, 3) measured displacements (m)
    extra: dict[str, np.ndarray]  #: other columns (float where all are numbers, else str)
    sigma: np.ndarray | None = None  #: (S, 3) 1σ of ``d`` (m), from sx, sy, sz
    times: list[datetime] | None = None  #: (S,) UTC date-times (a series' stations CSV)

    def subset(self, keep: np.ndarray) -> "Stations":
        """The stations (rows) at the indices ``keep``."""
        return replace(self, names=[self.names[i] for i in keep], xyz=self.xyz[keep],
                       d=self.d[keep], extra={k: v[keep] for k, v in self.extra.items()},
                       sigma=None if self.sigma is None else self.sigma[keep],
                       times=None if self.times is None else [self.times[i] for i in keep])


def _pairs(items: Iterable[str], what: str) -> list[tuple[str, str]]:
    """``KEY=VALUE`` pairs from repeated and comma-separated option values."""
    pairs = []
    for item in items:
        for part in (p.strip() for p in item.split(",")):
            key, eq, value = part.rpartition("=")
            if not part or not eq or not key.strip() or not value.strip():
                raise InputError(f"{what}: expected KEY=VALUE, got {part!r}")
            pairs.append((key.strip(), value.strip()))
    return pairs


def parse_columns(items: Iterable[str]) -> dict[str, str]:
    """``--columns name=ID,x=E,...``: the contract's field name to the file's header name."""
    mapping = dict(_pairs(items, "--columns"))
    unknown = sorted(set(mapping) - set(FIELDS) - set(SIGMA))
    if unknown:
        raise InputError(f"--columns: unknown field(s) {', '.join(unknown)} "
                         f"(fields: {', '.join(FIELDS + SIGMA)})")
    return mapping


def parse_station_radius(items: Iterable[str]) -> dict[str, float]:
    """``--station-radius T5=2.5``: a radius (m) per station name."""
    out = {name: _float(value) for name, value in _pairs(items, "--station-radius")}
    bad = [name for name, r in out.items() if not r > 0]
    if bad:
        raise InputError(f"--station-radius {bad[0]}: not a positive number of metres")
    return out


def _float(text: str) -> float:
    """The number in ``text``; NaN where it is none or not finite."""
    try:
        value = float(text)
    except ValueError:
        return math.nan
    return value if math.isfinite(value) else math.nan


def _number(table: Table, text: str, line: int, name: str, column: str) -> float:
    value = table.number(text)
    if math.isnan(value):
        mark = " (this file writes decimal commas)" if table.decimal == "," else ""
        raise InputError(f"row {line} (station {name!r}), column {column}: {text!r} is not a "
                         f"finite number{mark}", table.path)
    return value


def read_stations(path: str | os.PathLike, columns: dict[str, str] | None = None) -> Stations:
    """Read a stations CSV: a header with ``name,x,y,z,dx,dy,dz`` (or the names ``columns``
    maps them to) and any other columns, as spreadsheets save it (separator, decimal mark
    and encoding detected: :mod:`dvf_geo.io.table`). With a ``datetime`` column (ISO 8601)
    the file holds a series: one row per station and epoch, ``dx,dy,dz`` cumulative.

    Raises
    ------
    InputError
        Missing file or columns, an empty file, non-numeric values, duplicate names.
    """
    table = read_table(path, "stations")
    path, header = table.path, table.header
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise InputError(f"duplicate column name(s) {', '.join(dup)}", path)
    field = {k: (columns or {}).get(k, k) for k in FIELDS}
    missing = [k if field[k] == k else f"{k} (as {field[k]!r})" for k in FIELDS
               if field[k] not in header]
    if missing:
        raise InputError(f"missing column(s) {', '.join(missing)} (header: {', '.join(header)}; "
                         "map other names with --columns)", path)
    pos = {k: header.index(field[k]) for k in FIELDS}
    tcol = (columns or {}).get("datetime", "datetime")
    tpos = header.index(tcol) if tcol in header else None
    names, lines, numbers, rows, times = [], [], [], [], []
    for line, row in zip(table.lines, table.rows):
        name = row[pos["name"]]
        if not name:
            raise InputError(f"row {line}: empty station name", path)
        numbers.append([_number(table, row[pos[k]], line, name, field[k]) for k in FIELDS[1:]])
        names.append(name)
        lines.append(line)
        rows.append(row)
        if tpos is not None:
            times.append(parse_time(row[tpos], f"{path}: row {line}"))
    if not rows:
        raise InputError("no stations (only a header)", path)
    keys = list(zip(names, map(iso, times))) if tpos is not None else names
    dup = [n for n, c in Counter(keys).items() if c > 1]
    if dup:
        where = [f"{n if tpos is None else ' at '.join(n)} (rows "
                 f"{', '.join(str(ln) for ln, m in zip(lines, keys) if m == n)})" for n in dup]
        raise InputError(f"duplicate station {'name' if tpos is None else 'and date-time'}"
                         f"(s): {'; '.join(where)}", path)
    values = np.array(numbers, dtype=np.float64)
    sigma, spos = _sigma(table, rows, lines, names, columns)
    extra = {h: np.array([r[i] for r in rows], dtype=object) for i, h in enumerate(header)
             if i not in pos.values() and i not in spos and i != tpos}
    parsed = {h: np.array([table.number(x) for x in v]) for h, v in extra.items()}
    extra = {h: parsed[h] if np.isfinite(parsed[h]).all() else v for h, v in extra.items()}
    return Stations(path, names, values[:, :3], values[:, 3:], extra, sigma,
                    times if tpos is not None else None)


def _sigma(table: Table, rows: list[list[str]], lines: list[int], names: list[str],
           columns: dict[str, str] | None) -> tuple[np.ndarray | None, set[int]]:
    """The optional sx, sy, sz columns (all three or none; finite numbers >= 0)."""
    header, path = table.header, table.path
    field = {k: (columns or {}).get(k, k) for k in SIGMA}
    present = [k for k in SIGMA if field[k] in header]
    if not present:
        return None, set()
    if len(present) < 3:
        raise InputError(f"column(s) {', '.join(present)} without "
                         f"{', '.join(k for k in SIGMA if k not in present)}: the station "
                         "sigmas need all of sx, sy, sz", path)
    pos = [header.index(field[k]) for k in SIGMA]
    out = np.empty((len(rows), 3))
    for i, (row, line, name) in enumerate(zip(rows, lines, names)):
        for k, (c, key) in enumerate(zip(pos, SIGMA)):
            v = _number(table, row[c], line, name, field[key])
            if v < 0 or math.isinf(v):
                raise InputError(f"row {line} (station {name!r}), column {field[key]}: "
                                 f"{row[c]!r} is not a standard deviation (>= 0)", path)
            out[i, k] = v
    return out, set(pos)


def reproject(stations: Stations, source_crs, target_crs) -> Stations:
    """Stations (positions and vectors) from ``source_crs`` into ``target_crs``.

    A vector becomes the difference of its transformed end points. In a geographic source CRS
    the vectors are read as local east, north, up metres and their end points found on the
    ellipsoid.
    """
    from pyproj import Transformer

    to = Transformer.from_crs(source_crs, target_crs, always_xy=True)
    x, y, z = stations.xyz.T
    d = stations.d
    if source_crs.is_geographic:
        geod = source_crs.get_geod()
        az = np.degrees(np.arctan2(d[:, 0], d[:, 1]))
        ex, ey, _ = geod.fwd(x, y, az, np.hypot(d[:, 0], d[:, 1]))
    else:
        ex, ey = x + d[:, 0], y + d[:, 1]
    p = np.column_stack(to.transform(x, y, z))
    q = np.column_stack(to.transform(ex, ey, z + d[:, 2]))
    if not (np.isfinite(p).all() and np.isfinite(q).all()):
        raise InputError(f"stations cannot be reprojected from {source_crs.to_string()} to "
                         f"{target_crs.to_string()} (outside the CRS's area?)", stations.path)
    return replace(stations, xyz=p, d=q - p)


def parse_crs(text: str):
    """``--stations-crs``: a pyproj CRS from any user input (``EPSG:2056``, WKT, ...)."""
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    try:
        return CRS.from_user_input(text)
    except CRSError as exc:
        raise InputError(f"--stations-crs: invalid CRS {text!r} ({exc})") from None


def deviations(estimate: np.ndarray, magnitude: np.ndarray,
               measured: np.ndarray) -> dict[str, np.ndarray]:
    """``dev_x/y/z`` (absolute component differences), ``dev_s`` (absolute difference of the
    estimate's magnitude ``magnitude`` and the measured one) and ``dev_vec`` (length of the
    difference vector), for (S, 3) estimates and measurements."""
    diff = np.abs(estimate - measured)
    return {"dev_x": diff[:, 0], "dev_y": diff[:, 1], "dev_z": diff[:, 2],
            "dev_s": np.abs(magnitude - np.linalg.norm(measured, axis=1)),
            "dev_vec": np.linalg.norm(estimate - measured, axis=1)}


def station_table(stations: Stations, xyz: np.ndarray, d: np.ndarray, level: np.ndarray,
                  radii: np.ndarray, cov: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Compare a field (source points ``xyz``, vectors ``d``, ``level`` 0 where none) with
    stations in its CRS, each with its radius in ``radii`` (see the module docstring).

    Returns
    -------
    dict
        Columns of length S: ``name``, ``x``, ``y``, ``z``, ``dx``, ``dy``, ``dz``, ``ds``, the
        extra columns, ``radius``, ``status``, ``nn_*``, ``n_radius``, ``mean_*``, ``mad_*``;
        with the field's (N, 3, 3) covariances ``cov``, ``nn_mahalanobis``, ``nn_rank`` and
        ``nn_agree95``.
    """
    from scipy.spatial import cKDTree

    s = len(stations.names)
    est = (level > 0) & np.isfinite(d).all(axis=1)
    reach = float(radii.max())                      # farther points are beyond every radius
    idx = np.flatnonzero(np.all((xyz >= stations.xyz.min(axis=0) - reach)
                                & (xyz <= stations.xyz.max(axis=0) + reach), axis=1))
    nn_vec, mean_vec, mad = (np.full((s, k), np.nan) for k in (3, 3, 4))
    nn_dist, mean_mag, count = np.full(s, np.nan), np.full(s, np.nan), np.zeros(s, np.int64)
    nn_cov = np.full((s, 3, 3), np.nan)
    status = np.array(["outside_cloud"] * s, dtype=object)
    tree = cKDTree(xyz[idx]) if len(idx) else None
    dist, nn = tree.query(stations.xyz) if tree is not None else (np.full(s, np.inf), None)
    for i in np.flatnonzero(dist <= radii):         # stations loop; vectorised inside
        nn_dist[i], j = dist[i], idx[nn[i]]
        members = idx[np.asarray(tree.query_ball_point(stations.xyz[i], radii[i]), np.int64)]
        members = members[est[members]]
        count[i] = len(members)
        status[i] = "ok" if est[j] else "no_estimate_nearest" if len(members) else "no_estimate"
        nn_vec[i] = d[j] if est[j] else np.nan
        if cov is not None and est[j]:
            nn_cov[i] = cov[j]
        if len(members):
            v = np.column_stack([d[members], np.linalg.norm(d[members], axis=1)])
            mean_vec[i], mean_mag[i] = v[:, :3].mean(axis=0), v[:, 3].mean()
            mad[i] = np.mean(np.abs(v - v.mean(axis=0)), axis=0)   # mean absolute deviation
    measured = {"name": np.array(stations.names, dtype=object),
                **{k: stations.xyz[:, i] for i, k in enumerate("xyz")},
                **{f"d{k}": stations.d[:, i] for i, k in enumerate("xyz")},
                "ds": np.linalg.norm(stations.d, axis=1)}
    if stations.sigma is not None:
        measured |= {k: stations.sigma[:, i] for i, k in enumerate(SIGMA)}
    result = {"radius": np.asarray(radii, dtype=np.float64), "status": status,
              "nn_distance": nn_dist}
    for prefix, vec, smag in (("nn", nn_vec, np.linalg.norm(nn_vec, axis=1)),
                              ("mean", mean_vec, mean_mag)):
        result.update({"n_radius": count} if prefix == "mean" else {})
        result.update({f"{prefix}_d{k}": vec[:, i] for i, k in enumerate("xyz")})
        result[f"{prefix}_ds"] = smag
        result.update({f"{prefix}_{k}": v for k, v in deviations(vec, smag, stations.d).items()})
    result.update({f"mad_d{k}": mad[:, i] for i, k in enumerate("xyzs")})
    if cov is not None:
        result.update(_agreement(nn_vec - stations.d, nn_cov, stations.sigma))
    taken = {"run", *measured, *result}             # station columns keep their place
    extra = {(k if k not in taken else f"station_{k}"): v for k, v in stations.extra.items()}
    return {**measured, **extra, **result}


def _agreement(err: np.ndarray, cov: np.ndarray, sigma: np.ndarray | None
               ) -> dict[str, np.ndarray]:
    """Each station's normalised error against the estimate's and its own covariance."""
    total = cov + (0.0 if sigma is None else np.einsum("si,ij->sij", sigma ** 2, np.eye(3)))
    m = np.full(len(err), np.nan)
    rank, agree = np.zeros(len(err), np.int64), np.full(len(err), np.nan)
    ok = np.isfinite(err).all(axis=1) & np.isfinite(total).all(axis=(1, 2))
    if ok.any():
        m2, r = mahalanobis(err[ok], total[ok])
        m[ok], rank[ok] = np.sqrt(m2), r
        agree[ok] = np.where(r > 0, within_95(err[ok], total[ok]), np.nan)
    return {"nn_mahalanobis": m, "nn_rank": rank, "nn_agree95": agree}


def summarise(table: dict[str, np.ndarray]) -> dict:
    """Median and maximum of each deviation over the stations that have one, and counts."""
    def stats(v: np.ndarray) -> dict:
        v = v[np.isfinite(v)]
        return {"median": _plain(np.median(v)) if len(v) else None,
                "max": _plain(v.max()) if len(v) else None}

    agree = table.get("nn_agree95", np.zeros(0)).astype(np.float64)
    return {"stations": len(table["name"]),
            "status": {k: int(np.sum(table["status"] == k)) for k in STATUS},
            "agree95": {"tested": int(np.isfinite(agree).sum()),
                        "agree": int(np.nansum(agree))},
            **{p: {k: stats(table[f"{p}_{k}"].astype(np.float64)) for k in _DEV}
               for p in ("nn", "mean")}}


def _run_names(paths: list[Path]) -> list[str]:
    """The run folder name of each displacement file (its whole path where names clash)."""
    folders = [p.resolve().parent for p in paths]
    names = [f.name if [g.name for g in folders].count(f.name) == 1 else str(f) for f in folders]
    twice = [p for p, n in zip(paths, names) if names.count(n) > 1]
    if twice:
        raise InputError("displacement file given more than once", twice[0])
    return names


def _plain(v):
    """A table value for JSON: float (None for NaN, to 1 µm), int or str."""
    if isinstance(v, (float, np.floating)):
        return round(float(v), 6) if np.isfinite(v) else None
    return v.item() if isinstance(v, np.generic) else v


def _rows(table: dict[str, np.ndarray]) -> list[dict]:
    return [{k: _plain(v[i]) for k, v in table.items()} for i in range(len(table["name"]))]


def _write_csv(path: Path, rows: list[dict]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows({k: "" if v is None else v for k, v in r.items()} for r in rows)


def _write_gpkg(path: Path, table: dict[str, np.ndarray], crs) -> None:
    import geopandas as gpd
    import shapely

    xyz = np.column_stack([np.asarray(table[k], dtype=np.float64) for k in "xyz"])
    frame = gpd.GeoDataFrame({k: (v.astype(str) if v.dtype == object else v)
                              for k, v in table.items()}, geometry=shapely.points(xyz), crs=crs)
    write_layers(path, {"stations": frame}, {"stations": "Point Z"})


def compare(dvf: str | os.PathLike | Iterable[str | os.PathLike], stations: str | os.PathLike,
            out: str | os.PathLike, radius: float = DEFAULT_RADIUS,
            columns: dict[str, str] | None = None, stations_crs: str | None = None,
            station_radius: dict[str, float] | None = None, overwrite: bool = False,
            log: Callable[[str], None] = print,
            progress: Callable[[str, float], None] = silent) -> dict:
    """Compare one or more displacement fields with check points; write the tables.

    Parameters
    ----------
    dvf
        One ``displacements.laz`` or several (a time series; ``run`` column: folder name).
    stations
        Stations CSV (:func:`read_stations`), in the fields' CRS unless ``stations_crs``.
    out
        Output folder: ``stations.csv``, ``stations.gpkg`` (POINTZ, the fields' CRS),
        ``compare.json`` (rows, overall and per-run median/max deviations).
    radius, station_radius
        Radius (m) of the mean, and overrides by station name.
    columns
        The contract's field names to the file's (``{"name": "ID", "x": "E"}``).
    stations_crs
        CRS of the stations (pyproj user input), reprojected to the fields' CRS.
    overwrite
        Replace existing outputs.
    log, progress
        Callbacks for warnings and ``progress(stage, fraction)``.

    Returns
    -------
    dict
        The content of ``compare.json``.
    """
    paths = [Path(dvf)] if isinstance(dvf, (str, os.PathLike)) else [Path(p) for p in dvf]
    if not paths:
        raise InputError("no displacement file given (--dvf)")
    if not radius > 0:
        raise InputError(f"--radius {radius}: not a positive number of metres")
    prepare_out_dir(out, PRODUCTS, overwrite, create=False)
    st = read_stations(stations, columns)
    unknown = sorted(set(station_radius or {}) - set(st.names))
    if unknown:
        raise InputError(f"--station-radius: no station named {', '.join(unknown)}", st.path)
    radii = np.array([(station_radius or {}).get(n, radius) for n in st.names])
    source_crs = parse_crs(stations_crs) if stations_crs else None
    names = _run_names(paths)
    tables, crs = [], None
    for k, (path, name) in enumerate(zip(paths, names)):
        progress("compare", k / len(paths))
        cloud = read_points(path)
        if k == 0:
            crs = cloud.crs
            if source_crs is not None:
                if crs is None:
                    raise InputError("has no CRS, so --stations-crs cannot be applied", path)
                st = reproject(st, source_crs, crs)
        elif (cloud.crs is None) != (crs is None) or (crs is not None and cloud.crs != crs):
            raise InputError(f"CRS differs from that of {paths[0]}", path)
        if is_series(cloud):
            if len(paths) > 1:
                raise InputError("a series' field is compared alone (one --dvf)", path)
            table, by_epoch = series_table(
                st, path, cloud, radii,
                lambda sub, e, lev, r, c: station_table(sub, cloud.xyz, e, lev, r, c))
            table = {"run": np.array([name] * len(table["name"]), dtype=object), **table}
        else:
            d, level = dvf_arrays(cloud, path)
            cov = stored_covariance(cloud.dims)
            table = {"run": np.array([name] * len(st.names), dtype=object),
                     **station_table(st, cloud.xyz, d, level, radii, cov)}
            by_epoch = None
        if np.all(table["status"] == "outside_cloud"):
            log(f"{path}: no station lies within its radius of any point; are the stations "
                "in the cloud's CRS (see --stations-crs)?")
        tables.append(table)
    table = {k: np.concatenate([t[k] for t in tables]) for k in tables[0]}
    report = {"dvf": [str(p) for p in paths], "runs": names, "stations": str(st.path),
              "stations_crs": stations_crs, "crs": None if crs is None else crs.to_string(),
              "radius_m": radius, "station_radius_m": dict(station_radius or {}),
              "definitions": DEFINITIONS,
              "summary": summarise(table),
              "by_run": {n: summarise(t) for n, t in zip(names, tables)},
              **({"by_epoch": {k: summarise(t) for k, t in by_epoch.items()}}
                 if by_epoch is not None else {}),
              "rows": _rows(table)}
    out = prepare_out_dir(out, PRODUCTS, overwrite)
    _write_csv(out / "stations.csv", report["rows"])
    _write_gpkg(out / "stations.gpkg", table, crs)
    if by_epoch is not None and any(r["epoch"] > 0 for r in report["rows"]):
        with atomic_path(out / "stations.png", ".tmp.png") as tmp:
            plot_stations(report["rows"], tmp)
        report["plot"] = "stations.png"
    write_json(out / "compare.json", report)
    progress("done", 1.0)
    return report


_TABLE = [("run", "run"), ("station", "name"), ("status", "status"),
          ("nn_dist", "nn_distance"), *((f"nn|d{c.upper()}|", f"nn_dev_{c}") for c in "xyzs"),
          ("radius", "radius"), ("n", "n_radius"),
          *((f"mean|d{c.upper()}|", f"mean_dev_{c}") for c in "xyzs"), ("MAD(S)", "mad_ds"),
          ("nn_m", "nn_mahalanobis"), ("agree95", "nn_agree95")]


def format_table(report: dict) -> str:
    """The comparison as a fixed-width text table (metres), with median and max rows."""
    cols = _TABLE if len(report["runs"]) > 1 else _TABLE[1:]
    if report["rows"] and "epoch" in report["rows"][0]:        # a series: per epoch
        cols = [cols[0], ("epoch", "epoch"), ("date", "datetime"), *cols[1:]]

    def fmt(v) -> str:
        return "-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)

    def summary(key: str, stat: str) -> str:
        if "_dev_" not in key:
            return ""
        prefix, dev = key.split("_", 1)
        return fmt(report["summary"][prefix][dev][stat])

    rows = [[h for h, _ in cols]] + [[fmt(r.get(k)) for _, k in cols] for r in report["rows"]]
    rows += [[stat if k == "name" else summary(k, stat) for _, k in cols]
             for stat in ("median", "max")]
    widths = [max(map(len, c)) for c in zip(*rows)]
    lines = ["  ".join(c.ljust(w) if k in ("run", "name", "status") else c.rjust(w)
                       for c, w, (_, k) in zip(r, widths, cols)) for r in rows]
    rule = "-" * len(lines[0])
    return "\n".join([lines[0], rule, *lines[1:-2], rule, *lines[-2:]])
