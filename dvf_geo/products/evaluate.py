"""Scoring a displacement field against a simulated scene's ground truth.

Metrics (overall and per region; outliers and vegetation clutter, which have no truth, left
out):

* ``coverage``: the contracts.md spatial coverage (voxels of side one mean scan
  resolution holding a valid estimate, over voxels holding source points);
* ``point_coverage``: share of source points with an estimate;
* ``epe_median``, ``epe_p90``: end-point error |estimate - truth| (m) of the estimates;
* ``accurate_coverage``: share of source points whose estimate lies within one mean
  scan resolution of the truth (points without an estimate count as not accurate).

With the uncertainty dimensions of contracts.md (the definitions there):

* ``calibration``: share of the vectors whose true error lies in their 95 % region;
* ``confidently_wrong``: share of all source points with a wrong vector outside it;
* ``false_alarms``: share of the vectors of points that did not move that are flagged
  significant; ``detection``: share of the rank-3 vectors of points that moved at least
  5 resolutions that are flagged;
* ``check_caught``, ``check_marked_right`` (with ``--check backward``): share of the wrong
  vectors that the round trip flags (DVFConsistent 0), and of the right ones;
* ``normal_coverage``: share of points with a normal distance; ``normal_accurate``: share of
  points whose normal distance lies within one resolution of the truth's normal component;
  ``normal_calibration``: share of normal distances whose error is within their LoD95.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..atomic import atomic_path
from ..dimensions import COVARIANCE_NAMES, full_covariance, mahalanobis, within_95
from ..errors import InputError
from ..resolution import mean_resolution, spatial_coverage
from .laz import read_dvf

OUTLIER = 255
#: The simulator's vegetation that is not the same surface in both epochs.
CLUTTER = 254
#: Region codes left out of every score.
UNSCORED = (CLUTTER, OUTLIER)
_COLUMNS = ("n_points", "coverage", "point_coverage", "accurate_coverage", "epe_median",
            "epe_p90")
_TRUST = ("calibration", "confidently_wrong", "false_alarms", "detection", "normal_coverage",
          "normal_accurate", "normal_calibration")
#: The dimensions the trust scores read.
_TRUST_DIMS = (*COVARIANCE_NAMES, "DVFRank", "DVFSignificant", "DVFNormalX", "DVFNormalY",
               "DVFNormalZ", "DVFNormalDistance", "DVFNormalLoD95")


def _truth(truth_dir: Path):
    path = truth_dir / "truth.laz"
    scene_path = truth_dir / "scene.json"
    if not path.exists() or not scene_path.exists():
        raise InputError("not a simulated scene (needs truth.laz and scene.json)", truth_dir)
    try:
        scene = json.loads(scene_path.read_text())
        names = {int(k): v for k, v in scene["regions"].items()}
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"unreadable scene description ({exc})", scene_path) from None
    cloud, d, _ = read_dvf(path)
    if "Region" not in cloud.dims:
        raise InputError("truth file lacks the Region dimension", path)
    return cloud, d, cloud.dims["Region"].astype(np.int64), names


def match_points(reference: np.ndarray, query: np.ndarray, tolerance: float) -> np.ndarray:
    """Index into ``reference`` of each ``query`` point at most ``tolerance`` away (-1 if none)."""
    origin = reference.min(axis=0) if len(reference) else np.zeros(3)
    tree = cKDTree(reference - origin)
    dist, idx = tree.query(query - origin, k=1, distance_upper_bound=tolerance, workers=-1)
    return np.where(np.isfinite(dist), idx, -1)


def _share(mask: np.ndarray, of: np.ndarray) -> float | None:
    return float(mask[of].mean()) if of.any() else None


def _vectors(est: np.ndarray, u: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The (N, 3, 3) covariances and which points have a vector with one (rank > 0)."""
    cov = full_covariance(np.column_stack([u[k] for k in COVARIANCE_NAMES]))
    return cov, np.isfinite(est).all(axis=1) & np.isfinite(cov).all(axis=(1, 2)) \
        & (u["DVFRank"] > 0)


def _normal_errors(truth: np.ndarray, u: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """Which points have a normal distance, its absolute error and its LoD95."""
    n = np.column_stack([u[f"DVFNormal{a}"] for a in "XYZ"]).astype(float)
    nd = u["DVFNormalDistance"].astype(float)
    has = np.isfinite(nd) & np.isfinite(n).all(axis=1)
    return has, np.abs(nd - np.einsum("ij,ij->i", np.nan_to_num(n), truth)), \
        u["DVFNormalLoD95"].astype(float)


def _trust(est: np.ndarray, truth: np.ndarray, res: float, u: dict[str, np.ndarray]) -> dict:
    """The trust scores (see the module's docstring) of one set of points."""
    cov, valid = _vectors(est, u)
    err = est - truth
    wrong = np.linalg.norm(np.where(valid[:, None], err, 0.0), axis=1) > res
    inside = np.zeros(len(est), bool)
    inside[valid] = within_95(err[valid], cov[valid])
    moved = np.linalg.norm(truth, axis=1)
    sig = u["DVFSignificant"] > 0
    has_n, nerr, nlod = _normal_errors(truth, u)
    check = {}
    if "DVFConsistent" in u:           # the backward check: wrong vectors caught, right marked
        flagged = u["DVFConsistent"] == 0
        check = {"check_caught": _share(flagged, valid & wrong),
                 "check_marked_right": _share(flagged, valid & ~wrong)}
    return check | {"calibration": _share(inside, valid),
            "confidently_wrong": float(np.mean(valid & wrong & ~inside)),
            "false_alarms": _share(sig, valid & (moved == 0)),
            "detection": _share(sig, valid & (u["DVFRank"] == 3) & (moved >= 5 * res)),
            "normal_coverage": float(has_n.mean()),
            "normal_accurate": float(np.mean(has_n & (nerr <= res))),
            "normal_calibration": _share(nerr <= nlod, has_n)}


#: Nominal probabilities of the calibration curve.
NOMINAL = (0.5, 0.68, 0.8, 0.9, 0.95, 0.99)


def calibration_curve(est: np.ndarray, truth: np.ndarray, u: dict[str, np.ndarray]) -> dict:
    """Share of the vectors (and normal distances) whose error lies within their region of
    each :data:`NOMINAL` probability: a calibrated field follows the 1:1 line."""
    from scipy.stats import chi2, norm

    cov, valid = _vectors(est, u)
    m2, r = mahalanobis(est[valid] - truth[valid], cov[valid]) if valid.any() \
        else (np.zeros(0), np.zeros(0, int))
    has, nerr, nlod = _normal_errors(truth, u)
    z = nerr[has] / (nlod[has] / 1.96)
    vec = [float(np.mean(m2 <= chi2.ppf(p, np.maximum(r, 1)))) if len(m2) else None
           for p in NOMINAL]
    nrm = [float(np.mean(z <= norm.ppf(0.5 + p / 2))) if len(z) else None for p in NOMINAL]
    return {"nominal": list(NOMINAL), "vectors": vec, "normal": nrm}


def plot_calibration(report: dict, path: str | os.PathLike) -> Path:
    """Draw the report's calibration curve (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    c = report["calibration_curve"]
    fig = Figure(figsize=(5.5, 5), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot([0, 1], [0, 1], "k--", lw=0.8, label="calibrated")
    for key, label in (("vectors", "vectors (eᵀΣ⁺e ≤ χ²_r)"), ("normal", "normal distances")):
        if all(v is not None for v in c[key]):
            ax.plot(c["nominal"], c[key], "o-", label=label)
    ax.set(xlabel="nominal probability", ylabel="share of true errors inside", xlim=(0.4, 1),
           ylim=(0.4, 1), title=f"Calibration: {Path(report['dvf']).name}")
    ax.legend()
    path = Path(path)
    with atomic_path(path, suffix=".tmp.png") as tmp:
        fig.savefig(tmp, format="png")
    return path


def _scores(xyz: np.ndarray, est: np.ndarray, truth: np.ndarray, res: float,
            origin: np.ndarray, unc: dict[str, np.ndarray] | None = None) -> dict:
    n = len(xyz)
    if n == 0:
        return {"n_points": 0, **{k: None for k in _COLUMNS[1:]}}
    valid = np.isfinite(est).all(axis=1)
    err = np.linalg.norm(est[valid] - truth[valid], axis=1)
    trust = _trust(est, truth, res, unc) if unc is not None else {}
    return trust | {
        "n_points": int(n),
        "coverage": spatial_coverage(xyz, valid, res, origin),
        "point_coverage": float(valid.mean()),
        "accurate_coverage": float(np.sum(err <= res) / n),
        "epe_median": float(np.median(err)) if len(err) else None,
        "epe_p90": float(np.percentile(err, 90)) if len(err) else None,
    }


def evaluate(dvf: str | os.PathLike, truth_dir: str | os.PathLike) -> dict:
    """Score a displacement file against a simulated scene.

    Parameters
    ----------
    dvf
        A ``displacements.laz`` (any LAS/LAZ with the contract's dimensions).
    truth_dir
        The folder written by ``dvfgeo simulate``.

    Returns
    -------
    dict
        ``{"resolution": r, "overall": {...}, "regions": {name: {...}}, "matched": ...}``.
    """
    truth_dir = Path(truth_dir)
    tcloud, tdisp, region, names = _truth(truth_dir)
    cloud, est_raw, _ = read_dvf(dvf)
    tol = float(max(np.max(cloud.scale), np.max(tcloud.scale)))
    idx = match_points(cloud.xyz, tcloud.xyz, tol)
    est = np.full_like(tdisp, np.nan)
    hit = idx >= 0
    est[hit] = est_raw[idx[hit]]
    keep = ~np.isin(region, UNSCORED)
    unc = None
    if all(k in cloud.dims for k in _TRUST_DIMS):
        unc = {}
        for k in _TRUST_DIMS:
            a = np.full(len(idx), np.nan if cloud.dims[k].dtype.kind == "f" else 0,
                        cloud.dims[k].dtype)
            a[hit] = cloud.dims[k][idx[hit]]
            unc[k] = a[keep]
        if "DVFConsistent" in cloud.dims:
            a = np.zeros(len(idx), np.uint8)
            a[hit] = cloud.dims["DVFConsistent"][idx[hit]]
            unc["DVFConsistent"] = a[keep]
    xyz, est, tdisp, region = tcloud.xyz[keep], est[keep], tdisp[keep], region[keep]
    res = mean_resolution(xyz)
    origin = xyz.min(axis=0)
    report = {"dvf": str(dvf), "truth": str(truth_dir), "resolution": res,
              "matched_points": int(np.sum(idx[keep] >= 0)),
              "dvf_points": int(len(cloud)), "source_points": int(keep.sum()),
              "overall": _scores(xyz, est, tdisp, res, origin, unc), "regions": {}}
    if unc is not None:
        report["calibration_curve"] = calibration_curve(est, tdisp, unc)
    for code in sorted(set(np.unique(region)) | {c for c in names if c not in UNSCORED}):
        sel = region == code
        if sel.any():
            report["regions"][names.get(int(code), str(code))] = _scores(
                xyz[sel], est[sel], tdisp[sel], res, origin,
                None if unc is None else {k: v[sel] for k, v in unc.items()})
    return report


def _table(report: dict, columns: tuple[str, ...], width: int) -> list[str]:
    head = f"{'region':<15}" + "".join(f"{c:>{width}}" for c in columns)
    rows = [head, "-" * len(head)]
    for name, s in [("overall", report["overall"]), *report["regions"].items()]:
        cells = []
        for c in columns:
            v = s.get(c)
            cells.append(f"{'-':>{width}}" if v is None else f"{v:>{width}d}"
                         if c == "n_points" else f"{v:>{width}.4f}")
        rows.append(f"{name:<15}" + "".join(cells))
    return rows


def format_table(report: dict) -> str:
    """Render a report of :func:`evaluate` as fixed-width text tables (the trust scores
    in a second one, where the field has them)."""
    rows = [f"dvf: {report['dvf']}  (mean scan resolution {report['resolution']:.4f} m, "
            f"{report['matched_points']}/{report['source_points']} source points matched)",
            *_table(report, _COLUMNS, 18)]
    if "calibration" in report["overall"]:
        rows += ["", *_table(report, _TRUST, 19)]
    return "\n".join(rows)
