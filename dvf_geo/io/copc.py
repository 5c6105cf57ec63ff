"""COPC (cloud-optimised point cloud) writing with copclib; reading is in :mod:`.las`.

The octree is built by voxel sampling: each node keeps at most one point per cell of
``node size / 128`` (the COPC spacing), the rest go to its children, and a node whose
remaining points number at most ``leaf_points`` keeps all of them.
"""

from __future__ import annotations

import os
import shutil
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
                seed: int = 0, take_all_from: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Return per point its octree depth and node key (x, y, z) at that depth.

    Nodes at depth ``take_all_from`` or deeper keep all their remaining points when they
    hold at most ``leaf_points``; shallower nodes only sample (they may span several parts
    of a streamed build, whose counts are not known together).
    """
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
        take = (node_count[node_inv] <= leaf_points) & (d >= take_all_from)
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
    header = _header(_without_nir(cloud), {k: np.asarray(v).dtype for k, v in extra.items()},
                     descriptions or {}, path)
    rec = _record(header, cloud, extra)
    stored = _stored_xyz(rec)
    lo, hi = stored.min(axis=0), stored.max(axis=0)
    centre, half = _cube(lo, hi, cloud.scale)
    depth, key = _lod_levels(stored, centre - half, half, leaf_points)
    with atomic_path(path) as tmp:
        writer = copclib.FileWriter(str(tmp), _config(header, cloud.crs, centre, half, lo, hi))
        _add_nodes(writer, rec.array, depth, key)
        writer.Close()
        if header.point_format.num_extra_bytes:
            _describe_extra_bytes(tmp, header)
    return path



def _stored_xyz(rec: laspy.ScaleAwarePointRecord) -> np.ndarray:
    """Coordinates as stored (quantised), so the octree cube contains every stored point."""
    return np.column_stack([np.asarray(rec.x), np.asarray(rec.y), np.asarray(rec.z)])


def _cube(lo: np.ndarray, hi: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and half size of the octree's root cube around the box (lo, hi)."""
    half = float(max((hi - lo).max() / 2.0, 1e-3)) * (1 + 1e-6) + float(np.max(scale))
    return (lo + hi) / 2.0, half


def _config(header: laspy.LasHeader, crs, centre: np.ndarray, half: float, lo: np.ndarray,
            hi: np.ndarray):
    """copclib's writer configuration for points of ``header``'s format in the given cube."""
    import copclib

    cfg = copclib.CopcConfigWriter(header.point_format.id, copclib.Vector3(*header.scales),
                                   copclib.Vector3(*header.offsets),
                                   crs.to_wkt() if crs is not None else "",
                                   copclib.EbVlr(header.point_format.num_extra_bytes), False)
    cfg.copc_info.center_x, cfg.copc_info.center_y, cfg.copc_info.center_z = map(float, centre)
    cfg.copc_info.halfsize = half
    cfg.copc_info.spacing = 2.0 * half / _GRID
    cfg.las_header.min = copclib.Vector3(*map(float, lo))
    cfg.las_header.max = copclib.Vector3(*map(float, hi))
    return cfg


def _add_nodes(writer, records: np.ndarray, depth: np.ndarray, key: np.ndarray) -> None:
    """Write raw point records as octree nodes, one per (depth, key)."""
    import copclib

    if len(records) == 0:
        return
    order = np.lexsort((key[:, 2], key[:, 1], key[:, 0], depth))
    groups = np.column_stack([depth, key])[order]
    starts = np.flatnonzero(np.r_[True, np.any(groups[1:] != groups[:-1], axis=1)])
    ends = np.r_[starts[1:], len(order)]
    for s, e in zip(starts, ends):
        d, x, y, z = (int(v) for v in groups[s])
        raw = np.frombuffer(records[order[s:e]].tobytes(), dtype=np.int8)
        writer.AddNode(copclib.VoxelKey(d, x, y, z), copclib.VectorChar(raw))


def convert_to_copc(source: str | os.PathLike, path: str | os.PathLike,
                    leaf_points: int = 100_000, part_points: int = 2_000_000,
                    progress=None) -> int:
    """Stream a LAS/LAZ file into a COPC file (atomically) without holding it in memory.

    The points are spread over parts, one per octree node at the shallowest depth whose
    nodes hold about ``part_points`` (temporary files beside ``path``); each part's subtree
    is built alone (every sampling cell of every depth lies inside one part) and the few
    points of the nodes above the parts are written last. Every dimension is kept, as in
    :func:`write_copc`. Memory: one part and one chunk.

    Returns
    -------
    int
        The number of points written.
    """
    import copclib

    from .las import _CHUNK, _crs_of, _header, _record, _to_cloud
    from .stream import EpochFile

    source, path = Path(source), Path(path)
    progress = progress or (lambda s, f: None)
    epoch = EpochFile.open(source)
    n = epoch.count
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for xyz in epoch.xyz_chunks():                                     # exact bounds
        lo, hi = np.minimum(lo, xyz.min(axis=0)), np.maximum(hi, xyz.max(axis=0))
    if n == 0:
        raise PointCloudError("cannot write an empty COPC file", source)
    depth0 = 0
    while depth0 < 7 and n / 4 ** depth0 > part_points:
        depth0 += 1
    parts_dir = path.with_name(f".{path.name}.{os.getpid()}.parts")
    parts_dir.mkdir()
    try:
        header = crs = dtype = None
        done = 0
        with laspy.open(source) as reader:
            crs = _crs_of(reader.header, source)
            for chunk in reader.chunk_iterator(_CHUNK):
                cloud = _to_cloud(chunk, reader.header, crs, source)
                if header is None:
                    header = _header(_without_nir(cloud), {}, {}, path)
                    centre, half = _cube(lo, hi, cloud.scale)
                rec = _record(header, cloud, {})
                dtype = rec.array.dtype
                node = np.floor((_stored_xyz(rec) - (centre - half)) / (2 * half) * (1 << depth0))
                node = np.clip(node.astype(np.int64), 0, (1 << depth0) - 1)
                part = (node[:, 0] << 14) | (node[:, 1] << 7) | node[:, 2]
                order = np.argsort(part, kind="stable")
                bounds = np.flatnonzero(np.r_[True, part[order][1:] != part[order][:-1], True])
                for a, b in zip(bounds[:-1], bounds[1:]):
                    with open(parts_dir / f"{part[order[a]]}.bin", "ab") as fh:
                        rec.array[order[a:b]].tofile(fh)
                done += len(chunk)
                progress("COPC: sorting points into parts", 0.5 * done / n)
        files = sorted(parts_dir.glob("*.bin"), key=lambda f: int(f.stem))
        upper = []
        with atomic_path(path) as tmp:
            writer = copclib.FileWriter(str(tmp), _config(header, crs, centre, half, lo, hi))
            for k, f in enumerate(files):
                records = np.fromfile(f, dtype=dtype)
                rec = laspy.ScaleAwarePointRecord(records, header.point_format, header.scales,
                                                  header.offsets)
                depth, key = _lod_levels(_stored_xyz(rec), centre - half, half, leaf_points,
                                         seed=int(f.stem), take_all_from=depth0)
                up = depth < depth0
                _add_nodes(writer, records[~up], depth[~up], key[~up])
                upper.append((records[up], depth[up], key[up]))
                f.unlink()
                progress("COPC: building the octree", 0.5 + 0.5 * (k + 1) / len(files))
            _add_nodes(writer, np.concatenate([u[0] for u in upper]),
                       np.concatenate([u[1] for u in upper]), np.concatenate([u[2] for u in upper]))
            writer.Close()
            if header.point_format.num_extra_bytes:
                _describe_extra_bytes(tmp, header)
    finally:
        shutil.rmtree(parts_dir, ignore_errors=True)
    return n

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
    from .stream import EpochFile

    t = time.perf_counter()
    out = Path(out)
    if not out.name.lower().endswith(".copc.laz"):
        raise PointCloudError("a COPC file name must end in .copc.laz", out)
    if out.exists() and not overwrite:
        raise OutputExistsError("exists (use --overwrite to replace it)", out)
    progress = progress or (lambda s, f: None)
    epoch = EpochFile.open(source)             # checks the file (and reads a PLY whole)
    if epoch.count == 0:
        raise PointCloudError("no points to convert", source)
    if Path(source).suffix.lower() == ".ply":
        write_copc(out, read_points(source))
        n = epoch.count
    else:
        n = convert_to_copc(source, out, progress=progress)
    progress("done", 1.0)
    return {"path": str(out), "points": n, "seconds": round(time.perf_counter() - t, 2)}
