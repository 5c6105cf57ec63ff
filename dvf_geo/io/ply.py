"""PLY point cloud reading and writing (ASCII and binary, vertex element only)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pyproj import CRS

from ..atomic import atomic_path
from ..errors import PointCloudError
from .cloud import PointCloud

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_COLOUR = (("red", "green", "blue"), ("r", "g", "b"),
           ("diffuse_red", "diffuse_green", "diffuse_blue"))
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


def _parse_header(fh, path: Path) -> tuple[str, int, list[tuple[str, str]], int, CRS | None]:
    if fh.readline().strip() != b"ply":
        raise PointCloudError("not a PLY file (no 'ply' magic)", path)
    fmt, crs, elements = None, None, []
    while True:
        line = fh.readline()
        if not line:
            raise PointCloudError("truncated PLY header (no end_header)", path)
        words = line.decode("ascii", "replace").split()
        if not words:
            continue
        key = words[0]
        if key == "end_header":
            break
        if key == "format" and len(words) >= 2:
            fmt = words[1]
        elif key == "comment" and len(words) >= 3 and words[1] == "crs":
            try:
                crs = CRS.from_user_input(" ".join(words[2:]))
            except Exception:
                raise PointCloudError(f"unknown CRS in PLY comment: {' '.join(words[2:])}",
                                      path) from None
        elif key == "element" and len(words) == 3:
            elements.append([words[1], int(words[2]), []])
        elif key == "property" and elements:
            if words[1] == "list":
                elements[-1][2].append(("list", words[-1]))
            elif len(words) == 3 and words[1] in _TYPES:
                elements[-1][2].append((words[2], _TYPES[words[1]]))
            else:
                raise PointCloudError(f"bad PLY property line: {line.strip().decode()}", path)
    if fmt not in _FORMATS:
        raise PointCloudError(f"unknown PLY format {fmt!r}", path)
    vertex = [e for e in elements if e[0] == "vertex"]
    if not vertex:
        raise PointCloudError("PLY file has no vertex element", path)
    if elements[0][0] != "vertex":
        raise PointCloudError("PLY vertex element must come first", path)
    name, count, props = vertex[0]
    if any(t == "list" for t, _ in props):
        raise PointCloudError("PLY vertex element with list properties is not supported", path)
    return fmt, count, props, fh.tell(), crs


def read_ply(path: Path) -> PointCloud:
    """Read the vertices of a PLY file into a :class:`PointCloud`.

    Recognised properties: x, y, z; red/green/blue (also r/g/b, diffuse_*); intensity
    (or scalar_intensity); classification (or scalar_classification). Others are kept in
    ``dims``. A ``comment crs <EPSG:code or WKT>`` line sets the CRS.
    """
    try:
        with open(path, "rb") as fh:
            fmt, count, props, start, crs = _parse_header(fh, path)
            order = _FORMATS[fmt]
            if order is None:
                dtype = np.dtype([(n, t) for n, t in props])
                rows = np.loadtxt(fh, dtype=np.float64, ndmin=2, max_rows=count)
                if rows.shape != (count, len(props)):
                    raise PointCloudError(f"truncated: {len(rows)} of {count} vertices", path)
                data = np.empty(count, dtype=dtype)
                for i, (n, _) in enumerate(props):
                    data[n] = rows[:, i]
            else:
                dtype = np.dtype([(n, order + t) for n, t in props])
                data = np.fromfile(fh, dtype=dtype, count=count)
                if len(data) != count:
                    raise PointCloudError(f"truncated: {len(data)} of {count} vertices", path)
    except PointCloudError:
        raise
    except (OSError, ValueError) as exc:
        raise PointCloudError(f"not a readable PLY file ({exc})", path) from None
    names = list(data.dtype.names)
    if not {"x", "y", "z"} <= set(names):
        raise PointCloudError("PLY vertices lack x, y or z", path)
    xyz = np.column_stack([data[c].astype(np.float64) for c in "xyz"])
    used = {"x", "y", "z"}
    rgb, rgb_max = None, 255
    for triple in _COLOUR:
        if set(triple) <= set(names):
            raw = np.column_stack([data[c] for c in triple])
            if raw.dtype.kind == "f":
                rgb_max = 255 if raw.max(initial=0) > 1.0 else 1
            else:
                rgb_max = int(np.iinfo(raw.dtype).max)
            rgb = (raw.astype(np.float64) / rgb_max).astype(np.float32)
            used |= set(triple)
            break
    picked = {}
    for key, alts in (("intensity", ("intensity", "scalar_intensity")),
                      ("classification", ("classification", "scalar_classification"))):
        hit = next((a for a in alts if a in names), None)
        if hit:
            picked[key] = data[hit]
            used.add(hit)
    dims = {n: np.ascontiguousarray(data[n]) for n in names if n not in used}
    return PointCloud(
        xyz=xyz, rgb=rgb,
        intensity=picked["intensity"].astype(np.uint16) if "intensity" in picked else None,
        classification=picked["classification"].astype(np.uint8)
        if "classification" in picked else None,
        dims=dims, crs=crs, rgb_max=255 if rgb_max == 1 else rgb_max, path=path)


def write_ply(path: str | os.PathLike, cloud: PointCloud,
              extra: dict[str, np.ndarray] | None = None) -> Path:
    """Write a cloud as binary little-endian PLY (float64 x, y, z), atomically."""
    path = Path(path)
    cols: list[tuple[str, np.ndarray]] = [(c, cloud.xyz[:, i]) for i, c in enumerate("xyz")]
    if cloud.rgb is not None:
        raw = np.rint(np.clip(cloud.rgb, 0, 1) * 255).astype(np.uint8)
        cols += [(c, raw[:, i]) for i, c in enumerate(("red", "green", "blue"))]
    if cloud.intensity is not None:
        cols.append(("intensity", cloud.intensity))
    if cloud.classification is not None:
        cols.append(("classification", cloud.classification))
    cols += [(k, v) for k, v in {**cloud.dims, **(extra or {})}.items() if np.ndim(v) == 1]
    inverse = {v: k for k, v in _TYPES.items()}
    dtype = np.dtype([(n, "<" + np.asarray(a).dtype.str[1:]) for n, a in cols])
    data = np.empty(len(cloud), dtype=dtype)
    for n, a in cols:
        data[n] = a
    lines = ["ply", "format binary_little_endian 1.0", "comment written by dvf-geo"]
    if cloud.crs is not None:
        auth = cloud.crs.to_authority()
        lines.append(f"comment crs {':'.join(auth) if auth else cloud.crs.to_wkt()}")
    lines.append(f"element vertex {len(cloud)}")
    for n, _ in cols:
        kind = inverse.get(dtype[n].str[1:])
        if kind is None:
            raise PointCloudError(f"dimension {n!r} of type {dtype[n]} cannot be stored in PLY",
                                  path)
        lines.append(f"property {kind} {n}")
    lines.append("end_header")
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(("\n".join(lines) + "\n").encode("ascii"))
        data.tofile(fh)
    return path
