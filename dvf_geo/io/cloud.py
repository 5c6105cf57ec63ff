"""The in-memory point cloud type shared by every stage."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from pyproj import CRS

#: Default LAS scale for clouds that were not read from a LAS file (0.1 mm).
DEFAULT_SCALE = 1e-4


@dataclass(frozen=True)
class DimensionMeta:
    """What is known of a non-standard (extra-bytes) dimension.

    Parameters
    ----------
    description
        The LAS extra-bytes description (at most 31 characters are stored).
    no_data
        The declared no-data value, if any.
    """

    description: str = ""
    no_data: float | None = None


@dataclass
class PointCloud:
    """A point cloud with float64 coordinates and its file metadata.

    Parameters
    ----------
    xyz
        (N, 3) float64 coordinates in the CRS, never shifted or rounded to float32.
    rgb
        (N, 3) float32 colours normalised to [0, 1], or None.
    intensity
        (N,) uint16 intensity, or None.
    classification
        (N,) uint8 ASPRS classification, or None.
    dims
        Other per-point dimensions by name (LAS standard ones such as ``gps_time``, and
        extra-bytes dimensions), each an array of length N.
    dim_meta
        Metadata of the extra-bytes dimensions among ``dims``.
    crs
        The coordinate reference system, or None when the file names none.
    scale, offset
        The LAS quantisation (3,) of the input; kept so outputs quantise identically.
    rgb_max
        255 or 65535: the full-scale value of the input's colours (restored on write).
    point_format
        LAS point format id of the input (None for other formats).
    path
        The file the cloud was read from.
    """

    xyz: np.ndarray
    rgb: np.ndarray | None = None
    intensity: np.ndarray | None = None
    classification: np.ndarray | None = None
    dims: dict[str, np.ndarray] = field(default_factory=dict)
    dim_meta: dict[str, DimensionMeta] = field(default_factory=dict)
    crs: CRS | None = None
    scale: np.ndarray | None = None
    offset: np.ndarray | None = None
    rgb_max: int = 65535
    point_format: int | None = None
    path: Path | None = None

    def __post_init__(self) -> None:
        self.xyz = np.ascontiguousarray(self.xyz, dtype=np.float64).reshape(-1, 3)
        n = len(self.xyz)
        for name, arr in self._per_point().items():
            if len(arr) != n:
                raise ValueError(f"dimension {name!r} has {len(arr)} values for {n} points")
        if self.scale is None:
            self.scale = np.full(3, DEFAULT_SCALE)
        if self.offset is None:
            self.offset = default_offset(self.xyz)
        self.scale = np.asarray(self.scale, dtype=np.float64)
        self.offset = np.asarray(self.offset, dtype=np.float64)

    def __len__(self) -> int:
        return len(self.xyz)

    def _per_point(self) -> dict[str, np.ndarray]:
        out = {k: v for k, v in (("rgb", self.rgb), ("intensity", self.intensity),
                                 ("classification", self.classification)) if v is not None}
        out.update(self.dims)
        return out

    def subset(self, index: np.ndarray) -> "PointCloud":
        """Return the points selected by a boolean mask or an index array."""
        sel = lambda a: None if a is None else a[index]  # noqa: E731
        return replace(self, xyz=self.xyz[index], rgb=sel(self.rgb),
                       intensity=sel(self.intensity), classification=sel(self.classification),
                       dims={k: v[index] for k, v in self.dims.items()},
                       dim_meta=dict(self.dim_meta))

    @property
    def grey(self) -> np.ndarray | None:
        """Luma (ITU-R BT.601) of the colours in [0, 1], or None without colours."""
        if self.rgb is None:
            return None
        return self.rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the (min, max) corners of the axis-aligned bounding box."""
        if len(self) == 0:
            return np.full(3, np.nan), np.full(3, np.nan)
        return self.xyz.min(axis=0), self.xyz.max(axis=0)


def in_bounds(xyz: np.ndarray, bounds: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Points inside the (min, max) corners; 2-D corners test x and y only."""
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
    k = len(lo)
    return np.all((xyz[:, :k] >= lo) & (xyz[:, :k] <= hi), axis=1)


def default_offset(xyz: np.ndarray) -> np.ndarray:
    """Return a LAS offset for coordinates: their minimum rounded down to 1 km."""
    if len(xyz) == 0 or not np.isfinite(xyz).all():
        return np.zeros(3)
    return np.floor(np.min(xyz, axis=0) / 1000.0) * 1000.0
