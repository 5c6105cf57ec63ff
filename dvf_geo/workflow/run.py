"""``dvfgeo run``: estimate a displacement field and write the run's products."""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
from pathlib import Path

import numpy as np

from .. import __version__
from ..atomic import (check_free_space, output_faults, prepare_out_dir, run_lock,
                      staged_products, write_json)
from ..baselines import c2c_displacements, m3c2, piecewise_icp_displacements
from ..config import RunConfig
from ..dimensions import (FREE_VARIANCE, UNCERTAINTY_DESCRIPTIONS, packed_covariance,
                          uncertainty_dimensions)
from ..engine import Imagery
from ..engine.beside import allowed
from ..errors import InputError
from ..products.gis import write_gpkg
from ..products.laz import write_dvf
from ..progress import silent
from ..resolution import mean_resolution, spatial_coverage
from ..timing import Timer
from .cluster import execute
from .epochs import load_epochs, open_epochs
from .memory import parse_size, plan_memory, tile_bytes
from .merge import GPKG_COLUMNS, merge
from .records import versions
from .tasks import Frame, ImageFolders, fingerprint, plan

PRODUCTS = ("displacements.laz", "displacements.gpkg", "run.json", "displacements.copc.laz")
#: Disk space per source point of the tile results and products (measured: 145 B of tile
#: results, 83 B of LAZ and 144 B of GeoPackage on the medium scene) and of a COPC copy.
PRODUCT_BYTES, COPC_BYTES = 400, 100
#: Most points in displacements.gpkg's point layer (more are thinned on a voxel grid).
GPKG_MAX_POINTS = 200_000
METHODS = ("dvf", "c2c", "m3c2", "piecewise-icp")
_IMAGE_OPTIONS = ("source_images", "source_cameras", "target_images", "target_cameras")


def _imagery(images: dict, cfg: RunConfig, samples: dict, log) -> tuple[Imagery | None, str, dict]:
    """Load and check both epochs' images; the mode in force and what run.json records."""
    from ..camera import image_fov_points_count
    from ..engine.views import load_image_set
    from ..matchers import make_matcher

    given = {k: v for k, v in images.items() if v is not None}
    if given and len(given) < 4:
        missing = ", ".join("--" + k.replace("_", "-") for k in _IMAGE_OPTIONS if k not in given)
        raise InputError(f"images need both epochs' images and cameras; missing {missing}")
    mode = cfg.mode or ("fusion" if given else "3d")
    if mode == "3d" or not given:
        if mode != "3d":
            raise InputError(f"mode {mode} needs --source-images, --source-cameras, "
                             "--target-images and --target-cameras")
        return None, mode, {}
    record: dict = {}
    sets = {}
    for epoch in ("source", "target"):
        iset = load_image_set(given[f"{epoch}_images"], given[f"{epoch}_cameras"])
        counts = image_fov_points_count(samples[epoch](), iset.model)
        blind = [iset.model.images[i].name for i, c in counts.items() if c == 0]
        if blind:
            log(f"{given[f'{epoch}_cameras']}: {len(blind)} image(s) see no point of the "
                f"{epoch} cloud and are ignored ({', '.join(blind[:3])}"
                f"{', ...' if len(blind) > 3 else ''})")
        record[epoch] = iset.to_dict() | {"images_seeing_no_point": blind}
        if len(blind) == len(counts):
            if mode == "2d":
                raise InputError(f"no camera sees any point of the {epoch} cloud",
                                 given[f"{epoch}_cameras"])
            reason = f"no camera of the {epoch} epoch sees any point of its cloud"
            log(f"{given[f'{epoch}_cameras']}: {reason}; falling back to 3d mode")
            return None, "3d", record | {"fallback": reason}
        sets[epoch] = iset
    ic = cfg.images
    matcher = make_matcher(ic.matcher, weights=ic.weights, max_keypoints=ic.max_keypoints,
                           threads=ic.threads)
    return Imagery(sets["source"], sets["target"], matcher), mode, record


def _baseline(method: str, src: np.ndarray, tgt: np.ndarray, cfg: RunConfig
              ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A baseline's vectors and its uncertainty dimensions (contracts.md).

    m3c2 gives a rank-1 vector: its distance along the normal with py4dgeo's LoD95 (the
    registration error in it); c2c and piecewise-icp give no uncertainty (NaN, rank 0).
    """
    n = len(src)
    cov6, normal = np.full((n, 6), np.nan), np.full((n, 3), np.nan)
    nd, nvar = np.full(n, np.nan), np.full(n, np.nan)
    if method == "c2c":
        d = c2c_displacements(src, tgt, cfg.max_displacement)
    elif method == "piecewise-icp":
        d = piecewise_icp_displacements(src, tgt, cfg.piecewise_icp)
    elif method == "m3c2":
        mc = cfg.m3c2 if cfg.registration_error == 0 else \
            dataclasses.replace(cfg.m3c2, reg_error=cfg.registration_error)
        nd, lod, normal = m3c2(src, tgt, mc, cfg.max_displacement)
        normal = np.array(normal)
        d = nd[:, None] * normal
        nvar = (lod / 1.96) ** 2
        cov = FREE_VARIANCE * (np.eye(3) - np.einsum("ni,nj->nij", normal, normal)) \
            + nvar[:, None, None] * np.einsum("ni,nj->nij", normal, normal)
        cov6 = packed_covariance(cov)
    else:
        raise ValueError(f"unknown method {method!r}")
    reg = cfg.registration_error if method != "m3c2" else 0.0    # already in M3C2's LoD
    return d, uncertainty_dimensions(d, cov6, normal, nd, nvar, reg)


def run(source: str | os.PathLike, target: str | os.PathLike, out: str | os.PathLike,
        cfg: RunConfig | None = None, method: str = "dvf", overwrite: bool = False,
        progress=silent, log=print, source_images=None, source_cameras=None,
        target_images=None, target_cameras=None, workers: int | None = None,
        scheduler: str | None = None, worker_memory: str = "auto", copc: bool = False,
        memory: str = "auto", gpkg: bool = True, frame: Frame | None = None,
        prepared: str | os.PathLike | None = None) -> dict:
    """Estimate the displacement field from ``source`` to ``target`` into ``out``.

    Parameters
    ----------
    source, target
        The two epochs (LAS/LAZ/COPC/PLY). COPC files are read tile by tile through their
        octree; other files are streamed once per tile.
    out
        Output folder (``displacements.laz``, ``displacements.gpkg``, ``run.json``).
    cfg
        Run configuration (defaults: :class:`RunConfig`).
    method
        ``dvf`` (the fusion method's engine) or a baseline in :data:`METHODS`.
    overwrite
        Replace existing products (and drop stored tile results).
    progress
        Callback ``progress(stage, fraction)``.
    log
        Callback for warnings (one line each).
    source_images, source_cameras, target_images, target_cameras
        Folders of each epoch's images and COLMAP text model (modes fusion and 2d).
    workers, scheduler, worker_memory
        Run the tiles on a local Dask cluster of ``workers`` processes (each limited to
        ``worker_memory``) or on the Dask scheduler at ``scheduler``; in this process
        when both are None.
    copc
        Also write ``displacements.copc.laz``, a COPC copy of the field (streamed from
        ``displacements.laz``).
    memory
        Memory budget of the run, all processes together (e.g. ``"8GB"``; ``"auto"``: a
        share of the machine's memory; see :mod:`.memory`).
    gpkg
        Write ``displacements.gpkg`` (False: a series' pairs, whose fields only the series
        reads).
    frame, prepared
        A voxel grid shared with other runs, and a folder that keeps the epochs prepared
        on it (:mod:`.prepared`): a series' pairs prepare each epoch once.

    Returns
    -------
    dict
        The content of ``run.json``.
    """
    cfg = cfg or RunConfig()
    budget = parse_size(memory, "--memory")
    worker_limit = parse_size(worker_memory, "--worker-memory")
    prepare_out_dir(out, PRODUCTS, overwrite, create=False)
    if method != "dvf":
        return _run_baseline(source, target, out, cfg, method, overwrite, progress)
    timer = Timer()
    progress("read", 0.0)
    with timer.stage("read"):
        src, tgt = open_epochs(source, target, cfg.max_displacement)
        folders = dict(zip(_IMAGE_OPTIONS, (source_images, source_cameras, target_images,
                                            target_cameras)))
        samples = {"source": lambda: src.sample(20_000), "target": lambda: tgt.sample(20_000)}
        imagery, mode, image_record = _imagery(folders, cfg, samples, log)
    with run_lock(out):           # one run at a time per output folder
        out = prepare_out_dir(out, PRODUCTS, overwrite, keep=True)
        work = out / ".tiles"
        if overwrite:
            shutil.rmtree(work, ignore_errors=True)
        work.mkdir(parents=True, exist_ok=True)
        fp = fingerprint(src, tgt, cfg, mode, imagery, frame)
        progress("tiling", 0.01)
        with timer.stage("tiling"):
            images = ImageFolders(**{k: str(v) for k, v in folders.items()}) \
                if imagery is not None else None
            tasks, context = plan(src, tgt, cfg, mode, images, work, fp, frame,
                                  None if prepared is None else str(prepared))
            pixels = max((c.width * c.height for s in (imagery.source, imagery.target)
                          for c in s.model.cameras.values()), default=0) if imagery else 0
            here = workers is None and scheduler is None     # tiles in this process
            mem = plan_memory([tile_bytes(a, b, pixels) for a, b in context], budget,
                              workers if scheduler is None else None, worker_limit, log,
                              [tile_bytes(a, b, pixels, True) for a, b in context]
                              if here else None)
            check_free_space(out, src.count * (PRODUCT_BYTES + COPC_BYTES * copc) + 2**24)
        for epoch in (src, tgt):
            if len(tasks) > 1 and not epoch.copc:
                log(f"{epoch.path}: not COPC, so each of the {len(tasks)} tiles streams the whole "
                    "file; convert it once with dvfgeo prepare for bounded reads")
        records: dict[int, dict] = {}
        manifest = {"fingerprint": fp, "tiles": records}

        def done(task, rec):
            records[task.tile.index] = rec
            if rec.get("status") == "skipped":
                log(f"tile {task.tile.index}: skipped ({rec['reason']})")
            elif rec.get("status") == "failed":
                log(f"tile {task.tile.index}: failed, its points get no estimate ({rec['error']})")
            write_json(work / "manifest.json", manifest)

        t0 = time.perf_counter()
        # a full disk, a read-only or removed folder; no helper where it does not fit
        with output_faults(out), allowed(mem.helper or not here):
            execution = execute(tasks, done, lambda s, f: progress(s, 0.03 + 0.85 * f), log,
                                mem.workers if scheduler is None else None, scheduler,
                                mem.worker_limit or "auto")
        execution["memory"] = mem.to_dict()
        timer.stages["tiles_wall"] = time.perf_counter() - t0
        if execution["failed"] == len(tasks):
            first = next(iter(records.values()))
            raise InputError(f"every tile failed; the first: {first.get('error')}", source)
        for rec in records.values():              # time per stage, summed over tiles
            for k, v in rec.get("timings_s", {}).items():
                if k not in ("total", "read"):
                    timer.add(k, v)
        progress("write", 0.9)
        with output_faults(out), staged_products(out, PRODUCTS) as stage:
            with timer.stage("write"):
                counts = merge(tasks, records, stage, GPKG_MAX_POINTS,
                               lambda s, f: progress(s, 0.9 + 0.09 * f), log, gpkg)
                if copc:
                    from ..io.copc import prepare_copc

                    progress("write COPC copy", 0.99)
                    prepare_copc(stage / "displacements.laz", stage / "displacements.copc.laz",
                                 True)
            tiles = [{**t.tile.to_dict(), **records[t.tile.index]} for t in tasks]
            layers = counts.pop("gpkg")
            info = {
                **_header(source, target, cfg, method, mode, image_record, timer),
                "execution": execution,
                "counts": {"source_points": counts["source_points"], "target_points": tgt.count,
                           "estimated_points": counts["estimated_points"],
                           "normal_points": counts["normal_points"],
                           "per_level": counts["per_level"],
                           "tiles": len(tasks), "tiles_failed": execution["failed"]},
                "mean_resolution_m": counts["mean_resolution_m"],
                "coverage": counts["coverage"],
                "normal_coverage": counts["normal_coverage"],
                "tiles": tiles,
                "gpkg": _gpkg_record(layers) if layers else None,
                "frame": frame.to_dict() if frame is not None else None,
            }
            write_json(stage / "run.json", info)
        progress("done", 1.0)
        return info


def _header(source, target, cfg: RunConfig, method: str, mode: str | None, images: dict,
            timer: Timer) -> dict:
    """What every run.json starts with: versions, method, inputs, configuration, timings."""
    return {"dvf_geo": __version__, "method": method, "mode": mode, "images": images,
            "inputs": {"source": str(source), "target": str(target)},
            "config": cfg.to_dict(), "versions": versions(), "timings_s": timer.to_dict()}


def _gpkg_record(gpkg: dict) -> dict:
    return {k: gpkg[k] for k in ("points", "estimated_points", "voxel_size_m", "arrows",
                                 "arrow_spacing_m", "normal_points", "styles")}


def _run_baseline(source, target, out, cfg: RunConfig, method: str, overwrite: bool,
                  progress) -> dict:
    """A baseline method on the whole epochs in memory (they are not tiled)."""
    timer = Timer()
    progress("read", 0.0)
    with timer.stage("read"):
        src, tgt = load_epochs(source, target, cfg.max_displacement)
    with run_lock(out):
        out = prepare_out_dir(out, PRODUCTS, overwrite, keep=True)
        with output_faults(out), staged_products(out, PRODUCTS) as stage:
            return _write_baseline(source, target, stage, cfg, method, progress, src, tgt,
                                   timer)


def _write_baseline(source, target, out: Path, cfg: RunConfig, method: str, progress, src,
                    tgt, timer: Timer) -> dict:
    """Run a baseline on the loaded epochs and write its products into ``out``."""
    progress(method, 0.2)
    with timer.stage(method):
        d, unc = _baseline(method, src.xyz, tgt.xyz, cfg)
    level = np.where(np.isfinite(d).all(axis=1), 1, 0).astype(np.uint8)
    progress("write", 0.92)
    with timer.stage("write"):
        write_dvf(out / "displacements.laz", src, d, level, unc, UNCERTAINTY_DESCRIPTIONS)
        columns = {GPKG_COLUMNS[n]: v for n, v in unc.items() if n in GPKG_COLUMNS}
        gpkg = write_gpkg(out / "displacements.gpkg", src, d, level, columns, GPKG_MAX_POINTS)
    res = mean_resolution(src.xyz, 200_000)
    valid = level > 0
    info = {
        **_header(source, target, cfg, method, None, {}, timer),
        "counts": {"source_points": len(src), "target_points": len(tgt),
                   "estimated_points": int(valid.sum()),
                   "normal_points": int(np.isfinite(unc["DVFNormalDistance"]).sum()),
                   "per_level": {str(k): int((level == k).sum()) for k in (1, 2, 3)}},
        "mean_resolution_m": res,
        "coverage": spatial_coverage(src.xyz, valid, res),
        "normal_coverage": spatial_coverage(src.xyz, np.isfinite(unc["DVFNormalDistance"]), res),
        "tiles": [],
        "gpkg": _gpkg_record(gpkg),
    }
    write_json(out / "run.json", info)
    progress("done", 1.0)
    return info
