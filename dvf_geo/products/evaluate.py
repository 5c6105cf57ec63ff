"""Scoring a displacement field against a simulated scene's ground truth.

Metrics (overall and per region, outliers excluded):

* ``coverage``: the contracts.md spatial coverage (voxels of side one mean scan
  resolution holding a valid estimate, over voxels holding source points);
* ``point_coverage``: share of source points with an estimate;
* ``epe_median``, ``epe_p90``: end-point error |estimate - truth| (m) of the estimates;
* ``accurate_coverage``: share of source points whose estimate lies within one mean
  scan resolution of the truth (points without an estimate count as not accurate).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from ..resolution import mean_resolution, spatial_coverage
from .laz import read_dvf

OUTLIER = 255
_COLUMNS = ("n_points", "coverage", "point_coverage", "accurate_coverage", "epe_median",
            "epe_p90")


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


def _scores(xyz: np.ndarray, est: np.ndarray, truth: np.ndarray, res: float,
            origin: np.ndarray) -> dict:
    n = len(xyz)
    if n == 0:
        return {"n_points": 0, **{k: None for k in _COLUMNS[1:]}}
    valid = np.isfinite(est).all(axis=1)
    err = np.linalg.norm(est[valid] - truth[valid], axis=1)
    return {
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
    est[idx >= 0] = est_raw[idx[idx >= 0]]
    keep = region != OUTLIER
    xyz, est, tdisp, region = tcloud.xyz[keep], est[keep], tdisp[keep], region[keep]
    res = mean_resolution(xyz)
    origin = xyz.min(axis=0)
    report = {"dvf": str(dvf), "truth": str(truth_dir), "resolution": res,
              "matched_points": int(np.sum(idx[keep] >= 0)),
              "dvf_points": int(len(cloud)), "source_points": int(keep.sum()),
              "overall": _scores(xyz, est, tdisp, res, origin), "regions": {}}
    for code in sorted(set(np.unique(region)) | {c for c in names if c != OUTLIER}):
        sel = region == code
        if sel.any():
            report["regions"][names.get(int(code), str(code))] = _scores(
                xyz[sel], est[sel], tdisp[sel], res, origin)
    return report


def format_table(report: dict) -> str:
    """Render a report of :func:`evaluate` as a fixed-width text table."""
    head = f"{'region':<15}" + "".join(f"{c:>18}" for c in _COLUMNS)
    rows = [f"dvf: {report['dvf']}  (mean scan resolution {report['resolution']:.4f} m, "
            f"{report['matched_points']}/{report['source_points']} source points matched)",
            head, "-" * len(head)]
    for name, s in [("overall", report["overall"]), *report["regions"].items()]:
        cells = []
        for c in _COLUMNS:
            v = s[c]
            cells.append(f"{'-':>18}" if v is None else f"{v:>18d}" if c == "n_points"
                         else f"{v:>18.4f}")
        rows.append(f"{name:<15}" + "".join(cells))
    return "\n".join(rows)
