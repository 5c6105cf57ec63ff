"""The run's memory budget: each tile's peak memory estimated before any work.

A tile's peak resident memory grows with the points of its context (core grown by the
margin, i.e. the maximum displacement) in both epochs, plus the images its matcher holds.
The constants below were measured on this project's benchmark scenes (BENCHMARKS.md,
"Speed"); the descriptor search works in bounded blocks, so the maximum displacement enters
only through the context's size.

The budget (``--memory``; default :data:`SHARE` of the machine's memory, or of the
control group's limit where that is smaller: a container, a batch job) bounds all
processes together: a tile that needs more than the budget (or than ``--worker-memory``)
stops the run before any work, with a one-line error; otherwise as many workers run as the
budget holds. The budget changes how many tiles run at once, never the tiles or their
results.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import ConfigError, ResourceError

#: Resident memory of a process before its first tile (interpreter, libraries), bytes.
BASE_BYTES = 500 * 2**20
#: Peak bytes per context point of either epoch (measured 0.8-1.3 kB; with a margin).
POINT_BYTES = 1_700
#: Peak bytes per pixel of the largest image (a matcher holds a few images at once).
PIXEL_BYTES = 40
#: The engine's helper process beside a tile estimated in this process (``engine.beside``;
#: measured 0.6 GB at its peak on a 0.5M + 0.5M point tile, about 0.5 kB per point; with
#: a margin): its own interpreter, and per context point of either epoch.
HELPER_BYTES = 150 * 2**20
HELPER_POINT_BYTES = 700
#: Default budget: this share of the machine's memory.
SHARE = 0.75
#: Peak bytes of a series per reference point and pair beyond BASE_BYTES (measured 0.3 kB
#: on 150k points with 5 and 9 pairs: 619 and 802 MB in all; with a margin).
SERIES_PAIR_BYTES = 400

_UNITS = {"": 1, "b": 1, "k": 10**3, "kb": 10**3, "m": 10**6, "mb": 10**6, "g": 10**9,
          "gb": 10**9, "t": 10**12, "tb": 10**12, "kib": 2**10, "mib": 2**20, "gib": 2**30,
          "tib": 2**40}


def parse_size(text: str | int | None, option: str) -> int | None:
    """Bytes of a size such as ``8GB``, ``512MiB`` or ``4e9``; None for ``auto``."""
    if text is None or str(text).strip().lower() == "auto":
        return None
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:e[0-9]+)?)\s*([a-z]*)\s*", str(text).lower())
    if m is None or m.group(2) not in _UNITS or float(m.group(1)) <= 0:
        raise ConfigError(f"{option} {text!r} is not a size (e.g. 8GB, 512MiB or auto)")
    return int(float(m.group(1)) * _UNITS[m.group(2)])


def cgroup_limit(proc: str = "/proc/self/cgroup", root: str = "/sys/fs/cgroup") -> int | None:
    """The smallest memory limit (bytes) of this process's control groups and their
    ancestors, cgroup v2 (``memory.max``) or v1 (``memory.limit_in_bytes``); None where
    none is set or readable. A container's or a batch job's limit is the memory a run
    really has: the kernel's out-of-memory killer acts on it, whatever the machine has."""
    try:
        lines = Path(proc).read_text().splitlines()
    except OSError:
        return None
    places = []
    for line in lines:
        _, controllers, path = (line.split(":", 2) + ["", ""])[:3]
        rel = path.strip().strip("/")
        if controllers == "":                                   # v2 (unified)
            places += [(Path(root, sub, rel), "memory.max") for sub in ("", "unified")]
        elif "memory" in controllers.split(","):                # v1
            places.append((Path(root, "memory", rel), "memory.limit_in_bytes"))
    limits = []
    for folder, name in places:
        for d in (folder, *folder.parents):
            try:
                text = (d / name).read_text().strip()
            except OSError:
                text = ""
            if text.isdigit() and int(text) < 2**60:             # v1 unlimited: ~2**63
                limits.append(int(text))
            if d == Path(root):
                break
    return min(limits) if limits else None


def machine_bytes() -> int:
    """The memory this process may use (bytes): the machine's physical memory, or its
    control group's limit where that is smaller (:func:`cgroup_limit`)."""
    import psutil

    total = int(psutil.virtual_memory().total)
    limit = cgroup_limit()
    return min(total, limit) if limit else total


def budget_bytes(budget: int | None) -> int:
    """The memory budget in force: ``budget`` (bytes, ``--memory``) or :data:`SHARE` of the
    machine's memory."""
    return budget if budget is not None else int(SHARE * machine_bytes())


def gigabytes(n: float) -> str:
    return f"{n / 1e9:.1f} GB"


def tile_bytes(source_points: int, target_points: int, image_pixels: int = 0,
               helper: bool = False) -> int:
    """Estimated peak resident memory of one process estimating a tile (bytes), and of its
    helper process (``helper``: the tile runs in this process, not on a Dask worker)."""
    points = source_points + target_points
    return BASE_BYTES + POINT_BYTES * points + PIXEL_BYTES * image_pixels \
        + (HELPER_BYTES + HELPER_POINT_BYTES * points if helper else 0)


@dataclass(frozen=True)
class MemoryPlan:
    """How the tiles fit the budget."""

    budget: int              # bytes, all processes together
    largest_tile: int        # bytes, the largest tile's estimate
    workers: int | None      # local workers to start (None: in this process)
    worker_limit: int | None  # bytes per local worker
    helper: bool = False     # the engine's helper process fits beside each tile

    def to_dict(self) -> dict:
        return {"budget_bytes": self.budget, "largest_tile_bytes": self.largest_tile,
                "workers": self.workers, "worker_limit_bytes": self.worker_limit,
                "helper": self.helper}


def plan_memory(needs: list[int], budget: int | None, workers: int | None,
                worker_limit: int | None, log=print,
                with_helper: list[int] | None = None) -> MemoryPlan:
    """Fit the tiles' estimates ``needs`` into the budget; raise before any work if not.

    ``workers``: local Dask workers asked for (None: in this process); ``worker_limit``:
    ``--worker-memory`` (None: the budget shared by the workers); ``with_helper``: the
    estimates with the engine's helper process (tiles in this process): it runs only where
    they fit too.
    """
    budget = budget_bytes(budget)
    largest = max(needs, default=0)
    worst = needs.index(largest) if needs else 0
    hint = ("lower --max-displacement or [tiling] max_points_per_tile, or raise --memory")
    if largest > budget:
        raise ResourceError(f"tile {worst} needs about {gigabytes(largest)} of memory, more "
                            f"than the budget of {gigabytes(budget)}: {hint}")
    if workers is None:
        helper = with_helper is not None and max(with_helper, default=0) <= budget
        if with_helper is not None and not helper:
            log(f"memory: no helper process: a tile with it needs about "
                f"{gigabytes(max(with_helper))} of the {gigabytes(budget)} budget")
        return MemoryPlan(budget, largest, None, None, helper)
    fit = max(1, budget // max(largest, 1))
    n = min(workers, fit)
    if n < workers:
        log(f"memory: {n} worker(s) instead of {workers}: a tile needs about "
            f"{gigabytes(largest)} of the {gigabytes(budget)} budget")
    limit = min(worker_limit, budget // n) if worker_limit is not None else budget // n
    if largest > limit:
        raise ResourceError(f"tile {worst} needs about {gigabytes(largest)} of memory, more "
                            f"than the worker limit of {gigabytes(limit)} (--worker-memory)")
    return MemoryPlan(budget, largest, n, limit)


def check_series_memory(points: int, pairs: int, budget: int | None) -> int:
    """The series' estimated peak (reading the pairs back, adjusting, writing); a
    :class:`ResourceError` before any work where it exceeds the budget."""
    need = BASE_BYTES + points * pairs * SERIES_PAIR_BYTES
    budget = budget_bytes(budget)
    if need > budget:
        raise ResourceError(f"the series' adjustment of {points} reference points over "
                            f"{pairs} pairs needs about {gigabytes(need)} of memory, more "
                            f"than the budget of {gigabytes(budget)}: thin the reference "
                            "epoch, use fewer epochs, or raise --memory")
    return need
