"""Run a PDAL pipeline JSON: with the PDAL Python bindings when present, else built in.

The built-in executor runs exactly the stages of :data:`dvf_geo.pdal.options.STAGES`
(those of the shipped ``pdal_pipelines/``). Pipelines are a list of stages or
``{"pipeline": [...]}``; a string is a file name whose reader or writer is inferred from
the extension as PDAL does (the last element is a writer, the others readers). A stage
without ``inputs`` takes the readers read since the previous filter, or the previous
stage. Every output is written under a temporary name and renamed when all are complete.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pyproj import CRS

from ..errors import ConfigError, InputError, OutputExistsError
from ..io import PointCloud, read_points, write_points
from .options import STAGES, resolve, supported_stages
from .stages import FILTERS

_TYPES = {"int8": np.int8, "int16": np.int16, "int32": np.int32, "int64": np.int64,
          "uint8": np.uint8, "uint16": np.uint16, "uint32": np.uint32, "uint64": np.uint64,
          "float": np.float32, "float32": np.float32, "double": np.float64,
          "float64": np.float64}


@dataclass
class Stage:
    """One stage of a pipeline: its type, options, tag and input tags."""

    type: str
    options: dict[str, Any]
    tag: str
    inputs: list[str] = field(default_factory=list)


# ---------------------------------------------------------------- parsing


def _infer(filename: str, writer: bool) -> str:
    name = filename.lower()
    kind = "copc" if name.endswith(".copc.laz") else (
        "las" if name.endswith((".las", ".laz")) else None)
    if kind is None:
        raise ConfigError(f"cannot infer a {'writer' if writer else 'reader'} for "
                          f"{filename!r} (supported: .las, .laz, .copc.laz)")
    return f"{'writers' if writer else 'readers'}.{kind}"


def load_pipeline(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read a pipeline JSON file and return its list of stage objects (strings expanded)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("pipeline file not found", path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"not valid JSON ({exc})", path) from None
    return normalise(doc, path)


def normalise(doc: Any, path: str | os.PathLike | None = None) -> list[dict[str, Any]]:
    """Return the stage objects of a pipeline document (list or ``{"pipeline": [...]}``)."""
    items = doc.get("pipeline") if isinstance(doc, dict) else doc
    if not isinstance(items, list) or not items:
        raise ConfigError("a pipeline is a non-empty list of stages or {\"pipeline\": [...]}",
                          path)
    out = []
    for i, item in enumerate(items):
        last = i == len(items) - 1 and len(items) > 1
        if isinstance(item, str):
            item = {"type": _infer(item, last), "filename": item}
        elif not isinstance(item, dict):
            raise ConfigError(f"stage {i + 1} is neither a file name nor an object", path)
        else:
            item = dict(item)
            if "type" not in item:
                if "filename" not in item:
                    raise ConfigError(f"stage {i + 1} has neither 'type' nor 'filename'", path)
                item["type"] = _infer(str(item["filename"]), last)
        out.append(item)
    return out


def apply_overrides(stages: list[dict[str, Any]], sets: list[str] | tuple[str, ...]) -> None:
    """Apply ``stage.option=value`` overrides (PDAL's ``--readers.las.filename=x`` and
    ``--stage.<tag>.<option>=x``) to every matching stage, in place."""
    for text in sets:
        key, sep, value = text.lstrip("-").partition("=")
        parts = key.split(".")
        if not sep or len(parts) < 3 or not all(parts):
            raise ConfigError(f"invalid --set {text!r} (expected stage.option=value, e.g. "
                              "readers.las.filename=in.laz or stage.TAG.option=value)")
        target, option = ".".join(parts[:-1]), parts[-1]
        by_tag = parts[0] == "stage" and len(parts) == 3
        hits = [s for s in stages if (s.get("tag") == parts[1] if by_tag
                                      else s["type"] == target)]
        if not hits:
            raise ConfigError(f"--set {text!r}: no stage {target!r} in the pipeline")
        for s in hits:
            s[option] = value


def build(items: list[dict[str, Any]]) -> list[Stage]:
    """Check every stage and option and connect the stages (tags and inputs)."""
    stages: list[Stage] = []
    tags: set[str] = set()
    pending: list[str] = []
    for i, item in enumerate(items):
        kind = str(item["type"])
        if kind not in STAGES:
            raise ConfigError(f"unknown stage {kind!r}; the built-in executor supports: "
                              f"{', '.join(supported_stages())}")
        tag = str(item.get("tag") or f"{kind}{i + 1}")
        if tag in tags:
            raise ConfigError(f"duplicate stage tag {tag!r}")
        opts = resolve(kind, item)
        explicit = item.get("inputs")
        if kind.startswith("readers."):
            if explicit:
                raise ConfigError(f"{kind}: a reader takes no 'inputs'")
            inputs: list[str] = []
        elif explicit:
            inputs = [explicit] if isinstance(explicit, str) else list(explicit)
            for name in inputs:
                if name not in tags:
                    raise ConfigError(f"{kind}: input {name!r} is not the tag of an earlier "
                                      "stage")
        else:
            if not pending:
                raise ConfigError(f"{kind}: no input (the pipeline must start with a reader)")
            inputs = list(pending)
        stages.append(Stage(kind, opts, tag, inputs))
        tags.add(tag)
        pending = pending + [tag] if kind.startswith("readers.") and (
            not stages[:-1] or stages[-2].type.startswith("readers.")) else [tag]
    return stages


# ---------------------------------------------------------------- readers and writers


def _read(stage: Stage) -> PointCloud:
    o = stage.options
    if o["override_srs"] and o["default_srs"]:
        raise ConfigError(f"{stage.type}: 'override_srs' and 'default_srs' are exclusive")
    cloud = read_points(o["filename"], o.get("bounds"))
    if o.get("start") or o["count"] is not None:
        start = o.get("start") or 0
        stop = None if o["count"] is None else start + o["count"]
        cloud = cloud.subset(np.arange(len(cloud))[start:stop])
    srs = o["override_srs"] or o["spatialreference"]
    if o.get("nosrs"):
        cloud = replace(cloud, crs=None)
    if srs or (o["default_srs"] and cloud.crs is None):
        cloud = replace(cloud, crs=_crs(stage, srs or o["default_srs"]))
    return cloud


def _crs(stage: Stage, text: str) -> CRS:
    try:
        return CRS.from_user_input(text)
    except Exception as exc:  # pyproj.exceptions.CRSError
        raise ConfigError(f"{stage.type}: invalid spatial reference {text!r} ({exc})") from None


def merge(views: list[PointCloud]) -> PointCloud:
    """Concatenate point views (dimensions present in all of them are kept)."""
    if len(views) == 1:
        return views[0]
    first = views[0]
    cat = lambda name: (None if any(getattr(v, name) is None for v in views)  # noqa: E731
                        else np.concatenate([getattr(v, name) for v in views]))
    common = set.intersection(*(set(v.dims) for v in views))
    return replace(first, xyz=np.concatenate([v.xyz for v in views]), rgb=cat("rgb"),
                   intensity=cat("intensity"), classification=cat("classification"),
                   dims={k: np.concatenate([v.dims[k] for v in views]) for k in first.dims
                         if k in common},
                   dim_meta={k: m for k, m in first.dim_meta.items() if k in common})


def _quantisation(stage: Stage, cloud: PointCloud) -> tuple[np.ndarray, np.ndarray]:
    o, fwd = stage.options, set(stage.options["forward"])
    scale = cloud.scale.copy() if fwd & {"all", "scale"} else np.full(3, 0.01)
    offset = cloud.offset.copy() if fwd & {"all", "offset"} else np.zeros(3)
    lo, hi = cloud.bounds() if len(cloud) else (np.zeros(3), np.zeros(3))
    for a, axis in enumerate("xyz"):
        for key in (f"scale_{axis}", f"offset_{axis}"):
            if fwd & {key}:
                (scale if key[0] == "s" else offset)[a] = (
                    cloud.scale[a] if key[0] == "s" else cloud.offset[a])
        if o[f"offset_{axis}"] is not None:
            offset[a] = lo[a] if o[f"offset_{axis}"] == "auto" else o[f"offset_{axis}"]
        if o[f"scale_{axis}"] is not None:
            span = max(abs(hi[a] - offset[a]), abs(lo[a] - offset[a]))
            scale[a] = ((span / (2**31 - 2) or 0.01) if o[f"scale_{axis}"] == "auto"
                        else o[f"scale_{axis}"])
    if np.any(scale <= 0):
        raise ConfigError(f"{stage.type}: scales must be > 0")
    return scale, offset


def _prepare(stage: Stage, cloud: PointCloud
             ) -> tuple[PointCloud, dict[str, np.ndarray], dict[str, str]]:
    """Apply a writer's a_srs, scale/offset and extra_dims; return the cloud, the extra
    dimensions to write and their descriptions."""
    o = stage.options
    scale, offset = _quantisation(stage, cloud)
    cloud = replace(cloud, scale=scale, offset=offset)
    if o["a_srs"]:
        cloud = replace(cloud, crs=_crs(stage, o["a_srs"]))
    spec = o["extra_dims"].strip()
    extra: dict[str, np.ndarray] = {}
    notes = {k: m.description for k, m in cloud.dim_meta.items()}
    if spec.lower() == "all":
        return cloud, extra, {}
    for item in filter(None, (s.strip() for s in spec.split(","))):
        name, sep, typ = (t.strip() for t in item.partition("="))
        dtype = _TYPES.get(typ.lower().removesuffix("_t"))
        if not sep or not name or dtype is None:
            raise ConfigError(f"{stage.type}: invalid extra_dims item {item!r} (expected "
                              f"Name=type, type one of {', '.join(_TYPES)})")
        if name not in cloud.dims:
            raise ConfigError(f"{stage.type}: extra dimension {name!r} not found in the "
                              "point cloud")
        extra[name] = cloud.dims[name].astype(dtype)
    # PDAL writes no extra-bytes dimension that extra_dims does not name
    dims = {k: v for k, v in cloud.dims.items() if k not in cloud.dim_meta}
    return replace(cloud, dims=dims, dim_meta={}), extra, {k: notes.get(k, "") for k in extra}


def _write(stage: Stage, cloud: PointCloud, path: Path) -> None:
    o = stage.options
    if stage.type == "writers.copc":
        from ..io.copc import write_copc

        cloud, extra, _ = _prepare(stage, cloud)
        if extra:
            raise ConfigError("writers.copc: extra_dims is not supported by the built-in "
                              "executor (only the standard dimensions are written)")
        write_copc(path, cloud)
        return
    if o["minor_version"] != 4:
        raise ConfigError("writers.las: the built-in executor writes LAS 1.4 only "
                          "(minor_version 4)")
    comp = o["compression"]
    if comp is not None:
        want = str(comp).strip().lower() in ("true", "lazperf", "laszip")
        if want != o["filename"].lower().endswith(".laz"):
            raise ConfigError("writers.las: 'compression' must match the file name "
                              "(.laz compressed, .las not)")
    cloud, extra, notes = _prepare(stage, cloud)
    write_points(path, cloud, extra, notes)


def _outputs(stage: Stage, views: list[PointCloud]) -> list[tuple[Path, PointCloud]]:
    name = stage.options["filename"]
    if "#" in name and stage.type == "writers.las":
        return [(Path(name.replace("#", str(i + 1), 1)), v) for i, v in enumerate(views)]
    return [(Path(name), merge(views))]


# ---------------------------------------------------------------- running


def _builtin(stages: list[Stage], overwrite: bool, log: Callable[[str], None]
             ) -> list[dict[str, Any]]:
    for s in stages:
        if s.type.startswith("writers.") and "#" not in s.options["filename"]:
            _check_free(Path(s.options["filename"]), overwrite)
    results: dict[str, list[PointCloud]] = {}
    pending: list[tuple[Path, Path, int]] = []
    try:
        for s in stages:
            views = [v for tag in s.inputs for v in results[tag]]
            if s.type.startswith("readers."):
                views = [_read(s)]
            elif s.type in FILTERS:
                views = [out for v in views for out in FILTERS[s.type](v, s.options)]
            else:
                for path, cloud in _outputs(s, views):
                    _check_free(path, overwrite)
                    if not path.parent.is_dir():
                        raise InputError("output folder does not exist", path.parent)
                    tmp = path.with_name(f".{path.name}.{os.getpid()}.part{path.suffix}")
                    if path.name.lower().endswith(".copc.laz"):
                        tmp = path.with_name(f".{path.name[:-9]}.{os.getpid()}.part.copc.laz")
                    pending.append((tmp, path, len(cloud)))
                    _write(s, cloud, tmp)
            results[s.tag] = views
            log(f"{s.tag}: {sum(len(v) for v in views)} points in {len(views)} view(s)")
        for tmp, path, _ in pending:
            os.replace(tmp, path)
    finally:
        for tmp, _, _ in pending:
            tmp.unlink(missing_ok=True)
    return [{"filename": str(p), "points": n} for _, p, n in pending]


def _check_free(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise OutputExistsError("output exists (use --overwrite to replace it)", path)


def _point_count(path: Path) -> int:
    """Points in a written LAS/LAZ/COPC file, from its header."""
    import laspy

    with laspy.open(path) as f:
        return int(f.header.point_count)


def _with_pdal(items: list[dict[str, Any]], overwrite: bool) -> list[dict[str, Any]]:
    """Run with PDAL's bindings; every output is written under a temporary name first.

    A writer's ``#`` template (one file per view, numbered from 1 by PDAL) writes into a
    private folder beside its outputs; the files move out when the pipeline succeeded.
    """
    import pdal  # the PDAL Python bindings

    renames: list[tuple[Path, Path]] = []       # (temporary file, output)
    folders: list[tuple[Path, Path]] = []       # (temporary folder, output folder)
    for item in items:
        if str(item["type"]).startswith("writers."):
            path = Path(str(item["filename"]))
            if not path.parent.is_dir():
                raise InputError("output folder does not exist", path.parent)
            if "#" in path.name:
                tmp = path.parent / f".{os.getpid()}.part.{len(folders)}"
                folders.append((tmp, path.parent))
                tmp.mkdir()
                item["filename"] = str(tmp / path.name)
            else:
                _check_free(path, overwrite)
                tmp = path.with_name(f".{os.getpid()}.part.{path.name}")
                renames.append((tmp, path))
                item["filename"] = str(tmp)
    try:
        pdal.Pipeline(json.dumps({"pipeline": items})).execute()
        for tmp, parent in folders:
            made = sorted(tmp.iterdir(), key=lambda f: (len(f.name), f.name))   # 2 before 10
            renames += [(f, parent / f.name) for f in made]
        for _, path in renames:
            _check_free(path, overwrite)
        for tmp, path in renames:
            os.replace(tmp, path)
    finally:
        for tmp, _ in renames:
            tmp.unlink(missing_ok=True)
        for tmp, _ in folders:
            shutil.rmtree(tmp, ignore_errors=True)
    return [{"filename": str(p), "points": _point_count(p)} for _, p in renames]


def run_pipeline(path: str | os.PathLike, sets: list[str] | tuple[str, ...] = (),
                 overwrite: bool = False, engine: str = "auto",
                 log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run a PDAL pipeline JSON file.

    Parameters
    ----------
    path
        The pipeline file.
    sets
        Option overrides ``stage.option=value`` (PDAL's command-line names).
    overwrite
        Replace existing outputs (otherwise an existing output is an error).
    engine
        ``"auto"`` (PDAL's Python bindings when importable, else built in), ``"pdal"`` or
        ``"builtin"``.
    log
        Receives one line per stage (built-in executor).

    Returns
    -------
    dict
        ``engine`` and ``outputs`` (file name and point count of each written file).
    """
    items = load_pipeline(path)
    apply_overrides(items, sets)
    if engine not in ("auto", "pdal", "builtin"):
        raise ConfigError(f"unknown engine {engine!r}")
    if engine != "builtin":
        try:
            import pdal  # noqa: F401
        except ImportError:
            if engine == "pdal":
                raise ConfigError("the PDAL Python bindings are not installed") from None
        else:
            return {"engine": "pdal", "outputs": _with_pdal(items, overwrite)}
    stages = build(items)
    return {"engine": "builtin", "outputs": _builtin(stages, overwrite, log or (lambda m: None))}
