"""``dvfgeo series``: the displacement history of a slope over many epochs.

Every pair of the series (:func:`.trajectories.series_pairs`: E0 to each later epoch, and
each epoch to the next) is one ``dvfgeo run`` into ``OUT/pairs/E{a}-E{b}``: a resumable unit.
A pair whose inputs and configuration are unchanged is read back, not recomputed; a pair
that was interrupted resumes its finished tiles. Then every point of E0 gets its pairs'
observations (a consecutive pair's field is looked up where the point is at that pair's
first epoch), and :func:`.trajectories.adjust` combines them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .. import __version__
from ..atomic import (
    atomic_path,
    output_faults,
    prepare_out_dir,
    run_lock,
    staged_products,
    write_json,
)
from ..config import RunConfig
from ..dimensions import COVARIANCE_NAMES, DETERMINED_LIMIT, stored_covariance, trace_below
from ..engine.beside import Beside, allowed, helper, in_two_lanes
from ..errors import InputError
from ..io import read_points
from ..io.stream import EpochFile
from ..io.table import iso
from ..linalg import eigvalsh3
from ..products.compare import compare, read_stations
from ..products.evaluate import match_points
from ..products.series import SeriesField, write_series_gpkg, write_series_laz
from ..products.series_report import write_series_report
from ..progress import silent
from ..resolution import RESOLUTION_SAMPLE, mean_resolution
from ..timing import Timer
from .memory import budget_bytes, check_series_memory, parse_size, tile_bytes
from .records import versions
from .prepared import keep_only
from .run import PRODUCTS as PAIR_PRODUCTS
from .run import run
from .series_inputs import Epoch, Series
from .tasks import Frame
from .trajectories import (
    adjust,
    estimate_components,
    fill_free,
    local_factor,
    observation,
    scale,
    series_pairs,
)

PRODUCTS = ("series.laz", "series.gpkg", "report.html", "series.json")
#: Where a series keeps its epochs prepared on its frame (:mod:`.prepared`).
PREPARED = ".prepared"
#: A consecutive pair's field is looked up within this many of its epoch's mean resolutions.
LOOKUP_RESOLUTIONS = 2.0


def pair_name(a: int, b: int) -> str:
    return f"E{a}-E{b}"


def _stamp(path: Path | None) -> list:
    """What identifies a file or folder's content cheaply: its path, sizes and times."""
    if path is None:
        return []
    path = Path(path).resolve()
    files = sorted(path.iterdir()) if path.is_dir() else [path]
    return [str(path)] + [(f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in files
                          if f.is_file()]


def _pair_key(a: Epoch, b: Epoch, cfg: RunConfig, frame: Frame) -> str:
    parts = [_stamp(e.file) + _stamp(e.images) + _stamp(e.cameras) for e in (a, b)]
    text = json.dumps([parts, cfg.to_dict(), frame.to_dict(), __version__], sort_keys=True,
                      default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _pair_config(a: Epoch, b: Epoch, cfg: RunConfig, log) -> tuple[RunConfig, bool]:
    """The pair's configuration and whether it uses images (both epochs must have them)."""
    images = a.images is not None and b.images is not None
    if not images and cfg.mode in ("fusion", "2d"):
        log(f"{(b if a.images is not None else a).file}: no images; its pairs run in 3d mode")
        return dataclasses.replace(cfg, mode="3d"), False
    return cfg, images


def series_frame(reference: np.ndarray, cfg: RunConfig) -> Frame:
    """The voxel grid of all pairs of a series, from the reference epoch's points alone (so
    epochs appended or left out keep it): its voxel edge from their mean resolution, its
    corner the maximum displacement below them (a point that lies below it takes its
    pair's tiles off the shared grid, correct but prepared anew)."""
    lo = reference.min(axis=0) if len(reference) else np.zeros(3)
    res = mean_resolution(reference - lo, RESOLUTION_SAMPLE, cfg.seed) \
        if len(reference) > 1 else 1.0
    return Frame(tuple(float(x) for x in np.floor(lo - cfg.margin)),
                 cfg.sampling.voxel_factor * res)


def _pair_state(epochs: tuple[Epoch, ...], a: int, b: int, out: Path, cfg: RunConfig,
                frame: Frame, log):
    """The pair's configuration, whether it uses images, its folder, its key, whether it
    finished and whether it finished with that key."""
    pcfg, images = _pair_config(epochs[a], epochs[b], cfg, log)
    folder = out / "pairs" / pair_name(a, b)
    key = _pair_key(epochs[a], epochs[b], pcfg, frame)
    try:
        same = json.loads((folder / "pair.json").read_text())["key"] == key
    except (OSError, ValueError, KeyError, TypeError):
        same = False
    return pcfg, images, folder, key, (folder / "run.json").is_file(), same


def _record(a: int, b: int, out: Path, folder: Path, status: str, info: dict) -> dict:
    return {"pair": [a, b], "name": pair_name(a, b), "folder": str(folder.relative_to(out)),
            "status": status, "total_s": info["timings_s"]["total"],
            "mean_resolution_m": info["mean_resolution_m"], "mode": info["mode"]}


def reused_pair(epochs: tuple[Epoch, ...], a: int, b: int, out: Path, cfg: RunConfig,
                frame: Frame, log) -> dict | None:
    """The record of the pair (a, b) where it finished with the same inputs,
    configuration, frame and dvf-geo version (it is read back, not run; what its
    configuration says goes to ``log``), else None (and nothing logged)."""
    said: list[str] = []
    *_, folder, _, done, same = _pair_state(epochs, a, b, out, cfg, frame, said.append)
    if not (done and same):
        return None
    for line in said:
        log(line)
    return _record(a, b, out, folder, "reused", json.loads((folder / "run.json").read_text()))


def run_pair(epochs: tuple[Epoch, ...], a: int, b: int, out: Path, cfg: RunConfig,
             frame: Frame, log, progress, **execution) -> dict:
    """Run the pair (a, b) into ``out/pairs/E{a}-E{b}`` on the series' ``frame`` (its
    epochs prepared once, in ``out/.prepared``), or reuse it (:func:`reused_pair`); its
    record."""
    ea, eb = epochs[a], epochs[b]
    pcfg, images, folder, key, done, same = _pair_state(epochs, a, b, out, cfg, frame, log)
    if done and same:
        return _record(a, b, out, folder, "reused",
                       json.loads((folder / "run.json").read_text()))
    if not done:                 # a kill while products were moved: drop the partial ones
        for p in PAIR_PRODUCTS:
            (folder / p).unlink(missing_ok=True)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / "pair.json", {"key": key, "pair": [a, b], "source": str(ea.file),
                                      "target": str(eb.file)})
    img = {} if not images else {"source_images": ea.images, "source_cameras": ea.cameras,
                                 "target_images": eb.images, "target_cameras": eb.cameras}
    info = run(ea.file, eb.file, folder, pcfg, overwrite=done and not same,
               progress=progress, log=log, gpkg=False, frame=frame,
               prepared=out / PREPARED, **img, **execution)
    # what the series reads of the pair, cached now: where two pairs run at once, this
    # one's process would otherwise wait for the other's
    _pair_points(folder)
    return _record(a, b, out, folder, "computed", info)


def _pair_beside(epochs: tuple[Epoch, ...], a: int, b: int, out: Path, cfg: RunConfig,
                 frame: Frame, memory: str) -> tuple[dict, list[str]]:
    """:func:`run_pair` in the helper process: its record and the lines it logged."""
    lines: list[str] = []
    return run_pair(epochs, a, b, out, cfg, frame, lines.append, silent, memory=memory), lines


def _two_fit(epochs: tuple[Epoch, ...], pairs: list[tuple[int, int]], budget: int) -> bool:
    """Whether any two of ``pairs`` estimated at once (each in one process) fit the budget:
    each pair's estimate as one tile of its whole epochs (an upper bound on its tiles';
    images are not counted: a pair that does not fit its half fails before any work and
    runs again alone)."""
    counts = {i: EpochFile.open(epochs[i].file).count for pair in pairs for i in pair}
    need = sorted((tile_bytes(counts[a], counts[b]) for a, b in pairs), reverse=True)
    return sum(need[:2]) <= budget


def _keep_prepared(out: Path, last: dict) -> None:
    """Keep of the prepared epochs those of the last direct pair (``last``: its record):
    the pairs of an epoch appended next start from the reference epoch and the last."""
    try:
        info = json.loads((out / last["folder"] / "run.json").read_text())
    except (OSError, ValueError):
        return                                        # not known: keep them all
    keep_only(out / PREPARED, {name for t in info.get("tiles", [])
                               for name in t.get("prepared_epochs", {}).get("used", [])})


def _log_stderr(message: str) -> None:
    """A Dask worker's log: one line on its standard error."""
    print(f"dvfgeo: {message}", file=sys.stderr, flush=True)


def _run_pairs_here(order: list[tuple[int, int]], epochs: tuple[Epoch, ...], out: Path,
                    cfg: RunConfig, frame: Frame, log, progress, workers: int | None,
                    scheduler: str | None, worker_memory: str, memory: str
                    ) -> tuple[dict, dict]:
    """Run the pairs in this process (their tiles here, or on Dask where asked for one
    pair), in two lanes where the engine's helper process is free and any two fit the
    budget (:func:`.beside.in_two_lanes`: each pair then in one process, in half the
    budget; an epoch that both lanes prepare is prepared by whichever comes first, the
    other waits for it). Their records and how."""
    records = {(a, b): r for a, b in order
               if (r := reused_pair(epochs, a, b, out, cfg, frame, log)) is not None}
    todo = [p for p in order if p not in records]
    budget = budget_bytes(parse_size(memory, "--memory"))
    half = str(budget // 2)                 # each pair's share where two run at once

    def here(pair: tuple[int, int], share: str) -> None:
        k = sum(p in records for p in todo)       # finished in either lane
        sub = (lambda s, f: progress(f"pair {pair_name(*pair)}: {s}",
                                     0.9 * (k + f) / len(todo)))
        records[pair] = run_pair(epochs, *pair, out, cfg, frame, log, sub, workers=workers,
                                 scheduler=scheduler, worker_memory=worker_memory,
                                 memory=share)

    def away(pair: tuple[int, int]) -> Beside:
        return Beside(_pair_beside, epochs, *pair, out, cfg, frame, half)

    def took(pair: tuple[int, int], answer) -> None:
        records[pair], lines = answer
        for line in lines:
            log(line)

    together, alone = 1, todo
    if len(todo) >= 2 and workers is None and scheduler is None \
            and _two_fit(epochs, todo, budget) and helper() is not None:
        alone, remote = in_two_lanes(todo, lambda pair: here(pair, half), away, took)
        together = 2 if remote else 1
    for pair in alone:                   # one by one: without a helper, or not in a half
        here(pair, memory)
    return records, {"executor": "local", "pairs_in_parallel": together}


def run_pairs(order: list[tuple[int, int]], epochs: tuple[Epoch, ...], out: Path,
              cfg: RunConfig, frame: Frame, log, progress, workers: int | None,
              scheduler: str | None, worker_memory: str, memory: str) -> tuple[dict, dict]:
    """Run (or reuse) every pair: in this process, one after another (each pair's tiles
    in this process), or as Dask tasks on a local cluster of ``workers`` processes or on
    ``scheduler`` (each pair's tiles then run in its worker). Their records and how."""
    if (workers is None or workers < 2) and scheduler is None or len(order) == 1:
        return _run_pairs_here(order, epochs, out, cfg, frame, log, progress, workers,
                               scheduler, worker_memory, memory)
    from dask.distributed import as_completed

    from .cluster import connect

    budget = budget_bytes(parse_size(memory, "--memory"))
    limit = parse_size(worker_memory, "--worker-memory")
    if scheduler is None:
        limit = min(limit or budget // workers, budget // workers)
    client, cluster = connect(workers, scheduler, str(limit))
    try:
        n = len(client.scheduler_info()["workers"])
        share = str(limit) if limit else "auto"
        futures = {client.submit(run_pair, epochs, a, b, out, cfg, frame, _log_stderr, silent,
                                 memory=share, key=f"dvfgeo-pair-{pair_name(a, b)}",
                                 pure=False): (a, b) for a, b in order}
        records = {}
        for k, fut in enumerate(as_completed(list(futures))):
            records[futures[fut]] = fut.result()
            progress(f"pairs ({k + 1} of {len(order)} done)", 0.9 * (k + 1) / len(order))
            fut.release()
        return records, {"executor": "dask", "scheduler": scheduler or "local",
                         "pairs_in_parallel": n}
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@dataclasses.dataclass
class PairField:
    """A pair's field as read back: points, observations and the source normals."""

    xyz: np.ndarray
    d: np.ndarray
    cov: np.ndarray
    normal: np.ndarray
    vector: np.ndarray          #: the run's own vectors (NaN where none)
    distance: np.ndarray        #: the run's own normal distances and their LoD95
    lod: np.ndarray


#: What a series reads of a pair's ``displacements.laz``, kept beside it in
#: :data:`PAIR_CACHE` (an appended epoch then decompresses only its own two pairs).
PAIR_DIMS = ("DisplacementX", "DisplacementY", "DisplacementZ", *COVARIANCE_NAMES,
             "DVFNormalX", "DVFNormalY", "DVFNormalZ", "DVFNormalDistance", "DVFNormalLoD95")
PAIR_CACHE = "series_read.npz"


def _pair_points(folder: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A pair's points and :data:`PAIR_DIMS`, from the cache where it belongs to this very
    ``displacements.laz`` (its size and time), else from the file (and cached; a damaged
    or stale cache is read past and replaced, a read-only folder keeps none)."""
    laz, cache = folder / "displacements.laz", folder / PAIR_CACHE
    st = laz.stat()
    stamp = np.array([st.st_size, st.st_mtime_ns], np.int64)
    try:
        with np.load(cache) as z:
            if np.array_equal(z["stamp"], stamp):
                return z["xyz"], {k: z[k] for k in PAIR_DIMS}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        pass
    cloud = read_points(laz)
    dims = {k: cloud.dims[k] for k in PAIR_DIMS}
    try:
        with atomic_path(cache) as tmp, open(tmp, "wb") as f:
            np.savez(f, stamp=stamp, xyz=cloud.xyz, **dims)
    except OSError:
        pass
    return cloud.xyz, dims


def read_pair(folder: Path) -> PairField:
    """The observations of a pair's ``displacements.laz`` (see :func:`.observation`)."""
    xyz, dims = _pair_points(folder)
    vector = np.column_stack([dims[f"Displacement{c}"] for c in "XYZ"]).astype(np.float64)
    cov = stored_covariance(dims)
    normal = np.column_stack([dims[f"DVFNormal{c}"] for c in "XYZ"]).astype(np.float64)
    nd = dims["DVFNormalDistance"].astype(np.float64)
    nvar = (dims["DVFNormalLoD95"].astype(np.float64) / 1.96) ** 2
    d, cov = observation(vector, cov, normal, nd, nvar)
    return PairField(xyz, d, cov, normal, vector, nd, dims["DVFNormalLoD95"])


def _on_reference(field: PairField, xyz0: np.ndarray) -> np.ndarray:
    """Index of each reference point in a direct pair's points (-1: missing)."""
    if len(field.xyz) == len(xyz0) and np.allclose(field.xyz, xyz0, atol=1e-6, rtol=0):
        return np.arange(len(xyz0))
    return match_points(field.xyz, xyz0, 1e-3)


def _take(field: PairField, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ok = idx >= 0
    d, cov = np.full((len(idx), 3), np.nan), np.full((len(idx), 3, 3), np.nan)
    d[ok], cov[ok] = field.d[idx[ok]], field.cov[idx[ok]]
    return d, cov


def observations(out: Path, records: dict, xyz0: np.ndarray, n: int):
    """Every reference point's observation of every pair: (N, m, 3), (N, m, 3, 3), the
    reference normals, the direct pairs' own vectors (N, n, 3), normal distances and their
    LoD95 (N, n) and the share of points each consecutive pair reached."""
    pairs = series_pairs(n + 1)
    N = len(xyz0)
    d, cov = np.full((N, len(pairs), 3), np.nan), np.full((N, len(pairs), 3, 3), np.nan)
    normal, direct = None, np.full((N, n, 3), np.nan)
    distance, lod = np.full((N, n), np.nan), np.full((N, n), np.nan)
    pos = xyz0.copy()              # each point's position at the previous epoch
    reached = {}
    for i in range(1, n + 1):
        p = pairs.index((0, i))
        field = read_pair(out / records[(0, i)]["folder"])
        idx = _on_reference(field, xyz0)
        d[:, p], cov[:, p] = _take(field, idx)
        at = idx[idx >= 0]
        direct[idx >= 0, i - 1] = field.vector[at]
        distance[idx >= 0, i - 1], lod[idx >= 0, i - 1] = field.distance[at], field.lod[at]
        if normal is None:
            normal = np.full((N, 3), np.nan)
            normal[idx >= 0] = field.normal[at]
        if i >= 2:
            q = pairs.index((i - 1, i))
            step = read_pair(out / records[(i - 1, i)]["folder"])
            radius = LOOKUP_RESOLUTIONS * records[(i - 1, i)]["mean_resolution_m"]
            d[:, q], cov[:, q] = _take(step, match_points(step.xyz, pos, radius))
            reached[pair_name(i - 1, i)] = float(np.mean(np.isfinite(d[:, q]).all(1)))
            chained = pos + np.where(_full(d[:, q], cov[:, q])[:, None], d[:, q], 0.0)
        else:
            chained = pos
        known = _full(d[:, p], cov[:, p])
        pos = np.where(known[:, None], xyz0 + d[:, p], chained)
    return pairs, d, cov, normal, direct, (distance, lod), reached


def _full(d: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Observations that determine all three directions."""
    ok = np.isfinite(d).all(1) & np.isfinite(cov).all((1, 2))
    out = ok & trace_below(cov, DETERMINED_LIMIT)
    look = ok & ~out
    if look.any():
        out[look] = eigvalsh3(cov[look])[:, -1] < DETERMINED_LIMIT
    return out


def series(spec: Series, out, cfg: RunConfig | None = None, overwrite: bool = False,
           progress=silent, log=print, workers: int | None = None,
           scheduler: str | None = None, worker_memory: str = "auto",
           memory: str = "auto", stations: str | os.PathLike | None = None) -> dict:
    """Estimate the displacement history of the epochs of ``spec`` into ``out``.

    Returns the content of ``series.json``. ``overwrite`` replaces the series' products;
    pairs are recomputed only where their inputs, configuration or dvf-geo version changed
    (so an epoch appended to a series costs its two new pairs). With ``workers`` (2 or
    more) or ``scheduler`` the pairs run as Dask tasks (:func:`run_pairs`); ``memory`` is
    the budget of all of them together.
    """
    cfg = cfg or RunConfig()
    epochs, n = spec.epochs, len(spec.epochs) - 1
    if stations is not None and read_stations(stations).times is None:
        raise InputError("a series' stations CSV needs a datetime column (one row per "
                         "station and epoch)", stations)
    reference = EpochFile.open(epochs[0].file)
    budget = budget_bytes(parse_size(memory, "--memory"))
    need = check_series_memory(reference.count, len(series_pairs(n + 1)), budget)
    finished = Path(out, "series.json").is_file()
    prepare_out_dir(out, PRODUCTS if finished else (), overwrite, create=False)
    timer = Timer()
    with run_lock(out):
        if not Path(out, "series.json").is_file():    # an unfinished series' leftovers
            for p in PRODUCTS:
                Path(out, p).unlink(missing_ok=True)
        out = prepare_out_dir(out, PRODUCTS, overwrite, keep=True)
        order = [(0, 1)] + [p for i in range(2, n + 1) for p in ((0, i), (i - 1, i))]
        with timer.stage("read"):
            cloud = read_points(epochs[0].file)
            frame = series_frame(cloud.xyz, cfg)
        with timer.stage("pairs"):
            records, execution = run_pairs(order, epochs, out, cfg, frame, log, progress,
                                           workers, scheduler, worker_memory, memory)
            _keep_prepared(out, records[(0, n)])
        progress("adjust", 0.9)
        with timer.stage("read_pairs"):
            pairs, d, cov, normal, direct, fallback, reached = observations(
                out, records, cloud.xyz, n)
        times = spec.times()
        with timer.stage("adjust"):
            share, closures = estimate_components(d, cov, pairs, times)
            # the closures fix the factor only where it widens: an error that grows with
            # the displacement (a rigid motion on strained ground) is the same in the
            # direct and the chained estimates and cancels in their closure, so tight
            # closures do not show the pairs' covariances to be too wide
            factor = max(1.0, closures)
            weak = records[(0, 1)]["mean_resolution_m"] ** 2
            traj = fill_free(adjust(d, cov * factor, pairs, times, share), direct, weak)
            traj = scale(traj, local_factor(cloud.xyz, traj))
            del d, cov, direct                      # the observations: not needed now
        field = SeriesField(cloud, [e.time for e in epochs], traj, normal, spec.unit,
                            fallback)
        progress("write", 0.95)
        with output_faults(out), staged_products(out, PRODUCTS, "series.json") as stage, \
                ThreadPoolExecutor(1) as pool:
            with timer.stage("write"):
                counts = field.counts()
                # the GeoPackage is made on a thread and the report drawn in the helper
                # process while the LAZ is written
                pending_gpkg = pool.submit(write_series_gpkg, stage / "series.gpkg", field)
            info = {
                "dvf_geo": __version__, "versions": versions(), "config": cfg.to_dict(),
                "epochs": [{"index": k, **e.to_dict()} for k, e in enumerate(epochs)],
                "dated": spec.dated, "time_unit": spec.unit,
                "pairs": [records[p] for p in order],
                "pairs_computed": sum(r["status"] == "computed" for r in records.values()),
                "execution": execution,
                "shared_share": share, "variance_factor": factor,
                "closure_variance_factor": closures,
                "consecutive_reached": reached,
                "counts": counts, "gpkg": None, "timings_s": timer.to_dict(),
                "memory_estimate_bytes": need,
                "reference": {"file": str(epochs[0].file), "datetime": iso(epochs[0].time),
                              "points": len(cloud)},
            }
            # the helper holds a copy of what the report reads (a fifth of the field, a
            # fraction of the series' estimate): only where the budget has room for it,
            # else the report is drawn here
            with allowed(2 * need <= budget):
                report = Beside(write_series_report, stage / "report.html",
                                field.for_report(), info)
            with timer.stage("write"):
                write_series_laz(stage / "series.laz", field)
                info["gpkg"] = pending_gpkg.result()
            with timer.stage("report"):
                report.result()
            info["timings_s"] = timer.to_dict()
            write_json(stage / "series.json", info)
        if stations is not None:
            progress("stations", 0.98)
            compare(out / "series.laz", stations, out / "compare", overwrite=True, log=log)
            write_series_report(out / "report.html", field, info, out / "compare")
    progress("done", 1.0)
    return info
