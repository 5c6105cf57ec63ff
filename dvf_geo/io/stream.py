"""One epoch on disk, read by bounds: the header, point counts per cell, tile reads.

:class:`EpochFile` never holds the whole epoch: LAS/LAZ files are streamed in chunks
(selective decompression of the coordinates where only they are needed) and COPC files
answer bounded reads through their octree. PLY files have no index and are read whole
for each request (they are meant for small clouds).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import laspy
import numpy as np
from pyproj import CRS

from ..errors import PointCloudError
from .cloud import PointCloud
from .las import _crs_of, _is_copc, _short, check_header, read_las

_CHUNK = 2_000_000


@dataclass(frozen=True)
class EpochFile:
    """An epoch's file and what its header says.

    Parameters
    ----------
    path
        The file.
    count
        Number of points.
    lo, hi
        (3,) bounds of the points (from the header for LAS/LAZ/COPC).
    crs
        The CRS, or None.
    copc
        Whether the file is COPC (bounded reads through the octree).
    """

    path: Path
    count: int
    lo: np.ndarray
    hi: np.ndarray
    crs: CRS | None
    copc: bool

    @classmethod
    def open(cls, path: str | os.PathLike) -> "EpochFile":
        """Read the header of ``path`` (LAS, LAZ, COPC or PLY).

        Raises
        ------
        PointCloudError
            The file is missing, empty, corrupt or of an unknown kind.
        """
        from . import _kind, read_points

        path = Path(path)
        kind = _kind(path)
        if not path.is_file():
            raise PointCloudError("file not found" if not path.exists()
                                  else "is a directory, not a point cloud file", path)
        if path.stat().st_size == 0:
            raise PointCloudError("empty file (0 bytes)", path)
        if kind == "ply":
            cloud = read_points(path)
            lo, hi = cloud.bounds()
            return cls(path, len(cloud), lo, hi, cloud.crs, False)
        check_header(path)
        try:
            with laspy.open(path) as reader:
                h = reader.header
                crs = _crs_of(h, path)
                n, copc = int(h.point_count), _is_copc(h)
                if copc:         # the octree's hierarchy must be readable
                    with laspy.CopcReader.open(str(path)) as tree:
                        tree.root_page
                elif n:          # probe both ends: truncated or corrupt files fail here
                    got = len(reader.read_points(1))
                    reader.seek(n - 1)
                    got += len(reader.read_points(1))
                    if got < min(n, 2):
                        raise PointCloudError(f"truncated: the header announces {n} points",
                                              path)
                return cls(path, n, np.asarray(h.mins, np.float64),
                           np.asarray(h.maxs, np.float64), crs, copc)
        except PointCloudError:
            raise
        except Exception as exc:  # laspy raises many unrelated types for corrupt files
            raise PointCloudError(f"not a readable LAS/LAZ file ({_short(exc)})", path) from None

    def read(self, bounds: tuple[np.ndarray, np.ndarray] | None = None) -> PointCloud:
        """The points inside ``bounds`` ((min, max) corners, 2-D or 3-D), in a fixed order."""
        from . import read_points

        if self.path.suffix.lower() == ".ply":
            return read_points(self.path, bounds)
        return read_las(self.path, bounds)

    def xyz_chunks(self):
        """Coordinates in chunks, decompressing only the coordinate fields where possible."""
        if self.path.suffix.lower() == ".ply":
            yield self.read().xyz
            return
        sel = laspy.DecompressionSelection.XY_RETURNS_CHANNEL | laspy.DecompressionSelection.Z
        try:
            with laspy.open(self.path, decompression_selection=sel) as reader:
                for chunk in reader.chunk_iterator(_CHUNK):
                    yield np.column_stack([np.asarray(chunk.x, np.float64),
                                           np.asarray(chunk.y, np.float64),
                                           np.asarray(chunk.z, np.float64)])
        except Exception as exc:  # a corrupt chunk
            raise PointCloudError(f"not a readable LAS/LAZ file ({_short(exc)})",
                                  self.path) from None

    def count_grid(self, grid) -> np.ndarray:
        """Points per cell of ``grid`` (a :class:`dvf_geo.workflow.tiling.CountGrid`), in one
        streaming pass."""
        return sum((grid.count(xyz) for xyz in self.xyz_chunks()),
                   np.zeros(grid.shape, np.int64))

    def sample(self, n: int) -> np.ndarray:
        """About ``n`` coordinates spread over the whole epoch (every k-th point)."""
        step = max(1, self.count // max(n, 1))
        out, seen = [], 0
        for xyz in self.xyz_chunks():
            first = (-seen) % step
            out.append(xyz[first::step])
            seen += len(xyz)
        return np.vstack(out) if out else np.zeros((0, 3))

    def finite(self) -> bool:
        """Whether all coordinates are finite (always so for LAS integers)."""
        if self.path.suffix.lower() != ".ply":
            return True
        return bool(np.isfinite(self.read().xyz).all())

