"""``dvfgeo run``: estimate a displacement field and write the run's products."""

from __future__ import annotations

import os
import shutil

import numpy as np

from . import __version__
from .baselines import c2c_displacements, m3c2_displacements, piecewise_icp_displacements
from .config import RunConfig
from .epochs import load_epochs
from .output import write_dvf
from .pipeline import run_tiles
from .progress import silent
from .resolution import mean_resolution, spatial_coverage
from .runinfo import Timer, prepare_out_dir, versions, write_json

PRODUCTS = ("displacements.laz", "run.json")
METHODS = ("dvf", "c2c", "m3c2", "piecewise-icp")
_EXTRA_DESCRIPTIONS = {"DVFPatch": "patch id at the chosen level", "DVFMADD": "MADD (m)",
                       "DVFResidual": "ICP RMS residual (m)",
                       "DVFInliers": "share of patch fitting target", "DVFTile": "tile index"}


def _baseline(method: str, src: np.ndarray, tgt: np.ndarray, cfg: RunConfig) -> np.ndarray:
    if method == "c2c":
        return c2c_displacements(src, tgt, cfg.max_displacement)
    if method == "m3c2":
        return m3c2_displacements(src, tgt, cfg.m3c2, cfg.max_displacement)[0]
    if method == "piecewise-icp":
        return piecewise_icp_displacements(src, tgt, cfg.piecewise_icp)
    raise ValueError(f"unknown method {method!r}")


def run(source: str | os.PathLike, target: str | os.PathLike, out: str | os.PathLike,
        cfg: RunConfig | None = None, method: str = "dvf", overwrite: bool = False,
        progress=silent, log=print) -> dict:
    """Estimate the displacement field from ``source`` to ``target`` into ``out``.

    Parameters
    ----------
    source, target
        The two epochs (LAS/LAZ/COPC/PLY).
    out
        Output folder (``displacements.laz``, ``run.json``).
    cfg
        Run configuration (defaults: :class:`RunConfig`).
    method
        ``dvf`` (the fusion method's engine) or a baseline in :data:`METHODS`.
    overwrite
        Replace existing products (and drop stored tile results).
    progress
        Callback ``progress(stage, fraction)``.
    log
        Callback for warnings (one line each).

    Returns
    -------
    dict
        The content of ``run.json``.
    """
    cfg = cfg or RunConfig()
    prepare_out_dir(out, PRODUCTS, overwrite, create=False)
    timer = Timer()
    progress("read", 0.0)
    with timer.stage("read"):
        src, tgt = load_epochs(source, target, cfg.max_displacement)
    out = prepare_out_dir(out, PRODUCTS, overwrite)
    work = out / ".tiles"
    if overwrite:
        shutil.rmtree(work, ignore_errors=True)
    tiles: list[dict] = []
    extra: dict[str, np.ndarray] = {}
    mode = cfg.mode or "3d"
    if method == "dvf":
        fields, tiles = run_tiles(src, tgt, cfg, work, timer,
                                  lambda s, f: progress(s, 0.05 + 0.85 * f), log)
        d, level = fields["displacement"], fields["level"]
        extra = {"DVFPatch": fields["patch"].astype(np.int32),
                 "DVFMADD": fields["madd"].astype(np.float32),
                 "DVFResidual": fields["residual"].astype(np.float32),
                 "DVFInliers": fields["inliers"].astype(np.float32),
                 "DVFTile": fields["tile"].astype(np.int32)}
    else:
        progress(method, 0.2)
        with timer.stage(method):
            d = _baseline(method, src.xyz, tgt.xyz, cfg)
        level = np.where(np.isfinite(d).all(axis=1), 1, 0).astype(np.uint8)
    progress("write", 0.92)
    with timer.stage("write"):
        write_dvf(out / "displacements.laz", src, d, level, extra, _EXTRA_DESCRIPTIONS)
    res = mean_resolution(src.xyz, 200_000)
    valid = level > 0
    info = {
        "dvf_geo": __version__, "method": method, "mode": mode if method == "dvf" else None,
        "inputs": {"source": str(source), "target": str(target)},
        "config": cfg.to_dict(), "versions": versions(), "timings_s": timer.to_dict(),
        "counts": {"source_points": len(src), "target_points": len(tgt),
                   "estimated_points": int(valid.sum()),
                   "per_level": {str(k): int((level == k).sum()) for k in (1, 2, 3)}},
        "mean_resolution_m": res,
        "coverage": spatial_coverage(src.xyz, valid, res),
        "tiles": tiles,
    }
    write_json(out / "run.json", info)
    progress("done", 1.0)
    return info
