"""The report of ``dvfgeo series``: one self-contained HTML page (figures embedded).

Magnitude against time is drawn per region: the moving areas are found in the data (the
points significant at the last epoch, joined on a plan grid of 1/50 of the slope's extent,
the largest connected areas first) and the stable ground is every point with a vector that
is never significant. With a series comparison (:func:`.compare.compare` of ``series.laz``
with dated stations) each station's measured and estimated series is drawn too.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from .report import _CSS, _figure, _map, _table, thin_xy
from .series import SeriesField

#: Most moving areas drawn, and the grid (cells across the extent) that joins them.
MAX_REGIONS, REGION_GRID = 6, 50


def regions(xy: np.ndarray, significant: np.ndarray, vectors: np.ndarray
            ) -> tuple[np.ndarray, list[str]]:
    """Each point's region (-1: none) and the regions' names: the moving areas (largest
    first), then the stable ground."""
    from scipy import ndimage

    label = np.full(len(xy), -1)
    names: list[str] = []
    if significant.any():
        lo = xy.min(axis=0)
        cell = max(float(np.ptp(xy, axis=0).max()) / REGION_GRID, 1e-9)
        ij = np.floor((xy - lo) / cell).astype(np.int64)
        grid = np.zeros(ij.max(axis=0) + 1, bool)
        grid[tuple(ij[significant].T)] = True
        lab, k = ndimage.label(grid, structure=np.ones((3, 3)))
        point_lab = np.where(significant, lab[tuple(ij.T)], 0)
        sizes = np.bincount(point_lab, minlength=k + 1)[1:]
        for rank, comp in enumerate(np.argsort(-sizes)[:MAX_REGIONS]):
            if sizes[comp] < max(10, 0.01 * significant.sum()):
                break
            label[point_lab == comp + 1] = rank
            names.append(f"moving area {rank + 1}")
    stable = vectors & ~significant & (label < 0)
    label[stable] = len(names)
    names.append("stable ground")
    return label, names


def _image_html(png: bytes, caption: str) -> str:
    """A PNG embedded as a figure with its caption."""
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _figure_html(fig, caption: str) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return _image_html(buf.getvalue(), caption)


def _time_plot(field: SeriesField, label: np.ndarray, names: list[str]) -> str:
    import matplotlib.dates as mdates

    fig, (ax, bx) = _figure(2, 11.0, 4.5)
    times = [t.replace(tzinfo=None) for t in field.times]
    epochs = [field.epoch(i) for i in range(1, field.n + 1)]
    mag = np.column_stack([np.zeros(len(label))] + [np.linalg.norm(e["d"], axis=1)
                                                    for e in epochs])
    lod = np.column_stack([np.zeros(len(label))] + [e["lod"] for e in epochs])
    xy = field.cloud.xyz[:, :2] - field.cloud.xyz[:, :2].min(axis=0)
    for r, name in enumerate(names):
        sel = label == r
        with np.errstate(all="ignore"):
            q = np.nanpercentile(np.where(sel[:, None], mag, np.nan), [25, 50, 75], axis=0)
            lq = np.nanmedian(np.where(sel[:, None], lod, np.nan), axis=0)
        line, = ax.plot(times, q[1], marker="o", label=f"{name} ({int(sel.sum())} points)")
        ax.fill_between(times, q[0], q[2], color=line.get_color(), alpha=0.2)
        ax.plot(times, lq, ls=":", color=line.get_color())
        keep = thin_xy(xy[sel], np.zeros(int(sel.sum())), 20_000)
        bx.scatter(xy[sel][keep, 0], xy[sel][keep, 1], s=1.0, linewidths=0,
                   color=line.get_color())
    ax.set(title="Cumulative displacement since E0 (median, quartiles; dotted: median "
           "LoD95)", ylabel="m")
    ax.xaxis.set_major_formatter(mdates.ConciseDateFormatter(ax.xaxis.get_major_locator()))
    ax.legend(fontsize=7)
    bx.set(title="Regions", xlabel="x - x0 (m)", ylabel="y - y0 (m)", aspect="equal")
    return _figure_html(fig, "Magnitude against time per region (the moving areas are the "
                        "points significant at the last epoch, joined on a plan grid).")


def _maps(field: SeriesField) -> str:
    xyz = field.cloud.xyz
    xy = xyz[:, :2] - xyz[:, :2].min(axis=0)
    keep = thin_xy(xy, xyz[:, 2], 60_000)
    last = np.linalg.norm(field.epoch(field.n)["d"], axis=1)
    vel = np.linalg.norm(field.rate("velocity")["d"], axis=1)
    fig, (ax, bx, cx) = _figure(3, 15.0, 4.8)
    top = {k: float(np.nanpercentile(v, 99)) if np.isfinite(v).any() else 1.0
           for k, v in (("last", last), ("vel", vel))}
    _map(fig, ax, xy[keep], last[keep], f"E0 to E{field.n}: magnitude", "m", cmap="viridis",
         vmin=0, vmax=top["last"], extend="max")
    _map(fig, bx, xy[keep], vel[keep], "Velocity", f"m/{field.unit}", cmap="magma",
         vmin=0, vmax=top["vel"], extend="max")
    closure = np.where(field.traj.dof > 0, field.traj.closure.astype(float), np.nan)
    _map(fig, cx, xy[keep], closure[keep], "Closure (1: direct and chained disagree)",
         "flag", cmap="coolwarm", vmin=0, vmax=1)
    return _figure_html(fig, "Maps in local coordinates (x0, y0: the minimum of E0).")


def _stations(folder: Path) -> str:
    """The comparison's per-epoch medians and its figure."""
    report = json.loads((folder / "compare.json").read_text())
    rows = [[k, v["stations"], v["status"]["ok"], v["nn"]["dev_vec"]["median"],
             v["mean"]["dev_vec"]["median"], v["agree95"]["agree"], v["agree95"]["tested"]]
            for k, v in report.get("by_epoch", {}).items()]
    text = _table(rows, ["epoch", "stations", "ok", "median |e - d| nearest (m)",
                         "median |e - d| mean (m)", "agree at 95 %", "tested"])
    png = folder / "stations.png"
    if png.is_file():
        text += _image_html(png.read_bytes(),
                            "Stations: measured and estimated cumulative magnitude.")
    return f"<p>Stations: {html.escape(str(report.get('stations')))}</p>" + text


def write_series_report(path: str | os.PathLike, field: SeriesField, info: dict,
                        compare: Path | None = None) -> Path:
    """Write the series' HTML report to ``path`` (atomically); ``compare``: the folder of
    a comparison with dated stations (its figure and median deviations per epoch)."""
    e = html.escape
    counts = info["counts"]
    epoch_rows = [[ep["index"], Path(ep["file"]).name, ep["datetime"],
                   *(counts["epochs"].get(f"E{ep['index']}", {}).get(k) for k in
                     ("vectors", "normal_distances", "significant"))]
                  for ep in info["epochs"]]
    pair_rows = [[p["name"], p["status"], p.get("mode"), p.get("total_s")]
                 for p in info["pairs"]]
    c = counts["closure"]
    closure = [["points tested", c["tested"]], ["failed at 95 %", c["failed"]],
               ["passed (share)", c["passed_share"]],
               ["shared-epoch share ρ (estimated)", info["shared_share"]],
               ["variance factor s² of the pairs (from the closures)",
                info["closure_variance_factor"]],
               ["variance factor s² applied (at least 1)", info["variance_factor"]],
               ["velocity vectors", counts["velocity"]["vectors"]],
               ["significant velocities", counts["velocity"]["significant"]]]
    sig = field.epoch(field.n)["sig"] > 0
    vectors = np.isfinite(field.epoch(field.n)["d"]).all(1)
    label, names = regions(field.cloud.xyz[:, :2], sig, vectors)
    sections = [
        ("Epochs", _table(epoch_rows, ["epoch", "file", "date-time (UTC)", "vectors",
                                       "normal distances", "significant"])),
        ("Pairs", _table(pair_rows, ["pair", "status", "mode", "seconds"])),
        ("Closure and rates", _table(closure)),
        ("Time series", _time_plot(field, label, names)),
        ("Maps", _maps(field)),
    ]
    if compare is not None:
        sections.append(("Stations", _stations(compare)))
    sections.append(("Configuration", f"<pre>{e(json.dumps(info['config'], indent=2))}</pre>"))
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    body = "".join(f"<h2>{e(h)}</h2>{s}" for h, s in sections)
    title = f"dvf-geo series report: {len(info['epochs'])} epochs"
    text = (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{e(title)}'
            f"</title><style>{_CSS}</style></head><body><h1>{e(title)}</h1><p>Velocities in "
            f"m/{e(field.unit)}; report made {e(when)}.</p>{body}</body></html>\n")
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path
