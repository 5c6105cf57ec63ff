"""Which process the kernel's out-of-memory killer takes first: a Dask worker, not the run.

A worker killed for memory costs its tile one retry (and then a split, :mod:`.split`); the
driver killed costs the whole run. Linux lets any process raise its own ``oom_score_adj``,
so every worker raises its own (:data:`OOM_SCORE_ADJ`) as it starts, the restarted ones
too (a Dask worker plugin).
"""

from __future__ import annotations

from pathlib import Path

from distributed.diagnostics.plugin import WorkerPlugin

#: Added to a worker's out-of-memory score (-1000..1000; the kernel kills the highest).
OOM_SCORE_ADJ = 500


def make_expendable(adj: int = OOM_SCORE_ADJ, path: str = "/proc/self/oom_score_adj") -> bool:
    """Raise this process's out-of-memory score adjustment to at least ``adj``; False where
    the system has none (not Linux) or refuses."""
    try:
        now = int(Path(path).read_text().strip() or 0)
        if now < adj:
            Path(path).write_text(str(adj))
        return True
    except (OSError, ValueError):
        return False


class ExpendableWorker(WorkerPlugin):
    """Makes each worker, as it starts, the kernel's first choice under memory pressure."""

    name = "dvfgeo-expendable-worker"

    def setup(self, worker) -> None:
        make_expendable()
