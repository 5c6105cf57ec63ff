"""The displacement field file (``displacements.laz``) of contracts.md."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .io import PointCloud, write_points

#: Dimension names and descriptions fixed by the interface contract.
DVF_DESCRIPTIONS = {
    "DisplacementX": "displacement east/x (m)",
    "DisplacementY": "displacement north/y (m)",
    "DisplacementZ": "displacement up/z (m)",
    "DisplacementMagnitude": "displacement length (m)",
    "DVFLevel": "0 none, 1-3 partition level",
}


def dvf_dimensions(displacement: np.ndarray, level: np.ndarray) -> dict[str, np.ndarray]:
    """Build the contract's extra dimensions from (N, 3) vectors and (N,) levels.

    Points with level 0 get NaN vectors; vectors that are NaN get level 0.
    """
    d = np.array(displacement, dtype=np.float64, copy=True)
    level = np.asarray(level, dtype=np.uint8).copy()
    bad = ~np.isfinite(d).all(axis=1)
    level[bad] = 0
    d[level == 0] = np.nan
    return {"DisplacementX": d[:, 0], "DisplacementY": d[:, 1], "DisplacementZ": d[:, 2],
            "DisplacementMagnitude": np.linalg.norm(d, axis=1), "DVFLevel": level}


def write_dvf(path: str | os.PathLike, cloud: PointCloud, displacement: np.ndarray,
              level: np.ndarray, extra: dict[str, np.ndarray] | None = None,
              descriptions: dict[str, str] | None = None) -> Path:
    """Write the source points with their displacement vectors (atomically).

    Parameters
    ----------
    path
        Output LAZ/LAS file.
    cloud
        The source points; their coordinates, CRS, scale and offset are kept.
    displacement
        (N, 3) vectors in metres, NaN where no estimate.
    level
        (N,) uint8: 0 no estimate, 1-3 the partition level that gave it.
    extra
        More per-point dimensions (patch id, MADD, residuals, ...).
    descriptions
        Their descriptions.
    """
    dims = dvf_dimensions(displacement, level)
    dims.update(extra or {})
    return write_points(path, cloud, dims, {**DVF_DESCRIPTIONS, **(descriptions or {})})


def read_dvf(path: str | os.PathLike) -> tuple[PointCloud, np.ndarray, np.ndarray]:
    """Read a displacement file: (cloud, (N, 3) vectors, (N,) levels).

    Raises
    ------
    PointCloudError
        The file is unreadable or lacks the contract's dimensions.
    """
    from .errors import PointCloudError
    from .io import read_points

    cloud = read_points(path)
    missing = [k for k in ("DisplacementX", "DisplacementY", "DisplacementZ")
               if k not in cloud.dims]
    if missing:
        raise PointCloudError(f"not a displacement file (missing {', '.join(missing)})", path)
    d = np.column_stack([cloud.dims[k].astype(np.float64)
                         for k in ("DisplacementX", "DisplacementY", "DisplacementZ")])
    level = cloud.dims.get("DVFLevel")
    if level is None:
        level = np.where(np.isfinite(d).all(axis=1), 1, 0)
    return cloud, d, np.asarray(level, dtype=np.uint8)
