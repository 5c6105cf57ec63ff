"""The displacement field file (``displacements.laz``) of contracts.md."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..dimensions import DVF_DESCRIPTIONS, dvf_dimensions
from ..errors import PointCloudError
from ..io import PointCloud, read_points, write_points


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
    cloud = read_points(path)
    return (cloud, *dvf_arrays(cloud, path))


def dvf_arrays(cloud: PointCloud, path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """The (N, 3) vectors and (N,) levels of a displacement file's ``cloud``."""
    missing = [k for k in ("DisplacementX", "DisplacementY", "DisplacementZ")
               if k not in cloud.dims]
    if missing:
        raise PointCloudError(f"not a displacement file (missing {', '.join(missing)})", path)
    d = np.column_stack([cloud.dims[k].astype(np.float64)
                         for k in ("DisplacementX", "DisplacementY", "DisplacementZ")])
    level = cloud.dims.get("DVFLevel")
    if level is None:
        level = np.where(np.isfinite(d).all(axis=1), 1, 0)
    return d, np.asarray(level, dtype=np.uint8)
