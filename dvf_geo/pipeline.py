"""Tile pairs as independent, resumable tasks: plan, estimate each tile, merge.

Each finished tile is stored atomically in ``OUT/.tiles/tile_NNNN.npz`` and marked done in
``OUT/.tiles/manifest.json``; a rerun with the same inputs and configuration skips the
finished tiles. Every source point is estimated in exactly one tile (its core).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .config import RunConfig
from .engine import Imagery, estimate_tile
from .io import PointCloud
from .progress import silent
from .runinfo import Timer, write_json
from .tiling import Tile, plan_tiles

#: The per-point results merged from the tiles.
FIELDS = ("displacement", "level", "patch", "madd", "residual", "inliers", "image", "tile")
MIN_TILE_POINTS = 50


def _fingerprint(src: PointCloud, tgt: PointCloud, cfg: RunConfig,
                 imagery: Imagery | None, mode: str) -> str:
    h = hashlib.sha256(json.dumps(cfg.to_dict(), sort_keys=True, default=str).encode())
    h.update(mode.encode())
    if imagery is not None:
        for images in (imagery.source, imagery.target):
            h.update(str(images.folder.resolve()).encode())
            h.update(repr(sorted((p.name, p.qvec.tolist(), p.tvec.tolist())
                                 for p in images.model.images.values())).encode())
    for c in (src, tgt):
        h.update(str(c.path).encode())
        h.update(np.ascontiguousarray(c.xyz[:: max(1, len(c) // 1000)]).tobytes())
        h.update(str(len(c)).encode())
    return h.hexdigest()[:16]


def _save_npz(path: Path, **arrays) -> None:
    with atomic_path(path, suffix=".tmp.npz") as tmp:   # numpy keeps a .npz ending as is
        np.savez(tmp, **arrays)


def run_tiles(src: PointCloud, tgt: PointCloud, cfg: RunConfig, work: Path,
              timer: Timer, progress=silent, log=print, imagery: Imagery | None = None,
              mode: str = "3d") -> tuple[dict, list[dict]]:
    """Estimate the displacement of every source point, tile by tile (resumable).

    Parameters
    ----------
    src, tgt
        The epochs.
    cfg
        Run configuration.
    work
        Folder for the per-tile results and the manifest.
    timer
        Collects time per stage (summed over tiles).
    progress
        ``progress(stage, fraction)``.
    log
        Where warnings about skipped tiles go.
    imagery, mode
        Images and matcher, and the matching mode (see :func:`estimate_tile`).

    Returns
    -------
    (fields, tiles)
        Merged per-point arrays (see :data:`FIELDS`) and one status record per tile.
    """
    work.mkdir(parents=True, exist_ok=True)
    with timer.stage("tiling"):
        tiles = plan_tiles(src.xyz, tgt.xyz, cfg.tiling.max_points_per_tile)
    manifest_path = work / "manifest.json"
    fp = _fingerprint(src, tgt, cfg, imagery, mode)
    manifest = {"fingerprint": fp, "tiles": {}}
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if old.get("fingerprint") == fp:
            manifest = old
    n = len(src)
    out = {"displacement": np.full((n, 3), np.nan), "level": np.zeros(n, np.uint8),
           "patch": np.full(n, -1, np.int64), "madd": np.full(n, np.nan),
           "residual": np.full(n, np.nan), "inliers": np.full(n, np.nan),
           "image": np.zeros(n, np.uint8), "tile": np.full(n, -1, np.int32)}
    records = []
    for k, tile in enumerate(tiles):
        base = k / len(tiles)
        rec = manifest["tiles"].get(str(tile.index), {})
        path = work / f"tile_{tile.index:04d}.npz"
        core = np.flatnonzero(tile.core_mask(src.xyz))
        if rec.get("status") == "done" and path.exists():
            data = np.load(path)
            rec = {**rec, "resumed": True}
        else:
            data, rec = _one_tile(tile, core, src, tgt, cfg, timer,
                                  lambda s, f: progress(f"tile {k + 1}/{len(tiles)}: {s}",
                                                        base + f / len(tiles)), imagery, mode)
            if rec["status"] == "skipped":
                log(f"tile {tile.index}: skipped ({rec['reason']})")
            else:
                _save_npz(path, **data)
            manifest["tiles"][str(tile.index)] = rec
            write_json(manifest_path, manifest)
        if rec["status"] == "done":
            idx = data["index"]
            for f in FIELDS:
                out[f][idx] = data[f]
        records.append({**tile.to_dict(), **rec})
    return out, records


def _one_tile(tile: Tile, core: np.ndarray, src: PointCloud, tgt: PointCloud,
              cfg: RunConfig, timer: Timer, progress, imagery: Imagery | None,
              mode: str) -> tuple[dict, dict]:
    s_ctx = np.flatnonzero(tile.context_mask(src.xyz, cfg.margin))
    t_ctx = np.flatnonzero(tile.context_mask(tgt.xyz, cfg.margin))
    rec = {"status": "done", "core_points": int(len(core)), "source_context": int(len(s_ctx)),
           "target_context": int(len(t_ctx))}
    if len(core) == 0:
        return {}, {**rec, "status": "skipped", "reason": "no source points in the core"}
    if min(len(s_ctx), len(t_ctx)) < MIN_TILE_POINTS:
        return {}, {**rec, "status": "skipped",
                    "reason": f"too few points (source {len(s_ctx)}, target {len(t_ctx)})"}
    sg = src.grey[s_ctx] if src.grey is not None else None
    tg = tgt.grey[t_ctx] if tgt.grey is not None else None
    est = estimate_tile(src.xyz[s_ctx], tgt.xyz[t_ctx], cfg, sg, tg, timer, progress,
                        imagery, mode)
    pos = np.searchsorted(s_ctx, core)          # core points within the context arrays
    data = {"index": core, "displacement": est.displacement[pos], "level": est.level[pos],
            "patch": est.patch[pos], "madd": est.madd[pos], "residual": est.residual[pos],
            "inliers": est.inliers[pos], "image": est.image[pos], "tile": np.full(len(core), tile.index, np.int32)}
    rec.update({"estimated": int((est.level[pos] > 0).sum()), "resolution": est.resolution,
                "stats": est.stats})
    return data, rec
