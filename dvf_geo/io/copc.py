"""COPC (cloud-optimised point cloud) writing with copclib; reading is in :mod:`.las`.

The octree is built by voxel sampling: each node keeps at most one point per cell of
``node size / 128`` (the COPC spacing), the rest go to its children, and a node whose
remaining points number at most ``leaf_points`` keeps all of them.
"""

from __future__ import annotations

import os
import struct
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


def write_copc(path: str | os.PathLike, cloud: PointCloud, leaf_points: int = 100_000,
               extra: dict[str, np.ndarray] | None = None,
               descriptions: dict[str, str] | None = None) -> Path:
    """Write a cloud as a COPC file (LAS 1.4, point format 6 or 7), atomically.

    Coordinates, scale, offset, CRS, colours, intensity, classification, the standard
    dimensions of format 6/7 and the cloud's extra-bytes dimensions are kept; ``extra`` adds
    more (as :func:`dvf_geo.io.las.write_las` does).

    Parameters
    ----------
    path
        Output file, normally ending in ``.copc.laz``.
    cloud
        The points (at least one).
    leaf_points
        A node holding at most this many points gets no children.
    extra, descriptions
        Additional per-point dimensions by name, and their descriptions.
    """
    import copclib

    from .las import _check_quantisation, _header, _record

    path = Path(path)
    if len(cloud) == 0:
        raise PointCloudError("cannot write an empty COPC file", path)
    _check_quantisation(cloud, path)
    extra = extra or {}
    header = _header(cloud, {k: np.asarray(v).dtype for k, v in extra.items()},
                     descriptions or {}, path)
    if header.point_format.id not in (6, 7):
        header = _header(_without_nir(cloud), {k: np.asarray(v).dtype for k, v in extra.items()},
                         descriptions or {}, path)
    rec = _record(header, cloud, extra)
    fmt = header.point_format.id
    # Quantised coordinates as stored, so the octree cube contains every stored point.
    stored = np.column_stack([np.asarray(rec.x), np.asarray(rec.y), np.asarray(rec.z)])
    lo, hi = stored.min(axis=0), stored.max(axis=0)
    half = float(max((hi - lo).max() / 2.0, 1e-3)) * (1 + 1e-6) + float(cloud.scale.max())
    centre = (lo + hi) / 2.0
    depth, key = _lod_levels(stored, centre - half, half, leaf_points)

    wkt = cloud.crs.to_wkt() if cloud.crs is not None else ""
    n_extra = header.point_format.num_extra_bytes
    cfg = copclib.CopcConfigWriter(fmt, copclib.Vector3(*cloud.scale),
                                   copclib.Vector3(*cloud.offset), wkt,
                                   copclib.EbVlr(n_extra), False)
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
        if n_extra:
            _describe_extra_bytes(tmp, header)
    return path


def _without_nir(cloud: PointCloud) -> PointCloud:
    """COPC allows point formats 6-8 but copclib writes 6 and 7: NIR is not carried."""
    from dataclasses import replace

    return replace(cloud, dims={k: v for k, v in cloud.dims.items() if k != "nir"})


def _vlrs(data: bytes) -> tuple[int, list[tuple[bytes, int, bytes]]]:
    """(start of the first VLR, [(user id, record id, whole VLR bytes)]) of a LAS file."""
    header_size = struct.unpack_from("<H", data, 94)[0]
    count = struct.unpack_from("<I", data, 100)[0]
    pos, out = header_size, []
    for _ in range(count):
        user = data[pos + 2:pos + 18].rstrip(b"\0")
        rid, length = struct.unpack_from("<HH", data, pos + 18)
        out.append((user, rid, data[pos:pos + 54 + length]))
        pos += 54 + length
    return header_size, out


def _describe_extra_bytes(path: Path, header: laspy.LasHeader) -> None:
    """Replace copclib's anonymous extra-bytes VLR (one undocumented byte per descriptor)
    with the named, typed one of ``header``, in place, and drop copclib's extents VLR.

    The real VLR is shorter (one descriptor per dimension instead of per byte), so the VLRs
    after it move up and the freed bytes stay as padding before the point data (LAS 1.4
    allows bytes between the VLRs and the points); every file offset is unchanged.
    """
    import io

    probe = io.BytesIO()
    with laspy.open(probe, mode="w", header=header, closefd=False) as w:
        w.write_points(laspy.ScaleAwarePointRecord.zeros(0, header=header))
    ours = [v for u, r, v in _vlrs(probe.getvalue())[1] if u == b"LASF_Spec" and r == 4]
    with open(path, "r+b") as fh:
        fh.seek(96)
        points_at = struct.unpack("<I", fh.read(4))[0]
        fh.seek(0)
        start, vlrs = _vlrs(fh.read(points_at))
        end = start + sum(len(v) for *_, v in vlrs)
        # copclib's own per-dimension extents VLR (copc/10000, not part of COPC) counts one
        # dimension per anonymous byte: it goes, readers do not need it
        keep = [(u, r, ours[0] if (u, r) == (b"LASF_Spec", 4) else v) for u, r, v in vlrs
                if (u, r) != (b"copc", 10000)]
        block = b"".join(v for *_, v in keep)
        old = end - start
        if len(block) > old or not ours:
            raise PointCloudError("cannot describe the extra bytes of the COPC file", path)
        fh.seek(start)
        fh.write(block + b"\0" * (old - len(block)))
        fh.seek(100)
        fh.write(struct.pack("<I", len(keep)))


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
