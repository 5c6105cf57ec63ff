"""Stations over time: a series' field (``series.laz``) against dated check points.

Each station row (one per station and epoch, ``dx,dy,dz`` cumulative since E0) is compared
with the series' cumulative displacement at the epoch of the same date-time: the nearest
epoch within :data:`TOLERANCE` (surveys are rarely at the scan's minute). Rows at the
reference epoch are skipped (nothing has moved by definition); rows with no epoch that near
get the status ``no_epoch``. The table is the paper's, with ``epoch`` and ``epoch_time``.
"""

from __future__ import annotations

import json
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from ..dimensions import stored_covariance
from ..errors import InputError
from ..io import PointCloud
from ..io.table import iso, parse_time

#: The largest gap between a station's date-time and the epoch it is compared with.
TOLERANCE = timedelta(days=1)


def is_series(cloud: PointCloud) -> bool:
    """Whether a displacement file is a series' (``series.laz``)."""
    return "E1DisplacementX" in cloud.dims


def series_times(path: Path) -> list[datetime]:
    """The epochs' date-times, from the ``series.json`` beside ``series.laz``."""
    meta = Path(path).with_name("series.json")
    try:
        epochs = json.loads(meta.read_text())["epochs"]
        return [parse_time(e["datetime"], meta) for e in epochs]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"a series' field needs its series.json beside it ({exc})",
                         path) from None


def epoch_field(cloud: PointCloud, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Epoch i's cumulative vectors, levels (1 where a vector) and covariances."""
    d = np.column_stack([cloud.dims[f"E{i}Displacement{c}"] for c in "XYZ"]).astype(float)
    level = np.isfinite(d).all(1).astype(np.uint8)
    return d, level, stored_covariance(cloud.dims, f"E{i}")


def match_epochs(station_times: list[datetime], times: list[datetime]) -> np.ndarray:
    """Each station row's epoch index (-1: none within :data:`TOLERANCE`)."""
    t = np.array([e.timestamp() for e in times])
    out = np.full(len(station_times), -1)
    for r, s in enumerate(station_times):
        k = int(np.argmin(np.abs(t - s.timestamp())))
        if abs(t[k] - s.timestamp()) <= TOLERANCE.total_seconds():
            out[r] = k
    return out


def series_table(stations, path: Path, cloud: PointCloud, radii: np.ndarray,
                 table_for) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
    """The comparison per station and epoch, and the rows of each epoch (for summaries).

    ``table_for(stations, d, level, radii, cov)`` is the one-field comparison
    (:func:`.compare.station_table` on the field's points).
    """
    if stations.times is None:
        raise InputError("a series' field is compared with dated stations: the stations CSV "
                         "needs a datetime column (one row per station and epoch)",
                         stations.path)
    times = series_times(path)
    epoch = match_epochs(stations.times, times)
    keep = np.flatnonzero(epoch != 0)
    parts, per_epoch = [], {}
    for k in sorted(set(epoch[keep].tolist())):
        rows = keep[epoch[keep] == k]
        sub = stations.subset(rows)
        if k < 0:
            nan = np.full((len(cloud), 3), np.nan)
            t = table_for(sub, nan, np.zeros(len(cloud), np.uint8), radii[rows], None)
            t["status"] = np.array(["no_epoch"] * len(rows), dtype=object)
        else:
            d, level, cov = epoch_field(cloud, k)
            t = table_for(sub, d, level, radii[rows], cov)
            per_epoch[f"E{k}"] = t
        t = {"epoch": np.full(len(rows), k), "datetime": np.array(
            [iso(x) for x in sub.times], dtype=object), "epoch_time": np.array(
            [iso(times[k]) if k >= 0 else "" for _ in rows], dtype=object), **t}
        parts.append((rows, t))
    if not parts:
        raise InputError("every station row is at the reference epoch", stations.path)
    order = np.argsort(np.concatenate([r for r, _ in parts]), kind="stable")
    cols = set.intersection(*(set(t) for _, t in parts))
    table = {c: np.concatenate([t[c] for _, t in parts])[order]
             for c in parts[0][1] if c in cols}
    return table, per_epoch


def plot_stations(rows: list[dict], path: Path) -> Path:
    """Each station's measured and estimated cumulative magnitude against time (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = [r for r in rows if r.get("epoch", -1) > 0]
    names = sorted({r["name"] for r in rows})
    cols = min(len(names), 4)
    nrows = -(-len(names) // cols)
    fig = Figure(figsize=(3.4 * cols, 2.8 * nrows), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    for k, name in enumerate(names):
        ax = fig.add_subplot(nrows, cols, k + 1)
        mine = sorted((r for r in rows if r["name"] == name), key=lambda r: r["datetime"])
        t = [parse_time(r["datetime"]).replace(tzinfo=None) for r in mine]
        for key, style, label in (("ds", "ko-", "station"), ("nn_ds", "s--", "nearest"),
                                  ("mean_ds", "^:", "mean in radius")):
            ax.plot(t, [np.nan if r.get(key) is None else r[key] for r in mine], style,
                    label=label, ms=4)
        ax.set_title(name, fontsize=9)
        ax.set_ylabel("m", fontsize=8)
        ax.tick_params(axis="x", labelrotation=45, labelsize=7)
        if k == 0:
            ax.legend(fontsize=6)
    fig.suptitle("Cumulative displacement magnitude since E0: stations and the series")
    fig.savefig(path)
    return path
