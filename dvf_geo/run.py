"""``dvfgeo run``: estimate a displacement field and write the run's products."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import __version__
from .baselines import c2c_displacements
from .epochs import load_epochs
from .output import write_dvf
from .progress import silent
from .resolution import mean_resolution, voxel_keys
from .runinfo import Timer, prepare_out_dir, versions, write_json

PRODUCTS = ("displacements.laz", "run.json")
METHODS = ("c2c",)


def spatial_coverage(xyz: np.ndarray, valid: np.ndarray, resolution: float) -> float:
    """contracts.md coverage: voxels with a valid estimate over voxels with source points."""
    keys = voxel_keys(xyz, resolution)
    return float(len(np.unique(keys[valid])) / max(len(np.unique(keys)), 1))


def run(source: str | os.PathLike, target: str | os.PathLike, out: str | os.PathLike,
        method: str = "c2c", max_displacement: float = 10.0, overwrite: bool = False,
        progress=silent) -> dict:
    """Estimate the displacement field from ``source`` to ``target`` into ``out``.

    Parameters
    ----------
    source, target
        The two epochs (LAS/LAZ/COPC/PLY).
    out
        Output folder (``displacements.laz``, ``run.json``).
    method
        One of :data:`METHODS`.
    max_displacement
        Largest displacement to look for (m).
    overwrite
        Replace existing products.
    progress
        Callback ``progress(stage, fraction)``.

    Returns
    -------
    dict
        The content of ``run.json``.
    """
    prepare_out_dir(out, PRODUCTS, overwrite, create=False)
    timer = Timer()
    progress("read", 0.0)
    with timer.stage("read"):
        src, tgt = load_epochs(source, target, max_displacement)
    out = prepare_out_dir(out, PRODUCTS, overwrite)
    progress(method, 0.2)
    with timer.stage(method):
        d = c2c_displacements(src.xyz, tgt.xyz, max_displacement)
    level = np.where(np.isfinite(d).all(axis=1), 1, 0).astype(np.uint8)
    progress("write", 0.8)
    with timer.stage("write"):
        write_dvf(out / "displacements.laz", src, d, level)
    res = mean_resolution(src.xyz)
    valid = level > 0
    info = {
        "dvf_geo": __version__, "method": method,
        "inputs": {"source": str(source), "target": str(target)},
        "parameters": {"max_displacement": max_displacement},
        "versions": versions(), "timings_s": timer.to_dict(),
        "counts": {"source_points": len(src), "target_points": len(tgt),
                   "estimated_points": int(valid.sum())},
        "mean_resolution_m": res,
        "coverage": spatial_coverage(src.xyz, valid, res),
    }
    write_json(Path(out) / "run.json", info)
    progress("done", 1.0)
    return info
