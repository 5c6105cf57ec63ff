"""LAS, LAZ and COPC reading and writing (laspy + lazrs)."""

from __future__ import annotations

import os
from pathlib import Path

import laspy
import numpy as np
from pyproj import CRS

from ..atomic import atomic_path
from ..errors import PointCloudError
from .cloud import DimensionMeta, PointCloud, in_bounds

_CORE = {"X", "Y", "Z", "red", "green", "blue", "intensity", "classification"}
_CHUNK = 2_000_000


def _is_copc(header: laspy.LasHeader) -> bool:
    return any(v.user_id == "copc" and v.record_id == 1 for v in header.vlrs)


def _crs_of(header: laspy.LasHeader, path: Path) -> CRS | None:
    try:
        return header.parse_crs()
    except Exception as exc:  # laspy raises pyproj or its own errors for a bad CRS VLR
        raise PointCloudError(f"unreadable CRS in the header ({exc})", path) from None


def _to_cloud(points: laspy.ScaleAwarePointRecord, header: laspy.LasHeader,
              crs: CRS | None, path: Path) -> PointCloud:
    """The points as a :class:`PointCloud`; a corrupt dimension record is a one-line
    :class:`PointCloudError` (laspy raises what its parser meets)."""
    try:
        return _convert(points, header, crs, path)
    except PointCloudError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise PointCloudError(f"unreadable point dimensions ({_short(exc)})", path) from None


def _convert(points: laspy.ScaleAwarePointRecord, header: laspy.LasHeader,
             crs: CRS | None, path: Path) -> PointCloud:
    fmt = header.point_format
    names = list(fmt.dimension_names)
    xyz = np.column_stack([np.asarray(points.x, dtype=np.float64),
                           np.asarray(points.y, dtype=np.float64),
                           np.asarray(points.z, dtype=np.float64)])
    rgb, rgb_max = None, 65535
    if "red" in names:
        raw = np.column_stack([np.asarray(points[c]) for c in ("red", "green", "blue")])
        # Many writers store 8-bit colours in the 16-bit fields: detect it per file.
        rgb_max = 255 if raw.size and raw.max() <= 255 else 65535
        rgb = (raw.astype(np.float32) / rgb_max).astype(np.float32)
    dims = {n: np.array(points[n]) for n in names if n not in _CORE}
    meta = {d.name: DimensionMeta(d.description or "",
                                  None if d.no_data is None else float(np.ravel(d.no_data)[0]))
            for d in fmt.extra_dimensions}
    return PointCloud(
        xyz=xyz, rgb=rgb,
        intensity=np.array(points["intensity"], dtype=np.uint16) if "intensity" in names else None,
        classification=np.array(points["classification"], dtype=np.uint8)
        if "classification" in names else None,
        dims=dims, dim_meta=meta, crs=crs, scale=np.array(header.scales, dtype=np.float64),
        offset=np.array(header.offsets, dtype=np.float64), rgb_max=rgb_max,
        point_format=fmt.id, path=path)


#: Bytes of a VLR's and an EVLR's own header.
_VLR_HEADER, _EVLR_HEADER = 54, 60


def check_header(path: Path) -> None:
    """Refuse a file whose LAS header cannot be right before a reader trusts it: no
    ``LASF`` signature, a point data offset beyond the file, or more (E)VLRs than fit (a
    reader would loop over billions of them)."""
    import struct

    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(375)
    if len(head) < 227:
        raise PointCloudError(f"too short for a LAS header ({len(head)} bytes)", path)
    if head[:4] != b"LASF":
        raise PointCloudError("not a LAS/LAZ file (no LASF signature)", path)
    header_size, offset, n_vlrs = struct.unpack_from("<HII", head, 94)
    if offset > size or header_size > offset:
        raise PointCloudError(f"the header puts the point data at byte {offset}, the file "
                              f"has {size}", path)
    if n_vlrs * _VLR_HEADER > offset - header_size:
        raise PointCloudError(f"the header announces {n_vlrs} VLRs, more than fit before "
                              "the point data", path)
    if head[25] >= 4 and len(head) >= 247:
        start, n_evlrs = struct.unpack_from("<QI", head, 235)
        if n_evlrs and (start > size or n_evlrs * _EVLR_HEADER > size - start):
            raise PointCloudError(f"the header announces {n_evlrs} EVLRs, more than fit in "
                                  "the file", path)


def read_las(path: Path, bounds: tuple[np.ndarray, np.ndarray] | None = None) -> PointCloud:
    """Read a LAS, LAZ or COPC file.

    Parameters
    ----------
    path
        The file.
    bounds
        Optional (min, max) corners, 2-D (x, y) or 3-D; only points inside are returned.
        COPC files are queried through their octree, others are streamed in chunks.

    Returns
    -------
    PointCloud
    """
    check_header(path)
    try:
        with laspy.open(path) as reader:
            header = reader.header
            crs = _crs_of(header, path)
            expected = header.point_count
            if bounds is not None and _is_copc(header):
                return _read_copc(path, header, crs, bounds)
            records, got = [], 0
            for chunk in reader.chunk_iterator(_CHUNK):
                got += len(chunk)
                if bounds is not None:
                    keep = in_bounds(np.column_stack([chunk.x, chunk.y, chunk.z]), bounds)
                    chunk = chunk[keep]
                records.append(chunk)
    except PointCloudError:
        raise
    except Exception as exc:  # laspy/lazrs raise many unrelated types for corrupt files
        raise PointCloudError(f"not a readable LAS/LAZ file ({_short(exc)})", path) from None
    if got != expected:
        raise PointCloudError(f"truncated: the header announces {expected} points, "
                              f"the file holds {got}", path)
    if not records:
        records = [laspy.ScaleAwarePointRecord.zeros(0, header=header)]
    points = records[0] if len(records) == 1 else _concat(records, header)
    return _to_cloud(points, header, crs, path)


def _concat(records: list, header: laspy.LasHeader) -> laspy.ScaleAwarePointRecord:
    array = np.concatenate([r.array for r in records])
    return laspy.ScaleAwarePointRecord(array, header.point_format, header.scales, header.offsets)


def _read_copc(path: Path, header: laspy.LasHeader, crs: CRS | None,
               bounds: tuple[np.ndarray, np.ndarray]) -> PointCloud:
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
    # the octree cannot be asked for infinite bounds: its own box holds every point
    k = len(lo)
    lo = np.where(np.isfinite(lo), lo, np.asarray(header.mins)[:k] - 1.0)
    hi = np.where(np.isfinite(hi), hi, np.asarray(header.maxs)[:k] + 1.0)
    with laspy.CopcReader.open(str(path)) as copc:
        points = copc.query(bounds=laspy.Bounds(mins=lo, maxs=hi))
    # The octree returns whole nodes: crop to the exact bounds.
    keep = in_bounds(np.column_stack([points.x, points.y, points.z]), (lo, hi))
    return _to_cloud(points[keep], header, crs, path)


def _short(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) < 160 else text[:157] + "..."


def _output_format(cloud: PointCloud) -> int:
    if "nir" in cloud.dims:
        return 8
    return 7 if cloud.rgb is not None else 6


def _header(cloud: PointCloud, extra: dict[str, np.dtype], descriptions: dict[str, str],
            path: Path) -> laspy.LasHeader:
    """A LAS 1.4 header for ``cloud`` plus the extra dimensions ``extra`` (name: dtype)."""
    header = laspy.LasHeader(version="1.4", point_format=_output_format(cloud))
    header.scales = cloud.scale
    header.offsets = cloud.offset
    standard = set(header.point_format.dimension_names)
    params = []
    for name, arr in cloud.dims.items():
        if name in cloud.dim_meta and name not in standard and name not in extra:
            meta = cloud.dim_meta[name]
            params.append(laspy.ExtraBytesParams(name, arr.dtype, description=meta.description))
    for name, dtype in extra.items():
        if name in standard:
            raise PointCloudError(f"extra dimension {name!r} clashes with an existing one", path)
        params.append(laspy.ExtraBytesParams(name, np.dtype(dtype),
                                             description=descriptions.get(name, "")[:31]))
    if params:
        header.add_extra_dims(params)
    if cloud.crs is not None:
        header.add_crs(cloud.crs)
    return header


def _record(header: laspy.LasHeader, cloud: PointCloud,
            extra: dict[str, np.ndarray]) -> laspy.ScaleAwarePointRecord:
    """The points of ``cloud`` and the ``extra`` values as a record of ``header``'s format."""
    rec = laspy.ScaleAwarePointRecord.zeros(len(cloud), header=header)
    rec.x, rec.y, rec.z = cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2]
    if cloud.rgb is not None:
        raw = np.rint(np.clip(cloud.rgb, 0, 1) * cloud.rgb_max).astype(np.uint16)
        rec.red, rec.green, rec.blue = raw[:, 0], raw[:, 1], raw[:, 2]
    if cloud.intensity is not None:
        rec.intensity = cloud.intensity
    if cloud.classification is not None:
        rec.classification = cloud.classification
    names = set(header.point_format.dimension_names)
    for name, arr in cloud.dims.items():
        if name in extra:
            continue
        if name in names:
            rec[name] = arr
        elif name == "scan_angle_rank":  # LAS <= 1.3 degrees -> 1.4 units of 0.006 degrees
            rec["scan_angle"] = np.rint(arr.astype(np.float64) / 0.006).astype(np.int16)
    for name, arr in extra.items():
        if len(arr) != len(cloud):
            raise ValueError(f"extra dimension {name!r} has {len(arr)} values for {len(cloud)}")
        rec[name] = arr
    return rec


def write_las(path: str | os.PathLike, cloud: PointCloud,
              extra: dict[str, np.ndarray] | None = None,
              descriptions: dict[str, str] | None = None) -> Path:
    """Write a cloud as LAS 1.4 (LAZ when the name ends in ``.laz``), atomically.

    The input's scale, offset, CRS, standard dimensions and extra-bytes dimensions are
    kept; ``extra`` adds scalar extra-bytes dimensions (their dtype is kept, e.g.
    float64 with NaN for "no value") and replaces the cloud's own of the same name.

    Parameters
    ----------
    path
        Output file; written under a temporary name and renamed when complete.
    cloud
        The points.
    extra
        Additional per-point dimensions by name.
    descriptions
        Descriptions of the ``extra`` dimensions.

    Returns
    -------
    Path
        The written file.
    """
    extra = extra or {}
    with LasStreamWriter(path, cloud, {k: np.asarray(v).dtype for k, v in extra.items()},
                         descriptions) as writer:
        writer.write(cloud, extra)
    return Path(path)


class LasStreamWriter:
    """Write LAS/LAZ 1.4 chunk by chunk under a temporary name; rename on a clean close.

    Parameters
    ----------
    path
        Output file (LAZ when it ends in ``.laz``).
    template
        A cloud (any number of points) giving the format, scale, offset, CRS and own
        dimensions; every written chunk must share them.
    extra
        Extra dimensions added to each point: name to dtype.
    descriptions
        Their descriptions.
    """

    def __init__(self, path: str | os.PathLike, template: PointCloud,
                 extra: dict[str, np.dtype] | None = None,
                 descriptions: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.header = _header(template, dict(extra or {}), descriptions or {}, self.path)
        self._atomic = atomic_path(self.path)
        self._tmp = self._atomic.__enter__()
        self._stream = open(self._tmp, "wb")
        # a stream, not the path: laspy decides compression from a path's extension, and
        # the temporary name does not end in .laz
        self._writer = laspy.open(self._stream, mode="w", header=self.header, closefd=False,
                                  do_compress=self.path.suffix.lower() == ".laz")
        self.count = 0

    def write(self, cloud: PointCloud, extra: dict[str, np.ndarray]) -> None:
        """Append the points of ``cloud`` with their ``extra`` values."""
        _check_quantisation(cloud, self.path)
        if len(cloud):
            self._writer.write_points(_record(self.header, cloud, extra))
            self.count += len(cloud)

    def __enter__(self) -> "LasStreamWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self._writer.close()
        finally:
            self._stream.close()
        if exc_type is None:
            self._atomic.__exit__(None, None, None)
        else:
            self._atomic.__exit__(exc_type, exc, tb)


def _check_quantisation(cloud: PointCloud, path: Path) -> None:
    if len(cloud) == 0:
        return
    if not np.isfinite(cloud.xyz).all():
        raise PointCloudError("coordinates contain NaN or Inf", path)
    q = (cloud.xyz - cloud.offset) / cloud.scale
    if np.abs(q).max() >= 2**31 - 1:
        raise PointCloudError("coordinates do not fit the LAS scale/offset", path)
