"""GIS output of a displacement field: a GeoPackage of points and arrows for QGIS.

Coordinates stay float64 (GeoPackage geometries are WKB doubles), so georeferenced values such
as LV95 (E 2,600,000) keep their millimetres. Thinning is deterministic and spatially even:
one point per grid cell, the point nearest the cell centre, on a grid anchored at the data's
minimum corner.
"""

from __future__ import annotations

import os
import warnings
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..dimensions import dvf_dimensions
from ..io import PointCloud
from ..resolution import distinct

#: Number of arrows aimed at when no ``arrow_spacing`` is given.
DEFAULT_ARROWS = 5000
#: QGIS styles stored as the layers' defaults (``layer_styles``) when this folder exists.
STYLES_DIR = Path(__file__).resolve().parents[2] / "qgis_plugin" / "styles"
#: Geometry types of the layers of :func:`write_gpkg`.
LAYER_TYPES = {"displacements": "Point Z", "arrows": "LineString Z",
               "normal_distances": "Point Z"}
#: Columns of the ``normal_distances`` layer taken from the extra columns, when given.
NORMAL_COLUMNS = ("normal_distance", "normal_lod95", "level", "tile")


def vector_attributes(d: np.ndarray) -> dict[str, np.ndarray]:
    """Components, length and direction of (N, 3) vectors.

    Returns
    -------
    dict
        ``dx``, ``dy``, ``dz``, ``magnitude`` (m); ``azimuth`` of the horizontal component in
        degrees clockwise from grid north, in [0, 360) (NaN where it is zero);
        ``elevation_angle`` in degrees above the horizontal, in [-90, 90] (NaN for a zero
        vector).
    """
    d = np.asarray(d, dtype=np.float64).reshape(-1, 3)
    horizontal = np.hypot(d[:, 0], d[:, 1])
    magnitude = np.linalg.norm(d, axis=1)
    azimuth = np.degrees(np.arctan2(d[:, 0], d[:, 1])) % 360.0
    azimuth[azimuth >= 360.0] = 0.0                      # -1e-17 % 360 rounds to 360
    azimuth[~(horizontal > 0)] = np.nan
    elevation = np.degrees(np.arctan2(d[:, 2], horizontal))
    elevation[~(magnitude > 0)] = np.nan
    return {"dx": d[:, 0].copy(), "dy": d[:, 1].copy(), "dz": d[:, 2].copy(),
            "magnitude": magnitude, "azimuth": azimuth, "elevation_angle": elevation}


# ---------------------------------------------------------------- grid thinning


def _cell_keys(cells: np.ndarray) -> np.ndarray:
    """One int64 key per row of (N, k) non-negative integer cell indices."""
    span = cells.max(axis=0) + 1 if len(cells) else np.ones(cells.shape[1], np.int64)
    if float(np.prod(span.astype(np.float64))) < 2.0 ** 62:
        return np.ravel_multi_index(tuple(cells.T), tuple(int(s) for s in span))
    return np.unique(cells, axis=0, return_inverse=True)[1].ravel()


def _cells(coords: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell keys of a grid of ``size`` anchored at the minimum, and each point's position in
    its cell (0..1 per axis)."""
    rel = (coords - coords.min(axis=0)) / size
    cell = np.floor(rel)
    return _cell_keys(cell.astype(np.int64)), rel - cell


def grid_count(coords: np.ndarray, size: float) -> int:
    """Number of grid cells of ``size`` occupied by (N, k) ``coords``."""
    return len(distinct(_cells(coords, size)[0])) if len(coords) else 0


def grid_pick(coords: np.ndarray, size: float) -> np.ndarray:
    """Indices (ascending) of the point nearest the centre of each occupied grid cell.

    Ties go to the lower index, so the pick is deterministic.
    """
    if len(coords) == 0:
        return np.zeros(0, dtype=np.int64)
    keys, frac = _cells(coords, size)
    order = np.lexsort((np.sum((frac - 0.5) ** 2, axis=1), keys))
    k = keys[order]
    first = np.ones(len(k), dtype=bool)
    first[1:] = k[1:] != k[:-1]
    return np.sort(order[first])


def grid_size_for(coords: np.ndarray, target: int, max_iter: int = 30) -> float:
    """Cell size at which (N, k) ``coords`` occupy at most ``target`` cells, as many as found.

    A secant search on log(size) against log(occupied cells), stopping within 5 % below
    ``target``.
    """
    extent = np.ptp(coords, axis=0) if len(coords) else np.zeros(coords.shape[1])
    positive = extent[extent > 0]
    if len(positive) == 0 or target < 1:
        return 1.0
    size = float((np.prod(positive) / target) ** (1.0 / len(positive)))
    best: tuple[float, int] | None = None
    prev: tuple[float, int] | None = None
    for _ in range(max_iter):
        count = grid_count(coords, size)
        if count <= target and (best is None or count > best[1]):
            best = (size, count)
        if 0.95 * target <= count <= target:
            break
        slope = float(coords.shape[1])
        if prev is not None and count != prev[1] and size != prev[0]:
            slope = float(np.clip(-np.log(count / prev[1]) / np.log(size / prev[0]), 0.5, 3.0))
        prev = (size, count)
        size *= (count / target) ** (1.0 / slope) * (1.01 if count > target else 1.0)
    while best is None:                                  # never reached in practice
        size *= 2.0
        count = grid_count(coords, size)
        best = (size, count) if count <= target else None
    return best[0]


def _round_sig(x: float, digits: int = 3) -> float:
    return float(f"{x:.{digits}g}")


# ---------------------------------------------------------------- writing


def default_styles(layers, prefix: str = "") -> dict[str, str]:
    """The shipped QGIS style (``{prefix}{layer}.qml``) of each layer that has one (none
    outside a source checkout)."""
    files = {name: STYLES_DIR / f"{prefix}{name}.qml" for name in layers}
    return {name: f.read_text(encoding="utf-8") for name, f in files.items() if f.is_file()}


def _styles_frame(styles: dict[str, str], geometry_column: str):
    """The ``layer_styles`` table QGIS reads default styles from."""
    import pandas as pd

    now = datetime.now(timezone.utc).replace(tzinfo=None)
    rows = [{"f_table_catalog": "", "f_table_schema": "", "f_table_name": name,
             "f_geometry_column": geometry_column, "styleName": name, "styleQML": qml,
             "styleSLD": "", "useAsDefault": True, "description": "dvf-geo default style",
             "owner": "dvf-geo", "ui": "", "update_time": now} for name, qml in styles.items()]
    return pd.DataFrame(rows)


def write_layers(path: str | os.PathLike, layers: dict, geometry_types: dict[str, str],
                 styles: dict[str, str] | None = None) -> Path:
    """Write GeoDataFrames as the layers of one GeoPackage, atomically.

    Parameters
    ----------
    path
        Output ``.gpkg``.
    layers
        Layer name to GeoDataFrame (empty frames give valid empty layers).
    geometry_types
        Layer name to OGR geometry type (``"Point Z"``, ``"LineString Z"``).
    styles
        Layer name to QGIS ``.qml`` text, stored in ``layer_styles`` as the default style.
    """
    import pyogrio

    path = Path(path)
    with atomic_path(path, suffix=".tmp.gpkg") as tmp:
        tmp.unlink(missing_ok=True)
        for name, frame in layers.items():
            with warnings.catch_warnings():     # pyarrow reads UTC date-times the old way
                warnings.filterwarnings("ignore", "Series.values returning an ndarray")
                pyogrio.write_dataframe(frame, tmp, layer=name, driver="GPKG",
                                        geometry_type=geometry_types[name],
                                        promote_to_multi=False, use_arrow=True)
        if styles:
            geometry_column = pyogrio.read_info(tmp, layer=next(iter(layers)))["geometry_name"]
            pyogrio.write_dataframe(_styles_frame(styles, geometry_column), tmp,
                                    layer="layer_styles", driver="GPKG",
                                    layer_options={"FID": "id"})   # as QGIS makes it
    return path


def _frame(geometry, columns: dict[str, np.ndarray], crs):
    import geopandas as gpd

    return gpd.GeoDataFrame(columns, geometry=geometry, crs=crs)


class FieldLayers:
    """Builds the GeoPackage of a displacement field from one or more parts (tiles).

    Each part is thinned on its own (see :meth:`add`); :meth:`write` writes what was kept.
    Layers, both in ``crs`` and with the attributes ``dx``, ``dy``, ``dz``, ``magnitude``,
    ``azimuth``, ``elevation_angle`` (see :func:`vector_attributes`), ``level`` and the
    extra columns:

    - ``displacements``: POINTZ at the source points with an estimate (level > 0);
    - ``arrows``: LINESTRINGZ from p to p + d, one per cell of a horizontal grid: the
      estimated point nearest the cell centre with its own vector (not a cell mean, so
      arrows never blur motion boundaries);
    - ``normal_distances`` (when the extra columns hold ``normal_distance`` and
      ``normal_lod95``): POINTZ at every source point with a normal distance, vector or not
      (M3C2's product), with ``normal_distance``, ``normal_lod95``, ``normal_significant``
      (|distance| > LoD95), ``level`` (0: normal distance only) and ``tile``.
    """

    def __init__(self, crs) -> None:
        self.crs = crs
        self.points: list[tuple[np.ndarray, dict]] = []
        self.arrows: list[tuple[np.ndarray, np.ndarray, dict]] = []
        self.normals: list[tuple[np.ndarray, dict]] = []
        self.estimated = 0
        self.voxels: list[float] = []
        self.spacings: list[float] = []

    def add(self, xyz: np.ndarray, displacement: np.ndarray, level: np.ndarray,
            extra: dict[str, np.ndarray] | None = None, max_points: int | None = None,
            arrow_spacing: float | None = None, arrows: int = DEFAULT_ARROWS,
            normal_max_points: int | None = None) -> None:
        """Add a part of the field, thinned to at most ``max_points`` points (one per voxel
        of a grid sized to give close to that), to ``arrows`` arrows (or one per cell of
        ``arrow_spacing`` metres) and to ``normal_max_points`` normal distances (default
        ``max_points``)."""
        if (max_points is not None and max_points < 1) or \
                (arrow_spacing is not None and not arrow_spacing > 0):
            raise ValueError("max_points must be >= 1 and arrow_spacing > 0")
        dims = dvf_dimensions(displacement, level)
        all_xyz = xyz
        sel = np.flatnonzero(dims["DVFLevel"] > 0)
        d = np.column_stack([dims[f"Displacement{c}"][sel] for c in "XYZ"]).reshape(-1, 3)
        xyz = xyz[sel]
        columns = {**vector_attributes(d), "level": dims["DVFLevel"][sel]}
        for name, values in (extra or {}).items():
            if name in columns:
                raise ValueError(f"extra column {name!r} clashes with a standard attribute")
            columns[name] = np.asarray(values)[sel]
        self.estimated += len(sel)
        points = np.arange(len(sel))
        if max_points is not None and len(sel) > max_points:
            voxel = grid_size_for(xyz, max_points)
            points = grid_pick(xyz, voxel)
            self.voxels.append(voxel)
        pick = np.arange(len(sel))
        if arrow_spacing is None and len(sel) > arrows:
            arrow_spacing = _round_sig(grid_size_for(xyz[:, :2], max(arrows, 1)))
        if arrow_spacing is not None:
            pick = grid_pick(xyz[:, :2], float(arrow_spacing))
            self.spacings.append(float(arrow_spacing))
        self.points.append((xyz[points], {k: v[points] for k, v in columns.items()}))
        self.arrows.append((xyz[pick], d[pick], {k: v[pick] for k, v in columns.items()}))
        if extra and "normal_distance" in extra and "normal_lod95" in extra:
            self._add_normals(all_xyz, {"level": dims["DVFLevel"], **extra},
                              normal_max_points or max_points)

    def _add_normals(self, xyz: np.ndarray, extra: dict[str, np.ndarray],
                     max_points: int | None) -> None:
        """The points with a normal distance, thinned like :meth:`add`'s points."""
        distance = np.asarray(extra["normal_distance"], dtype=np.float64)
        sel = np.flatnonzero(np.isfinite(distance))
        columns = {k: np.asarray(extra[k])[sel] for k in NORMAL_COLUMNS if k in extra}
        columns["normal_significant"] = (np.abs(distance[sel])
                                         > columns["normal_lod95"]).astype(np.uint8)
        points = np.arange(len(sel))
        if max_points is not None and len(sel) > max_points:
            points = grid_pick(xyz[sel], grid_size_for(xyz[sel], max_points))
        self.normals.append((xyz[sel][points], {k: v[points] for k, v in columns.items()}))

    def write(self, path: str | os.PathLike, styles: bool = True) -> dict:
        """Write the layers (atomically); return what was written: ``path``, ``points``,
        ``estimated_points``, ``voxel_size_m`` and ``arrow_spacing_m`` (None: not thinned;
        the median over parts), ``arrows``, ``normal_points`` (features of
        ``normal_distances``), ``styles``."""
        import shapely

        def joined(parts, k):
            return np.concatenate([p[k] for p in parts]) if parts else np.zeros((0, 3))

        def columns(parts):
            if not parts:
                return {}
            return {k: np.concatenate([p[-1][k] for p in parts]) for k in parts[0][-1]}

        pxyz, axyz, ad = joined(self.points, 0), joined(self.arrows, 0), joined(self.arrows, 1)
        lines = np.stack([axyz, axyz + ad], axis=1)
        layers = {"displacements": _frame(shapely.points(pxyz) if len(pxyz) else [],
                                          columns(self.points), self.crs),
                  "arrows": _frame(shapely.linestrings(lines) if len(lines) else [],
                                   columns(self.arrows), self.crs)}
        if self.normals:
            nxyz = joined(self.normals, 0)
            layers["normal_distances"] = _frame(shapely.points(nxyz) if len(nxyz) else [],
                                                columns(self.normals), self.crs)
        qml = default_styles(layers) if styles else {}
        write_layers(path, layers, LAYER_TYPES, qml)
        return {"path": str(path), "points": len(pxyz), "estimated_points": self.estimated,
                "voxel_size_m": float(np.median(self.voxels)) if self.voxels else None,
                "arrows": len(axyz), "normal_points": len(joined(self.normals, 0)),
                "arrow_spacing_m": float(np.median(self.spacings)) if self.spacings else None,
                "styles": sorted(qml)}


def write_gpkg(path: str | os.PathLike, cloud: PointCloud, displacement: np.ndarray,
               level: np.ndarray, extra: dict[str, np.ndarray] | None = None,
               max_points: int | None = None, arrow_spacing: float | None = None,
               styles: bool = True) -> dict:
    """Write a displacement field as a GeoPackage (atomically) for GIS use.

    See :class:`FieldLayers` for the layers.

    Parameters
    ----------
    path
        Output ``.gpkg``.
    cloud
        The source points (float64 coordinates, CRS).
    displacement
        (N, 3) vectors in metres, NaN where no estimate.
    level
        (N,) 0 no estimate, 1-3 the partition level.
    extra
        More per-point columns by name (N values each), e.g. patch, residual.
    max_points
        At most this many points in ``displacements``: above it, one point per voxel (the one
        nearest the voxel centre) of a 3D grid sized to give close to ``max_points``.
    arrow_spacing
        Arrow grid spacing (m). Default: chosen to give about :data:`DEFAULT_ARROWS` arrows
        (every estimate gets an arrow when there are fewer).
    styles
        Store the QGIS styles of :data:`STYLES_DIR` as the layers' default styles.

    Returns
    -------
    dict
        See :meth:`FieldLayers.write`.
    """
    layers = FieldLayers(cloud.crs)
    layers.add(cloud.xyz, displacement, level, extra, max_points, arrow_spacing)
    return layers.write(path, styles)
