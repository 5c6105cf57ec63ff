"""Stage options of the built-in PDAL executor: names, types, PDAL's defaults, coercion.

Every stage the executor implements is listed in :data:`STAGES` with its options and the
defaults of PDAL's documentation (pdal.io/stages). Values are coerced as PDAL does: a
number may be given as a JSON number or as a string (``"mean_k": "12"``), a boolean as
``true``/``"true"``.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..io import PointCloud

REQUIRED = object()  # marks an option without default

#: Options every stage accepts (PDAL's common stage options) and which the executor ignores.
COMMON = {"type": ("str", None), "tag": ("str", None), "inputs": ("inputs", None),
          "user_data": ("any", None), "log": ("str", None)}

_WRITER = {"filename": ("str", REQUIRED), "a_srs": ("srs", None), "forward": ("list", ()),
           "extra_dims": ("str", ""), "scale_x": ("scale", None), "scale_y": ("scale", None),
           "scale_z": ("scale", None), "offset_x": ("scale", None),
           "offset_y": ("scale", None), "offset_z": ("scale", None),
           "software_id": ("str", None), "system_id": ("str", None),
           "creation_doy": ("int", None), "creation_year": ("int", None),
           "filesource_id": ("int", 0), "global_encoding": ("int", 0),
           "project_id": ("str", None)}
_READER = {"filename": ("str", REQUIRED), "override_srs": ("srs", None),
           "default_srs": ("srs", None), "spatialreference": ("srs", None),
           "count": ("int", None), "threads": ("int", None)}

#: stage type -> {option: (kind, PDAL default)}
STAGES: dict[str, dict[str, tuple[str, Any]]] = {
    "readers.las": _READER | {"start": ("int", 0), "nosrs": ("bool", False),
                              "use_eb_vlr": ("bool", False), "fix_dims": ("bool", True),
                              "extra_dims": ("str", "")},
    "readers.copc": _READER | {"bounds": ("bounds", None), "nosrs": ("bool", False)},
    "filters.outlier": {"method": ("str", "statistical"), "mean_k": ("int", 8),
                        "multiplier": ("float", 2.0), "radius": ("float", 1.0),
                        "min_k": ("int", 2), "class": ("int", 7)},
    "filters.range": {"limits": ("str", REQUIRED)},
    "filters.smrf": {"cell": ("float", 1.0), "slope": ("float", 0.15),
                     "threshold": ("float", 0.5), "window": ("float", 18.0),
                     "scalar": ("float", 1.25), "cut": ("float", 0.0),
                     "returns": ("list", ("last", "only")), "ignore": ("str", ""),
                     "classbits": ("str", "")},
    "filters.crop": {"bounds": ("bounds_list", REQUIRED), "outside": ("bool", False)},
    "filters.transformation": {"matrix": ("matrix", REQUIRED), "invert": ("bool", False)},
    "filters.reprojection": {"in_srs": ("srs", None), "out_srs": ("srs", REQUIRED),
                             "error_on_failure": ("bool", False)},
    "filters.splitter": {"length": ("float", 1000.0), "origin_x": ("float", None),
                         "origin_y": ("float", None), "buffer": ("float", 0.0)},
    "writers.las": _WRITER | {"compression": ("str", None), "minor_version": ("int", 4)},
    "writers.copc": _WRITER | {"threads": ("int", 10)},
}

#: Options PDAL has but the built-in executor does not implement (a clear error instead).
UNSUPPORTED = {
    "filters.crop": {"polygon", "point", "distance", "ogr", "a_srs"},
    "filters.smrf": {"dir"},
    "filters.reprojection": {"in_axis_ordering", "out_axis_ordering", "in_coord_epoch",
                             "out_coord_epoch"},
    "writers.las": {"dataformat_id", "vlrs", "pdal_metadata", "discard_high_return_numbers"},
    "writers.copc": {"vlrs", "pdal_metadata", "enhanced_srs_vlrs"},
    "*": {"where", "where_merge", "option_file"},
}


def supported_stages() -> list[str]:
    """Return the stage types the built-in executor runs, sorted."""
    return sorted(STAGES)


def _fail(stage: str, name: str, want: str, value: Any) -> ConfigError:
    return ConfigError(f"{stage}: option {name!r} must be {want}, got {value!r}")


def _number(stage: str, name: str, value: Any, integer: bool) -> float | int:
    if isinstance(value, bool):
        raise _fail(stage, name, "an integer" if integer else "a number", value)
    try:
        if integer:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError
            return int(str(value).strip()) if isinstance(value, str) else int(value)
        out = float(value)
    except (TypeError, ValueError):
        raise _fail(stage, name, "an integer" if integer else "a number", value) from None
    if not np.isfinite(out):
        raise _fail(stage, name, "a finite number", value)
    return out


def parse_bounds(text: Any, stage: str = "bounds", name: str = "bounds"
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Parse PDAL bounds ``([xmin, xmax], [ymin, ymax][, [zmin, zmax]])``.

    Returns
    -------
    (lo, hi)
        Corners of length 2 or 3.
    """
    if not isinstance(text, str):
        raise _fail(stage, name, "a string '([xmin, xmax], [ymin, ymax])'", text)
    pairs = re.findall(r"\[\s*([^\[\],]+?)\s*,\s*([^\[\],]+?)\s*\]", text)
    squeezed = re.sub(r"\s", "", text)
    if len(pairs) not in (2, 3) or not (squeezed.startswith("(") and squeezed.endswith(")")):
        raise _fail(stage, name, "'([xmin, xmax], [ymin, ymax])' or with [zmin, zmax]", text)
    try:
        arr = np.array([[float(a), float(b)] for a, b in pairs])
    except ValueError:
        raise _fail(stage, name, "bounds of numbers", text) from None
    if np.any(arr[:, 0] > arr[:, 1]):
        raise _fail(stage, name, "bounds with min <= max", text)
    return arr[:, 0], arr[:, 1]


def coerce(stage: str, name: str, kind: str, value: Any) -> Any:
    """Convert an option value to the kind the stage needs; ConfigError if impossible."""
    if value is None:
        return None
    if kind == "any":
        return value
    if kind == "str" or kind == "srs":
        if isinstance(value, (dict, list, bool)):
            raise _fail(stage, name, "a string", value)
        return str(value)
    if kind == "int":
        return _number(stage, name, value, True)
    if kind == "float":
        return _number(stage, name, value, False)
    if kind == "scale":
        return "auto" if str(value).strip().lower() == "auto" else _number(stage, name, value,
                                                                          False)
    if kind == "bool":
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in ("true", "1"):
            return True
        if text in ("false", "0"):
            return False
        raise _fail(stage, name, "true or false", value)
    if kind == "list":
        items = value if isinstance(value, list) else str(value).split(",")
        return tuple(str(v).strip().lower() for v in items if str(v).strip())
    if kind == "inputs":
        items = value if isinstance(value, list) else [value]
        if not all(isinstance(v, str) for v in items):
            raise _fail(stage, name, "a tag or a list of tags", value)
        return tuple(items)
    if kind == "bounds":
        return parse_bounds(value, stage, name)
    if kind == "bounds_list":
        items = value if isinstance(value, list) else [value]
        return [parse_bounds(v, stage, name) for v in items]
    if kind == "matrix":
        items = value.split() if isinstance(value, str) else value
        try:
            m = np.array([float(v) for v in items], dtype=np.float64)
        except (TypeError, ValueError):
            raise _fail(stage, name, "16 whitespace-separated numbers", value) from None
        if m.size != 16:
            raise _fail(stage, name, f"16 numbers (row-major 4x4), not {m.size}", value)
        return m.reshape(4, 4)
    raise AssertionError(kind)


def resolve(stage: str, given: dict[str, Any]) -> dict[str, Any]:
    """Check a stage's options and return all of them with PDAL's defaults filled in.

    Raises
    ------
    ConfigError
        An unknown or unsupported option, a wrong type or a missing required option.
    """
    spec = STAGES[stage]
    out: dict[str, Any] = {}
    for name, value in given.items():
        if name in COMMON:
            continue
        if name not in spec:
            if name in UNSUPPORTED.get(stage, set()) | UNSUPPORTED["*"]:
                raise ConfigError(f"{stage}: option {name!r} is not supported by the built-in "
                                  "executor (install the PDAL Python bindings to use it)")
            raise ConfigError(f"{stage}: unknown option {name!r} (options: "
                              f"{', '.join(sorted(spec))})")
        out[name] = coerce(stage, name, spec[name][0], value)
    for name, (kind, default) in spec.items():
        if name not in out or out[name] is None:
            if default is REQUIRED:
                raise ConfigError(f"{stage}: option {name!r} is required")
            out.setdefault(name, None)
            if out[name] is None:
                out[name] = default
    return out


# ---------------------------------------------------------------- dimensions by PDAL name

_STANDARD = {"x": 0, "y": 1, "z": 2}


def _norm(name: str) -> str:
    return name.replace("_", "").lower()


def dimension(cloud: PointCloud, name: str) -> np.ndarray:
    """Values of a dimension by its PDAL name (``Z``, ``Classification``, ``ReturnNumber``).

    PDAL's CamelCase names are matched to the cloud's names without case or underscores
    (``ReturnNumber`` is ``return_number``, ``GpsTime`` is ``gps_time``). A missing
    ``Classification`` reads as zeros, as in a LAS file.
    """
    key = _norm(name)
    if key in _STANDARD:
        return cloud.xyz[:, _STANDARD[key]]
    if key == "classification":
        return (cloud.classification if cloud.classification is not None
                else np.zeros(len(cloud), np.uint8))
    if key == "intensity" and cloud.intensity is not None:
        return cloud.intensity
    if key in ("red", "green", "blue") and cloud.rgb is not None:
        col = ("red", "green", "blue").index(key)
        return np.rint(cloud.rgb[:, col].astype(np.float64) * cloud.rgb_max)
    if name in cloud.dims:
        return cloud.dims[name]
    for k, v in cloud.dims.items():
        if _norm(k) == key:
            return v
    raise ConfigError(f"dimension {name!r} not found in the point cloud")
