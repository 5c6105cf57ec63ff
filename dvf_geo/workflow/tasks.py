"""Tile pairs as independent, resumable tasks: plan from point counts, estimate, record.

The plan comes from both epochs' point counts on a grid (one streaming pass over each
file), never from loading an epoch. Each task reads its tile's context (core plus margin)
from both files itself, estimates it, and stores its result atomically as
``OUT/.tiles/tile_NNNN-<fingerprint>.npz``; the driver records each tile's status in
``OUT/.tiles/manifest.json``. A result file whose name carries the run's fingerprint is
finished by construction, so a rerun (even after the driver was killed) skips it.
Every source point is estimated in exactly one tile (its core).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..config import RunConfig
from ..dimensions import full_covariance
from ..engine import Imagery, estimate_tile
from ..engine.uncertainty import round_trip
from ..io import PointCloud
from ..io.stream import EpochFile
from ..timing import Timer
from .prepared import PreparedEpochs
from .tiling import CountGrid, Tile, context_points, plan_from_counts

#: The per-point results of a tile.
FIELDS = ("displacement", "level", "patch", "madd", "residual", "inliers", "image",
          "covariance", "normal", "normal_distance", "normal_variance")
MIN_TILE_POINTS = 50


def empty_result(n: int) -> dict[str, np.ndarray]:
    """The per-point results of n points without any estimate."""
    return {"displacement": np.full((n, 3), np.nan), "level": np.zeros(n, np.uint8),
            "patch": np.full(n, -1), "madd": np.full(n, np.nan), "residual": np.full(n, np.nan),
            "inliers": np.full(n, np.nan), "image": np.zeros(n, np.uint8),
            "covariance": np.full((n, 6), np.nan), "normal": np.full((n, 3), np.nan),
            "normal_distance": np.full(n, np.nan), "normal_variance": np.full(n, np.nan)}


@dataclass(frozen=True)
class ImageFolders:
    """Where both epochs' images and COLMAP models are (workers load them themselves)."""

    source_images: str
    source_cameras: str
    target_images: str
    target_cameras: str


@dataclass(frozen=True)
class Frame:
    """A voxel grid that several runs share (a series' pairs), so that an epoch's voxels,
    partition and descriptors are the same in each: the lowest corner of every epoch and
    the voxel edge (m)."""

    origin: tuple[float, float, float]
    voxel: float

    def at(self, tile: Tile, margin: float) -> np.ndarray:
        """A tile's grid origin: the frame's, raised in the tile's plane axes to the corner
        of its context (the core grown by ``margin``), which no point of it lies below."""
        o = np.array(self.origin, np.float64)
        for k, ax in enumerate(tile.axes):
            o[ax] = max(o[ax], tile.lo[k] - margin)
        return o

    def to_dict(self) -> dict:
        return {"origin": list(self.origin), "voxel": self.voxel}


@dataclass(frozen=True)
class TileTask:
    """Everything one tile pair needs; picklable, so it runs in any worker process."""

    tile: Tile
    source: EpochFile
    target: EpochFile
    cfg: RunConfig
    mode: str
    images: ImageFolders | None
    work: str
    fingerprint: str
    frame: Frame | None = None
    prepared: str | None = None     # a folder of epochs prepared before (.prepared)

    @property
    def result(self) -> Path:
        """The tile's result file."""
        return Path(self.work) / f"tile_{self.tile.index:04d}-{self.fingerprint}.npz"


def context_bounds(task: TileTask, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """3-D box of the tile's core grown by ``margin`` in the plane."""
    t = task.tile
    lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
    for k, ax in enumerate(t.axes):
        lo[ax], hi[ax] = t.lo[k] - margin, t.hi[k] + margin
    return lo, hi


def read_core(task: TileTask, margin: float | None = None) -> tuple[PointCloud, np.ndarray]:
    """The source points of a tile within ``margin`` of its core (default: the source
    context) and the positions of its core points among them."""
    margin = task.cfg.source_margin if margin is None else margin
    ctx = task.source.read(context_bounds(task, margin))
    return ctx, np.flatnonzero(task.tile.core_mask(ctx.xyz))


def fingerprint(source: EpochFile, target: EpochFile, cfg: RunConfig, mode: str,
                imagery: Imagery | None, frame: Frame | None = None) -> str:
    """A digest of the inputs (files, their size and time), the configuration and the
    frame."""
    h = hashlib.sha256(json.dumps(cfg.to_dict(), sort_keys=True, default=str).encode())
    if frame is not None:
        h.update(json.dumps(frame.to_dict()).encode())
    h.update(mode.encode())
    if imagery is not None:
        for images in (imagery.source, imagery.target):
            h.update(str(images.folder.resolve()).encode())
            h.update(repr(sorted((p.name, p.qvec.tolist(), p.tvec.tolist())
                                 for p in images.model.images.values())).encode())
    for e in (source, target):
        st = e.path.stat()
        h.update(f"{e.path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{e.count}".encode())
    return h.hexdigest()[:16]


def plan(source: EpochFile, target: EpochFile, cfg: RunConfig, mode: str,
         images: ImageFolders | None, work: Path, fp: str, frame: Frame | None = None,
         prepared: str | None = None) -> tuple[list[TileTask], list[tuple[int, int]]]:
    """The tile tasks of a run (one counting pass over each epoch) and an upper bound of
    each one's context points (source, target)."""
    lo, hi = np.minimum(source.lo, target.lo), np.maximum(source.hi, target.hi)
    grid = CountGrid.covering(lo, hi)
    counts = [e.count_grid(grid) for e in (source, target)]
    tiles = plan_from_counts(grid, *counts, cfg.tiling.max_points_per_tile)
    context = list(zip(context_points(grid, counts[0], tiles, cfg.source_margin),
                       context_points(grid, counts[1], tiles, cfg.margin)))
    return [TileTask(t, source, target, cfg, mode, images, str(work), fp, frame, prepared)
            for t in tiles], context


# ------------------------------------------------------------------ one task

_IMAGERY: dict = {}     # per process: the loaded images and matcher of a run


def _imagery(task: TileTask) -> Imagery | None:
    if task.images is None or task.mode == "3d":
        return None
    key = (task.images, repr(task.cfg.images))
    if key not in _IMAGERY:
        from ..engine.views import load_image_set
        from ..matchers import make_matcher

        f, ic = task.images, task.cfg.images
        _IMAGERY.clear()
        _IMAGERY[key] = Imagery(load_image_set(f.source_images, f.source_cameras),
                                load_image_set(f.target_images, f.target_cameras),
                                make_matcher(ic.matcher, weights=ic.weights,
                                             max_keypoints=ic.max_keypoints,
                                             threads=ic.threads))
    return _IMAGERY[key]


def run_task(task: TileTask, progress=None) -> dict:
    """Estimate one tile pair and store its result (atomically); return its record.

    A result already stored under this run's fingerprint is not recomputed.
    """
    rec = stored_record(task)
    if rec is not None:
        return rec
    timer = Timer()
    with timer.stage("read"):
        src, core = read_core(task)
        tgt = task.target.read(context_bounds(task, task.cfg.margin))
    rec = {"status": "done", "core_points": int(len(core)), "source_context": len(src),
           "target_context": len(tgt), "worker_pid": os.getpid()}
    if len(core) == 0:
        rec |= {"status": "skipped", "reason": "no source points in the core"}
    elif min(len(src), len(tgt)) < MIN_TILE_POINTS:
        rec |= {"status": "skipped",
                "reason": f"too few points (source {len(src)}, target {len(tgt)})"}
    data: dict = {}
    if rec["status"] == "done":
        framed = _framed(task)
        est = estimate_tile(src.xyz, tgt.xyz, task.cfg, src.grey, tgt.grey, timer,
                            progress or (lambda s, f: None), _imagery(task), task.mode,
                            core=core, **framed)
        if "prepare" in framed:
            rec["prepared_epochs"] = framed["prepare"].record()
        data = {f: getattr(est, f)[core] for f in FIELDS}
        if task.cfg.check == "backward":
            with timer.stage("backward_check"):
                data["consistent"] = _backward_check(task, src, tgt, core, est, progress)
        rec |= {"estimated": int((est.level[core] > 0).sum()), "resolution": est.resolution,
                "stats": est.stats}
    rec["timings_s"] = timer.to_dict()
    store_result(task, data, rec, src.xyz[core])
    return rec


def _framed(task: TileTask) -> dict:
    """estimate_tile's frame arguments of a task (none: the tile's own frame)."""
    kw: dict = {}
    if task.frame is not None:
        margin = max(task.cfg.margin, task.cfg.source_margin)
        kw |= {"origin": task.frame.at(task.tile, margin), "voxel": task.frame.voxel}
    if task.prepared is not None:
        kw["prepare"] = PreparedEpochs(task.prepared)
    return kw


def store_result(task: TileTask, data: dict, rec: dict, core_xyz: np.ndarray) -> None:
    """Store a tile's per-point results and record (atomically), with the run's
    fingerprint, a checksum of its core points and a digest of it all."""
    rec["fingerprint"], rec["tile"] = task.fingerprint, task.tile.index
    data["checksum"] = np.array(_checksum(core_xyz))
    data["record"] = np.array(json.dumps(rec, default=float))
    data["digest"] = np.array(_digest(data))
    with atomic_path(task.result, suffix=".tmp.npz") as tmp:  # numpy keeps .npz as is
        np.savez(tmp, **data)


def _digest(data: dict) -> str:
    """A digest of a tile result's arrays (names, types, shapes and bytes)."""
    h = hashlib.sha256()
    for name in sorted(k for k in data if k != "digest"):
        a = np.ascontiguousarray(data[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes() if a.dtype != object else repr(a.tolist()).encode())
    return h.hexdigest()


def _backward_check(task: TileTask, src: PointCloud, tgt: PointCloud, core: np.ndarray,
                    est, progress) -> np.ndarray:
    """Estimate the tile target to source and test each core vector's round trip."""
    imagery = _imagery(task)
    if imagery is not None:
        imagery = Imagery(imagery.target, imagery.source, imagery.matcher)
    back = estimate_tile(tgt.xyz, src.xyz, task.cfg, tgt.grey, src.grey, None,
                         progress or (lambda s, f: None), imagery, task.mode,
                         origin=src.xyz.min(axis=0))
    return round_trip(src.xyz[core], est.displacement[core], full_covariance(est.covariance[core]),
                      tgt.xyz, back.displacement, full_covariance(back.covariance),
                      2.0 * task.cfg.sampling.voxel_factor * est.resolution)


def stored_record(task: TileTask, log=None) -> dict | None:
    """The record of a tile finished by an earlier (interrupted) run, or None.

    A result file that is damaged (cut short, altered), of another run or of an older
    version is never trusted: it is removed, with a warning to ``log``, and the tile is
    computed again.
    """
    if not task.result.exists():
        return None
    try:
        rec, _ = verified_result(task)
    except Exception as exc:  # noqa: BLE001 - whatever the damage, the tile is recomputed
        _discard(task, exc, log)
        return None
    return {**rec, "resumed": True}


def _discard(task: TileTask, exc: Exception, log) -> None:
    if log is not None:
        log(f"{task.result}: stored tile result not usable ({type(exc).__name__}: "
            f"{' '.join(str(exc).split())[:120]}); computing the tile again")
    task.result.unlink(missing_ok=True)


#: The result files whose digest this process has checked, as (path, inode, size, mtime):
#: a resume checks each at the start and reads it again at the merge, unchanged.
_VERIFIED: set[tuple] = set()


def _file_key(path: Path) -> tuple:
    st = os.stat(path)
    return str(path), st.st_ino, st.st_size, st.st_mtime_ns


def verified_result(task: TileTask) -> tuple[dict, dict]:
    """A stored result's record and arrays after checking its digest (once per process
    and unchanged file), run and fields."""
    before = _file_key(task.result)
    with np.load(task.result, allow_pickle=False) as stored:
        data = {k: stored[k] for k in stored.files}
    same = before == _file_key(task.result)            # not replaced while read
    if not (same and before in _VERIFIED) and (
            "digest" not in data or str(data["digest"]) != _digest(data)):
        raise ValueError("its digest does not match its content")
    rec = json.loads(str(data["record"]))
    if rec.get("fingerprint") != task.fingerprint:
        raise ValueError("it belongs to another run")
    if rec.get("tile") != task.tile.index:
        raise ValueError(f"it is another tile's ({rec.get('tile')})")
    if rec.get("status") == "done" and not set(FIELDS) <= set(data):
        raise KeyError("a result of an older version")
    if same:
        _VERIFIED.add(before)
    return rec, data


def _checksum(xyz: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(xyz).tobytes()).hexdigest()[:16]


def load_result(task: TileTask, core_xyz: np.ndarray,
                log=None) -> dict[str, np.ndarray] | None:
    """A finished tile's per-point results, checked against its core points (None: none).

    A result damaged since it was written is computed again (with a warning to ``log``).
    """
    if not task.result.exists():
        return None
    try:
        rec, data = verified_result(task)
    except Exception as exc:  # noqa: BLE001
        _discard(task, exc, log)
        run_task(task)
        rec, data = verified_result(task)
    if rec.get("status") != "done":
        return None
    if str(data["checksum"]) != _checksum(core_xyz):
        raise RuntimeError(f"{task.result}: the stored result does not belong to the "
                           "points of its tile (inputs changed during the run?)")
    return {f: data[f] for f in (*FIELDS, "consistent") if f in data}
