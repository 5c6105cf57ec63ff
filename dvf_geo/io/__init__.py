"""Point cloud input and output: LAS/LAZ 1.2-1.4, COPC and PLY.

All readers return a :class:`PointCloud` with float64 coordinates.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import PointCloudError
from .cloud import DimensionMeta, PointCloud, default_offset, in_bounds
from .las import read_las, write_las
from .ply import read_ply, write_ply

__all__ = ["DimensionMeta", "PointCloud", "default_offset", "read_points", "write_points",
           "POINT_CLOUD_SUFFIXES"]

#: File name endings understood by :func:`read_points`.
POINT_CLOUD_SUFFIXES = (".las", ".laz", ".copc.laz", ".ply")


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".las", ".laz"):
        return "las"
    if suffix == ".ply":
        return "ply"
    raise PointCloudError(f"unknown point cloud extension {path.suffix or '(none)'!r} "
                          f"(expected one of {', '.join(POINT_CLOUD_SUFFIXES)})", path)


def read_points(path: str | os.PathLike,
                bounds: tuple[np.ndarray, np.ndarray] | None = None) -> PointCloud:
    """Read a point cloud file.

    Parameters
    ----------
    path
        A ``.las``, ``.laz`` (COPC included) or ``.ply`` file.
    bounds
        Optional (min, max) corners (2-D or 3-D): read only the points inside. COPC files
        answer through their octree without reading the rest.

    Returns
    -------
    PointCloud

    Raises
    ------
    PointCloudError
        The file is missing, empty, truncated, corrupt or of an unknown kind.
    """
    path = Path(path)
    kind = _kind(path)
    if not path.exists():
        raise PointCloudError("file not found", path)
    if path.is_dir():
        raise PointCloudError("is a directory, not a point cloud file", path)
    if path.stat().st_size == 0:
        raise PointCloudError("empty file (0 bytes)", path)
    if kind == "las":
        return read_las(path, bounds)
    cloud = read_ply(path)
    if bounds is not None:
        cloud = cloud.subset(in_bounds(cloud.xyz, bounds))
    return cloud


def write_points(path: str | os.PathLike, cloud: PointCloud,
                 extra: dict[str, np.ndarray] | None = None,
                 descriptions: dict[str, str] | None = None) -> Path:
    """Write a point cloud (LAS/LAZ or PLY by extension), atomically.

    See :func:`dvf_geo.io.las.write_las` for what is preserved.
    """
    path = Path(path)
    if _kind(path) == "las":
        return write_las(path, cloud, extra, descriptions)
    return write_ply(path, cloud, extra)
