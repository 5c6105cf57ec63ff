"""``dvfgeo report``: one self-contained HTML page (and its PNG figures) for a run folder.

The page embeds its figures as base64 data URIs and its CSS inline, so it can be mailed or
archived alone; the same figures are written as PNG files in ``RUN_DIR/report/``. Plots use
local coordinates (the minimum x/y of the source points subtracted, in float64), so
georeferenced coordinates such as LV95 (E 2.6e6) keep their millimetres; the origin and CRS are
printed in the captions.
"""

from __future__ import annotations

import base64
import html
import json
import os
import shutil
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError, OutputExistsError
from ..progress import silent

#: Most points drawn in one map (more are thinned on a horizontal grid).
MAX_PLOT_POINTS = 200_000
FIGURES = ("magnitude", "azimuth", "elevation", "histograms", "levels", "trust")
_LEVEL_COLOURS = ("#c8c8c8", "#1b9e77", "#d95f02", "#7570b3")
_KEY_CONFIG = {"dvf": ("levels", "seed", "tiling.max_points_per_tile", "tiling.margin",
                       "sampling.voxel_factor", "descriptor.name", "coarse.pooling",
                       "refinement.enabled", "fine.icp", "images.matcher"),
               "m3c2": ("m3c2.normal_radius", "m3c2.cyl_radius", "m3c2.cyl_halflen",
                        "m3c2.reg_error"),
               "piecewise-icp": tuple(f"piecewise_icp.{k}" for k in (
                   "tile_size", "iterations", "max_distance", "inlier_distance", "min_fitness"))}
_CSS = """body{font-family:sans-serif;margin:2em auto;max-width:1100px;color:#222}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:.2em .6em}
th{background:#f0f0f0;text-align:left}td.n{text-align:right;font-family:monospace}
figure{margin:1em 0}img{max-width:100%}figcaption{color:#555;font-size:.9em}
pre{background:#f7f7f7;padding:.8em;overflow:auto;font-size:.85em}.note{color:#a33}"""


def _read_json(path: Path, what: str) -> dict:
    if not path.is_file():
        raise InputError(f"no {what} here (missing {path.name})", path.parent)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read {path.name} ({exc})", path) from None
    if not isinstance(data, dict):
        raise InputError(f"{path.name} is not a JSON object", path)
    return data


def thin_xy(xy: np.ndarray, z: np.ndarray, max_points: int = MAX_PLOT_POINTS) -> np.ndarray:
    """Indices of a deterministic plan-view subsample of at most ``max_points`` points: the
    highest point of each cell of a square grid, the cell grown until few enough remain."""
    n = len(xy)
    if n <= max_points:
        return np.arange(n)
    span = np.ptp(xy, axis=0)
    cell = max(float(np.sqrt(max(span[0] * span[1], 1e-12) / max_points)), 1e-9)
    order = np.argsort(-z, kind="stable")                 # the highest point comes first
    while True:
        ij = np.floor((xy[order] - xy.min(axis=0)) / cell).astype(np.int64)
        _, first = np.unique(ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1], return_index=True)
        if len(first) <= max_points:
            return np.sort(order[first])
        cell *= 1.25


def angles(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (degrees clockwise from grid north, 0-360; NaN where the horizontal part is 0)
    and elevation angle (degrees, positive up) of (N, 3) vectors."""
    h = np.hypot(d[:, 0], d[:, 1])
    az = np.where(h > 0, np.degrees(np.arctan2(d[:, 0], d[:, 1])) % 360.0, np.nan)
    return az, np.degrees(np.arctan2(d[:, 2], h))


def _figure(ncols: int = 1, width: float = 7.5, height: float = 5.5):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)                                  # headless: no pyplot, no GUI
    return fig, [fig.add_subplot(1, ncols, k + 1) for k in range(ncols)]


def _map(fig, ax, xy, values, title, label, extend="neither", **kw):
    ax.scatter(xy[:, 0], xy[:, 1], s=kw.pop("s", 1.0), c="#dddddd", linewidths=0)
    ok = np.isfinite(values)
    sc = ax.scatter(xy[ok, 0], xy[ok, 1], c=values[ok], s=1.0, linewidths=0, **kw)
    ax.set(title=title, xlabel="x - x0 (m)", ylabel="y - y0 (m)", aspect="equal")
    fig.colorbar(sc, ax=ax, label=label, shrink=0.85, extend=extend)


def _hist(ax, v, title, unit="m", bins=80):
    v = v[np.isfinite(v)]
    if len(v):
        lo, hi = np.percentile(v, [0.5, 99.5])
        hi = hi if hi > lo else lo + 1e-6
        ax.hist(np.clip(v, lo, hi), bins=bins, range=(lo, hi), color="#4477aa")
        title += f"\nmedian {np.median(v):.3f} {unit}, n = {len(v)}"
    ax.set(title=title, xlabel=unit, ylabel="points")


def _trust(fig, axes, xy, trust: dict[str, np.ndarray]) -> None:
    """Significance of the vectors, and the normal distance where it exceeds its LoD95."""
    sig, nd, lod = (trust[k] for k in ("DVFSignificant", "DVFNormalDistance", "DVFNormalLoD95"))
    rank = trust["DVFRank"]
    ax, bx = axes
    for sel, colour, label in ((rank == 0, "#dddddd", "no vector"),
                               ((rank > 0) & (sig == 0), "#88aadd", "not significant"),
                               ((rank > 0) & (sig > 0), "#cc3311", "significant at 95 %")):
        ax.scatter(xy[sel, 0], xy[sel, 1], c=colour, s=1.0, linewidths=0,
                   label=f"{label} ({int(sel.sum())})")
    ax.set(title="Significance of the vectors", xlabel="x - x0 (m)", ylabel="y - y0 (m)",
           aspect="equal")
    ax.legend(loc="upper right", fontsize=7, markerscale=6)
    detected = np.where(np.abs(nd) > lod, nd, np.nan)
    top = float(np.nanpercentile(np.abs(detected), 90)) if np.isfinite(detected).any() else 1.0
    _map(fig, bx, xy, detected, "Normal distance beyond its LoD95", "normal distance (m)",
         extend="both", cmap="RdBu_r", vmin=-max(top, 1e-6), vmax=max(top, 1e-6))


def _plots(folder: Path, xy, d, level, image, stations, trust=None) -> dict[str, Path]:
    from matplotlib.colors import BoundaryNorm, ListedColormap

    paths = {}
    mag = np.linalg.norm(d, axis=1)
    az, el = angles(d)

    def save(name, fig):
        paths[name] = folder / f"{name}.png"
        fig.savefig(paths[name], format="png")

    fig, (ax,) = _figure()
    top = float(np.nanpercentile(mag, 99)) if np.isfinite(mag).any() else 1.0
    _map(fig, ax, xy, mag, "Displacement magnitude (plan view)", "magnitude (m)",
         extend="max", cmap="viridis", vmin=0.0, vmax=max(top, 1e-6))
    save("magnitude", fig)
    for name, v, title, kw in (
            ("azimuth", az, "Azimuth (from grid north)", dict(cmap="twilight", vmin=0, vmax=360)),
            ("elevation", el, "Elevation angle", dict(cmap="coolwarm", vmin=-90, vmax=90))):
        fig, (ax, bx) = _figure(2, width=12, height=5)
        _map(fig, ax, xy, v, title, "degrees", **kw)
        _hist(bx, v, title, unit="degrees", bins=72)
        save(name, fig)
    fig, axes = _figure(4, width=14, height=3.8)
    for ax, v, title in zip(axes, (d[:, 0], d[:, 1], d[:, 2], mag), ("dx", "dy", "dz", "|d|")):
        _hist(ax, v, title)
    save("histograms", fig)
    fig, axes = _figure(2 if image is not None else 1, width=12 if image is not None else 7.5)
    norm = BoundaryNorm([-0.5, 0.5, 1.5, 2.5, 3.5], 4)
    sc = axes[0].scatter(xy[:, 0], xy[:, 1], c=level, cmap=ListedColormap(_LEVEL_COLOURS),
                         norm=norm, s=1.0, linewidths=0)
    axes[0].set(title="DVF level (0: no estimate)", xlabel="x - x0 (m)", ylabel="y - y0 (m)",
                aspect="equal")
    fig.colorbar(sc, ax=axes[0], ticks=[0, 1, 2, 3], label="level", shrink=0.85)
    if image is not None:
        on = image > 0
        axes[1].scatter(xy[~on, 0], xy[~on, 1], c="#dddddd", s=1.0, linewidths=0)
        axes[1].scatter(xy[on, 0], xy[on, 1], c="#cc3311", s=1.5, linewidths=0)
        axes[1].set(title=f"Image-anchored points ({int(on.sum())} shown)",
                    xlabel="x - x0 (m)", ylabel="y - y0 (m)", aspect="equal")
    save("levels", fig)
    fig, axes = _figure(2, width=13, height=5.5)
    _trust(fig, axes, xy, trust)
    save("trust", fig)
    if stations is not None:
        fig, (ax,) = _figure(width=6.5, height=6)
        num = lambda k: np.array([np.nan if r.get(k) is None else r[k] for r in stations],
                                 dtype=np.float64)  # noqa: E731
        meas = num("ds")
        for key, marker, label in (("mean_ds", "o", "mean within radius"),
                                   ("nn_ds", "x", "nearest point")):
            ax.scatter(meas, num(key), marker=marker, label=label)
        for r, x, y in zip(stations, meas, num("mean_ds")):
            if np.isfinite(x) and np.isfinite(y):
                ax.annotate(str(r.get("name")), (x, y), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")
        top = np.nanmax(np.concatenate([meas, num("mean_ds"), num("nn_ds"), [1e-3]]))
        ax.plot([0, top * 1.05], [0, top * 1.05], "k--", lw=0.8, label="1:1")
        ax.set(title="Stations: measured vs estimated magnitude", xlabel="measured |d| (m)",
               ylabel="estimated |d| (m)", aspect="equal")
        ax.legend()
        save("stations", fig)
    return paths


# ---------------------------------------------------------------- HTML


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.4f}" if abs(v) < 1e5 else f"{v:.3f}"
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


def _table(rows, header=None) -> str:
    e = html.escape

    def cell(v, tag="td"):
        cls = ' class="n"' if isinstance(v, (int, float)) and not isinstance(v, bool) else ""
        return f"<{tag}{cls}>{e(_fmt(v))}</{tag}>"

    head = "<tr>" + "".join(cell(h, "th") for h in header) + "</tr>" if header else ""
    body = "".join("<tr>" + "".join(cell(v) for v in r) + "</tr>" for r in rows)
    return f"<table>{head}{body}</table>"


def _get(cfg: dict, dotted: str):
    for part in dotted.split("."):
        if not isinstance(cfg, dict) or part not in cfg:
            return None
        cfg = cfg[part]
    return cfg


def _stations_html(rows: list[dict], compare: dict, note: str) -> str:
    e = html.escape
    cols = ["name", "status", "dx", "dy", "dz", "ds", "nn_ds", "mean_ds", "n_radius",
            "mean_dev_x", "mean_dev_y", "mean_dev_z", "mean_dev_s", "nn_dev_s"]
    parts = [f'<p class="note">{e(note)}</p>' if note else "",
             f"<p>Stations: {e(str(compare.get('stations')))}; radius "
             f"{e(_fmt(compare.get('radius_m')))} m. dev_* = absolute deviations (m), dev_s = "
             "|S(estimate) − |measured||.</p>",
             _table([[r.get(c) for c in cols] for r in rows], cols)]
    summary = compare.get("summary", {})
    if isinstance(summary.get("mean"), dict):
        devs = ("dev_x", "dev_y", "dev_z", "dev_s", "dev_vec")
        parts.append(_table([[f"{p} {s}", *(summary[p].get(k, {}).get(s) for k in devs)]
                             for p in ("nn", "mean") if isinstance(summary.get(p), dict)
                             for s in ("median", "max")], ["", *devs]))
    return "".join(parts)


def _page(run_dir: Path, info: dict, cloud, origin, figures: dict[str, Path], captions,
          stations: str, truth: str = "") -> str:
    e = html.escape
    cfg = info.get("config") if isinstance(info.get("config"), dict) else {}
    method = str(info.get("method"))
    counts = info.get("counts") or {}
    timings = info.get("timings_s") or {}
    params = [["method", method], ["mode", info.get("mode")],
              ["max displacement (m)", cfg.get("max_displacement")],
              *([k, v] for k, v in (info.get("inputs") or {}).items()),
              *([k, _get(cfg, k)] for k in _KEY_CONFIG.get(method, ())
                if _get(cfg, k) is not None)]
    per_level = counts.get("per_level") or {}
    count_rows = [[k.replace("_", " "), counts.get(k)] for k in
                  ("source_points", "target_points", "estimated_points")]
    count_rows += [[f"level {k}", v] for k, v in per_level.items()]
    cov = info.get("coverage")
    stats = [["spatial coverage", f"{100 * cov:.2f} %" if isinstance(cov, (int, float))
              else None], ["mean resolution (m)", info.get("mean_resolution_m")],
             ["CRS", cloud.crs.to_string() if cloud.crs is not None else "none"],
             ["plot origin x0, y0", f"{origin[0]:.3f}, {origin[1]:.3f}"]]
    time_rows = [[k, v] for k, v in timings.items() if k != "total"]
    time_rows.append(["total", timings.get("total", sum(v for _, v in time_rows))])
    tiles = info.get("tiles") or []
    tile_counts = Counter(str(t.get("status")) for t in tiles if isinstance(t, dict))
    images = info.get("images") or {}
    img_rows = [[k, v.get("folder"), v.get("images"), v.get("cameras"),
                 len(v.get("images_seeing_no_point") or [])]
                for k, v in images.items() if isinstance(v, dict)]
    sections = [("Parameters", _table(params) + "<details><summary>Configuration (JSON)"
                 f"</summary><pre>{e(json.dumps(cfg, indent=2))}</pre></details>"),
                ("Counts", _table(count_rows)), ("Coverage and resolution", _table(stats)),
                ("Time per stage (s)", _table(time_rows, ["stage", "seconds"]))]
    if images:
        text = _table(img_rows, ["epoch", "folder", "images", "cameras", "seeing no point"])
        if images.get("fallback"):
            text += f'<p class="note">{e("fallback: " + str(images["fallback"]))}</p>'
        sections.append(("Images", text))
    sections.append(("Tiles", f"<p>{len(tiles)} tile(s)</p>" + _table(sorted(
        tile_counts.items()), ["status", "tiles"]) if tiles else "<p>not tiled (baseline or "
        "no tile records)</p>"))
    def figure(name: str) -> str:
        data = base64.b64encode(figures[name].read_bytes()).decode("ascii")
        return (f"<figure><img alt=\"{e(name)}\" src=\"data:image/png;base64,{data}\">"
                f"<figcaption>{e(captions[name])}</figcaption></figure>")

    sections.append(("Figures", "".join(figure(name) for name in figures
                                        if name not in ("stations", "calibration"))))
    if stations:
        sections.append(("Stations", figure("stations") + stations))
    if truth:
        sections.append(("Accuracy against the truth", truth + (
            figure("calibration") if "calibration" in figures else "")))
    sections.append(("Versions", _table(sorted((info.get("versions") or {}).items()),
                                        ["package", "version"])))
    title = f"dvf-geo report: {run_dir.name} ({method})"
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    body = "".join(f"<h2>{e(h)}</h2>{content}" for h, content in sections)
    return (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{e(title)}"
            f"</title><style>{_CSS}</style></head><body><h1>{e(title)}</h1><p>Run folder "
            f"{e(str(run_dir))}; dvf-geo {e(str(info.get('dvf_geo')))}; report made {e(when)}."
            f"</p>{body}</body></html>\n")


def _trust_dims(cloud, keep: np.ndarray) -> dict[str, np.ndarray]:
    """The significance and normal distance dimensions at ``keep`` (none: no vector)."""
    n = len(keep)
    empty = {"DVFRank": np.zeros(n), "DVFSignificant": np.zeros(n),
             "DVFNormalDistance": np.full(n, np.nan), "DVFNormalLoD95": np.full(n, np.nan)}
    return {k: np.asarray(cloud.dims[k], np.float64)[keep] if k in cloud.dims else v
            for k, v in empty.items()}


def _truth_section(scores: dict) -> str:
    """The evaluation against a simulated scene's truth: overall and per-region scores."""
    cols = ["n_points", "accurate_coverage", "calibration", "confidently_wrong",
            "false_alarms", "detection", "normal_accurate", "normal_calibration"]
    rows = [["overall", *(scores["overall"].get(c) for c in cols)]]
    rows += [[name, *(r.get(c) for c in cols)] for name, r in scores["regions"].items()]
    return (f"<p>Scored against the scene's truth (resolution "
            f"{html.escape(_fmt(scores.get('resolution')))} m; definitions as in "
            "<code>dvfgeo evaluate</code>).</p>" + _table(rows, ["region", *cols]))


def write_report(run_dir: str | os.PathLike, compare_dir: str | os.PathLike | None = None,
                 out: str | os.PathLike | None = None, overwrite: bool = False,
                 progress: Callable[[str, float], None] = silent,
                 truth_dir: str | os.PathLike | None = None) -> Path:
    """Write a self-contained HTML report of a ``dvfgeo run`` folder, and its PNG figures.

    Parameters
    ----------
    run_dir
        Folder with ``displacements.laz`` and ``run.json``.
    compare_dir
        Folder with the ``compare.json`` of ``dvfgeo compare`` (adds the station figure/table).
    out
        The HTML file (default ``RUN_DIR/report.html``); the figures go to the folder of the
        same name without suffix (``RUN_DIR/report/``).
    overwrite
        Replace an existing report and figure folder.
    progress
        Callback ``progress(stage, fraction)``.
    truth_dir
        A ``dvfgeo simulate`` folder: adds the scores against its truth and the calibration
        plot (the true errors inside each nominal region, against the 1:1 line).

    Returns
    -------
    Path
        The HTML file.

    Raises
    ------
    InputError
        A missing or unreadable ``displacements.laz``, ``run.json`` or ``compare.json``.
    OutputExistsError
        The report exists and ``overwrite`` is false.
    """
    from .evaluate import evaluate, plot_calibration
    from .laz import read_dvf

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError("run folder not found" if not run_dir.exists() else "not a folder",
                         run_dir)
    out = Path(out) if out is not None else run_dir / "report.html"
    folder = out.with_suffix("") if out.suffix else out.with_name(out.name + "_figures")
    existing = [p.name for p in (out, folder) if p.exists()]
    if existing and not overwrite:
        raise OutputExistsError(f"report exists ({', '.join(existing)}; use --overwrite to "
                                "replace it)", out.parent)
    laz = run_dir / "displacements.laz"
    if not laz.is_file():
        raise InputError("no displacement field here (missing displacements.laz)", run_dir)
    info = _read_json(run_dir / "run.json", "run record")
    compare, rows, note = None, None, ""
    if compare_dir is not None:
        compare = _read_json(Path(compare_dir) / "compare.json", "comparison")
        rows = [r for r in compare.get("rows") or [] if isinstance(r, dict)]
        if not rows:
            raise InputError("compare.json has no station rows", Path(compare_dir))
        names = {run_dir.resolve().name, str(run_dir.resolve())}
        mine = [r for r in rows if r.get("run") in names]
        if mine:
            rows = mine
        elif len({r.get("run") for r in rows}) == 1:
            note = (f"compare.json was made for run {rows[0].get('run')!r}, not "
                    f"{run_dir.name!r}; its rows are shown.")
        else:
            raise InputError(f"compare.json has no rows for run {run_dir.name!r} (runs: "
                             f"{', '.join(sorted(map(str, {r.get('run') for r in rows})))})",
                             Path(compare_dir))
    scores = None
    if truth_dir is not None:
        progress("evaluate", 0.0)
        scores = evaluate(laz, truth_dir)
    progress("read", 0.05)
    cloud, d, level = read_dvf(laz)
    xyz = np.asarray(cloud.xyz, dtype=np.float64)
    origin = xyz[:, :2].min(axis=0) if len(xyz) else np.zeros(2)
    xy = xyz[:, :2] - origin
    keep = thin_xy(xy, xyz[:, 2])
    image = cloud.dims.get("DVFImage")
    crs = cloud.crs.to_string() if cloud.crs is not None else "no CRS"
    where = (f"Plan view, {len(keep)} of {len(xyz)} points (highest per grid cell); axes in "
             f"metres from the origin x0 = {origin[0]:.3f}, y0 = {origin[1]:.3f} ({crs}); "
             "grey: no estimate.")
    captions = {"magnitude": f"Displacement magnitude (m; colours end at the 99th percentile). "
                             f"{where}",
                "azimuth": f"Azimuth of the horizontal component, degrees clockwise from grid "
                           f"north (cyclic colours), and its histogram. {where}",
                "elevation": f"Elevation angle of the vectors, degrees (positive up), and its "
                             f"histogram. {where}",
                "histograms": "Histograms of dx, dy, dz and the magnitude (m) over all "
                              "estimated points (0.5-99.5 % range; the tails are clipped).",
                "levels": f"DVF level (0 none, 1-3 partition level)"
                          f"{' and image-anchored points' if image is not None else ''}. {where}",
                "trust": f"Left: vectors significant at 95 % (dᵀΣ⁺d > χ²_r over their "
                         f"determined directions). Right: the displacement along the surface "
                         f"normal (m, positive along the upward normal) where it exceeds its "
                         f"LoD95 (colours end at the 90th percentile); grey: within it or none. "
                         f"{where}",
                "stations": "Measured vs estimated displacement magnitude per station, with "
                            "the 1:1 line.",
                "calibration": "Calibration against the truth: the share of true errors "
                               "inside each vector's (or normal distance's) region of the "
                               "nominal probability; a calibrated field follows the 1:1 line, "
                               "above it is conservative, below it overconfident."}
    tmp = out.with_name(f".{folder.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        progress("figures", 0.2)
        figures = _plots(tmp, xy[keep], d[keep], level[keep],
                         None if image is None else np.asarray(image)[keep], rows,
                         _trust_dims(cloud, keep))
        if scores is not None and "calibration_curve" in scores:
            figures["calibration"] = plot_calibration(scores, tmp / "calibration.png")
        progress("html", 0.9)
        page = _page(run_dir, info, cloud, origin, figures, captions,
                     _stations_html(rows, compare, note) if rows else "",
                     _truth_section(scores) if scores is not None else "")
        with atomic_path(out) as tmp_html:
            tmp_html.write_text(page, encoding="utf-8")
            if folder.exists():
                shutil.rmtree(folder) if folder.is_dir() else folder.unlink()
            os.replace(tmp, folder)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    progress("done", 1.0)
    return out
