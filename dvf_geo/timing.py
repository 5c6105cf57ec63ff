"""Wall time per named stage of a run or a tile."""

from __future__ import annotations

import time
from contextlib import contextmanager


class Timer:
    """Collects wall time per named stage."""

    def __init__(self) -> None:
        self.stages: dict[str, float] = {}
        self._t0 = time.perf_counter()

    @contextmanager
    def stage(self, name: str):
        """Time the body of a ``with`` block under ``name`` (times add up)."""
        t = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - t)

    def add(self, name: str, seconds: float) -> None:
        """Add ``seconds`` measured elsewhere (a tile, a helper process) to ``name``."""
        self.stages[name] = self.stages.get(name, 0.0) + seconds

    @property
    def total(self) -> float:
        """Seconds since the timer was made."""
        return time.perf_counter() - self._t0

    def to_dict(self) -> dict[str, float]:
        """Stage times and the total, rounded to milliseconds."""
        return {**{k: round(v, 3) for k, v in self.stages.items()}, "total": round(self.total, 3)}
