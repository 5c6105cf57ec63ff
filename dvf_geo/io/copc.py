"""COPC (cloud-optimised point cloud) writing with copclib; reading is in :mod:`.las`.

The octree is built by voxel sampling: each node keeps at most one point per cell of
``node size / 128`` (the COPC spacing), the rest go to its children, and a node whose
remaining points number at most ``leaf_points`` keeps all of them.
"""

from __future__ import annotations

import os
from pathlib import Path

import laspy
import numpy as np

from ..atomic import atomic_path
from ..errors import PointCloudError
from .cloud import PointCloud

_GRID = 128          # cells per node side, as in the COPC spacing definition
_MAX_DEPTH = 12


def _lod_levels(xyz: np.ndarray, lo: np.ndarray, half: float, leaf_points: int,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Return per point its octree depth and node key (x, y, z) at that depth."""
    n = len(xyz)
    depth = np.full(n, -1, dtype=np.int64)
    key = np.zeros((n, 3), dtype=np.int64)
    remaining = np.random.default_rng(seed).permutation(n)
    for d in range(_MAX_DEPTH + 1):
        if len(remaining) == 0:
            break
        cells_per_axis = _GRID << d
        cell = (2.0 * half) / cells_per_axis
        c = np.floor((xyz[remaining] - lo) / cell).astype(np.int64)
        c = np.clip(c, 0, cells_per_axis - 1)
        node = c // _GRID
        node_lin = (node[:, 0] * (1 << d) + node[:, 1]) * (1 << d) + node[:, 2]
        _, node_inv, node_count = np.unique(node_lin, return_inverse=True, return_counts=True)
        take = node_count[node_inv] <= leaf_points
        if d == _MAX_DEPTH:
            take[:] = True
        else:
            lin = (c[:, 0] * cells_per_axis + c[:, 1]) * cells_per_axis + c[:, 2]
            _, first = np.unique(lin, return_index=True)
            take[first] = True
        chosen = remaining[take]
        depth[chosen] = d
        key[chosen] = node[take]
        remaining = remaining[~take]
    return depth, key


def write_copc(path: str | os.PathLike, cloud: PointCloud, leaf_points: int = 100_000) -> Path:
    """Write a cloud as a COPC file (LAS 1.4, point format 6 or 7), atomically.

    Coordinates, scale, offset, CRS, colours, intensity and classification are kept;
    other dimensions are not written (COPC files here carry the standard dimensions).

    Parameters
    ----------
    path
        Output file, normally ending in ``.copc.laz``.
    cloud
        The points (at least one).
    leaf_points
        A node holding at most this many points gets no children.
    """
    import copclib

    path = Path(path)
    if len(cloud) == 0:
        raise PointCloudError("cannot write an empty COPC file", path)
    fmt = 7 if cloud.rgb is not None else 6
    header = laspy.LasHeader(version="1.4", point_format=fmt)
    header.scales, header.offsets = cloud.scale, cloud.offset
    rec = laspy.ScaleAwarePointRecord.zeros(len(cloud), header=header)
    rec.x, rec.y, rec.z = cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2]
    if cloud.rgb is not None:
        raw = np.rint(np.clip(cloud.rgb, 0, 1) * cloud.rgb_max).astype(np.uint16)
        rec.red, rec.green, rec.blue = raw.T
    if cloud.intensity is not None:
        rec.intensity = cloud.intensity
    if cloud.classification is not None:
        rec.classification = cloud.classification
    for name in ("gps_time", "point_source_id", "user_data", "return_number",
                 "number_of_returns"):
        if name in cloud.dims:
            rec[name] = cloud.dims[name]
    # Quantised coordinates as stored, so the octree cube contains every stored point.
    stored = np.column_stack([np.asarray(rec.x), np.asarray(rec.y), np.asarray(rec.z)])
    lo, hi = stored.min(axis=0), stored.max(axis=0)
    half = float(max((hi - lo).max() / 2.0, 1e-3)) * (1 + 1e-6) + float(cloud.scale.max())
    centre = (lo + hi) / 2.0
    depth, key = _lod_levels(stored, centre - half, half, leaf_points)

    wkt = cloud.crs.to_wkt() if cloud.crs is not None else ""
    cfg = copclib.CopcConfigWriter(fmt, copclib.Vector3(*cloud.scale),
                                   copclib.Vector3(*cloud.offset), wkt, copclib.EbVlr(0), False)
    cfg.copc_info.center_x, cfg.copc_info.center_y, cfg.copc_info.center_z = map(float, centre)
    cfg.copc_info.halfsize = half
    cfg.copc_info.spacing = 2.0 * half / _GRID
    cfg.las_header.min = copclib.Vector3(*map(float, lo))
    cfg.las_header.max = copclib.Vector3(*map(float, hi))
    order = np.lexsort((key[:, 2], key[:, 1], key[:, 0], depth))
    groups = np.column_stack([depth, key])[order]
    starts = np.flatnonzero(np.r_[True, np.any(groups[1:] != groups[:-1], axis=1)])
    ends = np.r_[starts[1:], len(order)]
    with atomic_path(path) as tmp:
        writer = copclib.FileWriter(str(tmp), cfg)
        for s, e in zip(starts, ends):
            d, x, y, z = (int(v) for v in groups[s])
            raw = np.frombuffer(rec.array[order[s:e]].tobytes(), dtype=np.int8)
            writer.AddNode(copclib.VoxelKey(d, x, y, z), copclib.VectorChar(raw))
        writer.Close()
    return path


def prepare_copc(source: str | os.PathLike, out: str | os.PathLike, overwrite: bool = False,
                 progress=None) -> dict:
    """Convert a point cloud file to COPC (``dvfgeo prepare``).

    Parameters
    ----------
    source
        LAS, LAZ or PLY file.
    out
        The COPC file to write (must end in ``.copc.laz``).
    overwrite
        Replace an existing ``out``.

    Returns
    -------
    dict
        ``path``, ``points`` and ``seconds``.
    """
    import time

    from ..errors import OutputExistsError
    from . import read_points

    t = time.perf_counter()
    out = Path(out)
    if not out.name.lower().endswith(".copc.laz"):
        raise PointCloudError("a COPC file name must end in .copc.laz", out)
    if out.exists() and not overwrite:
        raise OutputExistsError("exists (use --overwrite to replace it)", out)
    progress = progress or (lambda s, f: None)
    progress("read", 0.0)
    cloud = read_points(source)
    if len(cloud) == 0:
        raise PointCloudError("no points to convert", source)
    progress("write COPC", 0.4)
    write_copc(out, cloud)
    progress("done", 1.0)
    return {"path": str(out), "points": len(cloud), "seconds": round(time.perf_counter() - t, 2)}
