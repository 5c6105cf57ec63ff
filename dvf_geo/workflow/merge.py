"""The merge: tile results streamed into ``displacements.laz`` and ``displacements.gpkg``.

One tile at a time is held: its source core is read again from the input (the same
bounded read as its task, hence the same points in the same order), joined with the
stored result and appended to the outputs, so the whole field is never in memory. The
output holds every source point once, tile after tile.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from ..dimensions import (
    DVF_DESCRIPTIONS,
    UNCERTAINTY_DESCRIPTIONS,
    UNCERTAINTY_TYPES,
    dvf_dimensions,
    largest_sigma,
    uncertainty_dimensions,
)
from ..io.las import LasStreamWriter
from ..products.gis import DEFAULT_ARROWS, FieldLayers
from ..resolution import distinct, mean_resolution, voxel_keys
from .tasks import TileTask, empty_result, load_result, read_core

#: Extra dimensions of displacements.laz beyond the contract's, with their types.
EXTRA_DIMS = {"DVFPatch": np.int32, "DVFMADD": np.float32, "DVFResidual": np.float32,
              "DVFInliers": np.float32, "DVFImage": np.uint8, "DVFTile": np.int32,
              "DVFConsistent": np.uint8}
EXTRA_DESCRIPTIONS = {"DVFPatch": "patch id at the chosen level", "DVFMADD": "MADD (m)",
                      "DVFResidual": "ICP RMS residual (m)",
                      "DVFInliers": "share of patch fitting target",
                      "DVFImage": "1: motion anchored by image matches",
                      "DVFTile": "tile index",
                      "DVFConsistent": "1: backward round trip closes"}
#: displacements.gpkg's names of the extra dimensions.
GPKG_COLUMNS = {"DVFPatch": "patch", "DVFMADD": "madd", "DVFResidual": "residual",
                "DVFInliers": "inliers", "DVFImage": "image_anchored", "DVFTile": "tile",
                "DVFLoD95": "lod95", "DVFSignificant": "significant",
                "DVFConsistent": "consistent",
                "DVFNormalDistance": "normal_distance", "DVFNormalLoD95": "normal_lod95"}
_SOURCE_FIELDS = {"DVFPatch": "patch", "DVFMADD": "madd", "DVFResidual": "residual",
                  "DVFInliers": "inliers", "DVFImage": "image"}


def coverage_resolution(records: dict[int, dict]) -> float | None:
    """The mean scan resolution of the source: the tiles' values weighted by core points."""
    res = [(r["resolution"], r["core_points"]) for r in records.values()
           if r.get("status") == "done" and r.get("resolution")]
    if not res:
        return None
    v, w = np.array(res, dtype=np.float64).T
    return float(np.sum(v * w) / max(np.sum(w), 1))


def merge(tasks: list[TileTask], records: dict[int, dict], out: Path, max_points: int,
          progress=None, log=None, gpkg: bool = True) -> dict:
    """Write the products from the stored tile results; return the run's counts.

    Parameters
    ----------
    tasks
        All tile tasks of the run, in tile order.
    records
        Tile index to its record (``status`` done, skipped or failed).
    out
        Output folder.
    max_points
        Most points in the GeoPackage's point layer (shared among tiles by estimates).
    gpkg
        Write ``displacements.gpkg`` too (False: only ``displacements.laz``).

    Returns
    -------
    dict
        ``source_points``, ``estimated_points``, ``per_level``, ``mean_resolution_m``,
        ``coverage``, ``normal_points``, ``normal_coverage`` and ``gpkg`` (see
        :meth:`FieldLayers.write`; None without ``gpkg``).
    """
    progress = progress or (lambda s, f: None)
    estimated = sum(r.get("estimated", 0) for r in records.values()) or 1
    core_points = sum(r.get("core_points", 0) for r in records.values()) or 1
    res = coverage_resolution(records)
    origin = tasks[0].source.lo
    layers = FieldLayers(tasks[0].source.crs)
    n_points, per_level = 0, np.zeros(4, np.int64)
    keys_all, keys_valid, keys_normal = [], [], []
    n_normal = 0
    writer, pending = None, None
    # the LAZ is renamed into place only if all went well; the GeoPackage is written in a
    # thread (GDAL releases the interpreter) while the last tile's LAZ part is written
    with ExitStack() as stack, ThreadPoolExecutor(1) as pool:
        for k, task in enumerate(tasks):
            progress(f"merge: tile {k + 1}/{len(tasks)}", k / len(tasks))
            ctx, core = read_core(task, margin=0.0)
            cloud = ctx.subset(core)
            if res is None and len(cloud) > 1:
                res = mean_resolution(cloud.xyz, 100_000)
            data = load_result(task, cloud.xyz, log) \
                if records[task.tile.index].get("status") == "done" else None
            data = data or empty_result(len(cloud))
            dims = dvf_dimensions(data["displacement"], data["level"])
            vectors = np.column_stack([dims[f"Displacement{c}"] for c in "XYZ"])
            unc = uncertainty_dimensions(vectors, data["covariance"], data["normal"],
                                         data["normal_distance"], data["normal_variance"],
                                         task.cfg.registration_error)
            extra = {name: data[f].astype(EXTRA_DIMS[name])
                     for name, f in _SOURCE_FIELDS.items()}
            extra["DVFTile"] = np.full(len(cloud), task.tile.index, np.int32)
            if task.cfg.check == "backward":
                extra["DVFConsistent"] = data.get("consistent", np.zeros(len(cloud), np.uint8))
            if writer is None:
                types = {k2: v.dtype for k2, v in dims.items()} | UNCERTAINTY_TYPES \
                    | {name: EXTRA_DIMS[name] for name in extra}
                writer = stack.enter_context(LasStreamWriter(
                    out / "displacements.laz", cloud.subset(slice(0, 0)), types,
                    {**DVF_DESCRIPTIONS, **UNCERTAINTY_DESCRIPTIONS, **EXTRA_DESCRIPTIONS}))
            level = dims["DVFLevel"]
            est = int((level > 0).sum())
            if gpkg:
                columns = {GPKG_COLUMNS[n]: v for n, v in (extra | unc).items()
                           if n in GPKG_COLUMNS}
                columns["sigma_max"] = largest_sigma(unc)
                layers.add(cloud.xyz, data["displacement"], level, columns,
                           max(1, int(np.ceil(max_points * est / estimated))),
                           arrows=max(1, int(np.ceil(DEFAULT_ARROWS * est / estimated))),
                           normal_max_points=max(1, int(np.ceil(max_points * len(cloud)
                                                                / core_points))))
                if k == len(tasks) - 1:
                    progress("merge: GeoPackage", 0.99)
                    pending = pool.submit(layers.write, out / "displacements.gpkg")
            writer.write(cloud, dims | unc | extra)
            n_points += len(cloud)
            per_level += np.bincount(level, minlength=4)[:4]
            if res is not None and len(cloud):
                keys = voxel_keys(cloud.xyz, res, origin)
                keys_all.append(distinct(keys))
                keys_valid.append(distinct(keys[level > 0]))
                keys_normal.append(distinct(keys[np.isfinite(unc["DVFNormalDistance"])]))
            n_normal += int(np.isfinite(unc["DVFNormalDistance"]).sum())
        written = pending.result() if pending is not None else None
    union = lambda parts: len(distinct(np.concatenate(parts))) if parts else 0  # noqa: E731
    return {"source_points": n_points, "estimated_points": int(per_level[1:].sum()),
            "per_level": {str(k): int(per_level[k]) for k in (1, 2, 3)},
            "mean_resolution_m": res,
            "coverage": union(keys_valid) / max(union(keys_all), 1),
            "normal_points": n_normal,
            "normal_coverage": union(keys_normal) / max(union(keys_all), 1),
            "gpkg": written}
