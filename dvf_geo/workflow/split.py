"""A tile whose worker was killed (out of memory) is estimated again in smaller parts.

The tile's core is halved across its longer side (at its points' median); each half is
a task of its own, with its own context, stored under ``OUT/.tiles/tile_NNNN-<fp>-parts/``.
When all parts are done their results are joined into the tile's own result file, so the
merge and a later resume see one finished tile. A part killed again is halved again, up to
:data:`MAX_DEPTH` times. The split comes from the tile's points only, so a rerun that
needs it splits the same way; it changes that tile's estimates (smaller
contexts), which its record states (``split``).
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np

from .tasks import (FIELDS, MIN_TILE_POINTS, TileTask, empty_result, read_core, store_result,
                    verified_result)

#: Most halvings of one tile (at most 2**MAX_DEPTH parts).
MAX_DEPTH = 3


def parts_folder(task: TileTask) -> Path:
    """Where the parts of ``task`` are stored."""
    return task.result.with_name(task.result.stem + "-parts")


def depth(task: TileTask) -> int:
    """How many times the tile of ``task`` was halved already."""
    return sum(p.endswith("-parts") for p in Path(task.work).parts)


def task_name(task: TileTask) -> str:
    """A tile's name in messages and task keys: its index, and for a part of a split the
    indices of the tiles and parts it comes from (``3.1.0``)."""
    above = [str(int(p.split("-")[0].removeprefix("tile_"))) for p in Path(task.work).parts
             if p.endswith("-parts")]
    return ".".join([*above, str(task.tile.index)]) if above else f"{task.tile.index:04d}"


def split_task(task: TileTask) -> list[TileTask] | None:
    """The two halves of a task's core as tasks (split at the median of its points across
    its longer side), or None where it cannot be split further (:data:`MAX_DEPTH`, or a
    core too small to halve)."""
    if depth(task) >= MAX_DEPTH:
        return None
    t = task.tile
    ctx, core = read_core(task, margin=0.0)
    xyz = ctx.xyz[core][:, list(t.axes)]
    if len(xyz) < 2 * MIN_TILE_POINTS:
        return None
    spread = np.percentile(xyz, 99, axis=0) - np.percentile(xyz, 1, axis=0)
    k = int(np.argmax(spread))
    mid = float(np.median(xyz[:, k]))             # half the points on either side
    if not xyz[:, k].min() < mid:
        return None
    below = dataclasses.replace(t, index=0, hi=_set(t.hi, k, mid), last=_set(t.last, k, False))
    above = dataclasses.replace(t, index=1, lo=_set(t.lo, k, mid))
    work = parts_folder(task)
    work.mkdir(exist_ok=True)
    return [dataclasses.replace(task, tile=p, work=str(work)) for p in (below, above)]


def _set(values: tuple, k: int, v) -> tuple:
    out = list(values)
    out[k] = v
    return tuple(out)


def join_parts(task: TileTask, parts: list[TileTask], records: list[dict]) -> dict:
    """Join the stored results of ``parts`` into the result file of ``task``; its record.

    A part that failed makes the tile failed (its record says why)."""
    failed = [r for r in records if r.get("status") == "failed"]
    if failed:
        return {"status": "failed", "split": len(parts), "error": failed[0].get("error")}
    ctx, core = read_core(task, margin=0.0)
    xyz = ctx.xyz[core]
    done = [r for r in records if r.get("status") == "done"]
    data = empty_result(len(xyz))
    patches = 0
    for part in parts:
        prec, pdata = verified_result(part)
        if prec.get("status") != "done":
            continue
        mask = part.tile.core_mask(xyz)
        if int(mask.sum()) != len(pdata["level"]):
            raise RuntimeError(f"{part.result}: its points are not its tile's part")
        for f in (*FIELDS, "consistent"):
            if f in pdata:
                data.setdefault(f, np.zeros(len(xyz), pdata[f].dtype))[mask] = pdata[f]
        # each part numbers its patches from 0: keep them apart
        p = pdata["patch"]
        data["patch"][mask] = np.where(p >= 0, p + patches, -1)
        patches += int(p.max()) + 1 if len(p) and p.max() >= 0 else 0
    rec = {"status": "done" if done else "skipped", "core_points": int(len(xyz)),
           "split": len(parts), "parts": [_brief(r) for r in records],
           "estimated": sum(r.get("estimated", 0) for r in done)}
    if done:
        w = np.array([r["core_points"] for r in done], np.float64)
        rec["resolution"] = float(np.average([r["resolution"] for r in done], weights=w))
        rec["stats"] = {"parts": [r.get("stats", {}) for r in done]}
    else:
        rec["reason"] = "; ".join(r.get("reason", "") for r in records)
    rec["timings_s"] = {}
    for r in records:
        for k, v in r.get("timings_s", {}).items():
            rec["timings_s"][k] = rec["timings_s"].get(k, 0.0) + v
    store_result(task, data, rec, xyz)
    shutil.rmtree(parts_folder(task), ignore_errors=True)
    return rec


def _brief(rec: dict) -> dict:
    return {k: rec[k] for k in ("status", "core_points", "estimated", "split", "reason",
                                "error") if k in rec}
