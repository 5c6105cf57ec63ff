"""Progress reporting for the command line: a bar, JSON lines, or nothing."""

from __future__ import annotations

import json
import sys
import time
from typing import TextIO


class Progress:
    """Report stage progress to a stream.

    Parameters
    ----------
    mode
        ``"bar"`` (human, on a terminal), ``"json"`` (one JSON object per line, for the
        QGIS plugin and scripts) or ``"none"``.
    stream
        Where to write (standard error by default).
    """

    def __init__(self, mode: str = "bar", stream: TextIO | None = None) -> None:
        self.mode = mode
        self.stream = stream or sys.stderr
        self._start = time.perf_counter()
        self._last = ""

    def __call__(self, stage: str, fraction: float) -> None:
        """Report that ``stage`` is running and the whole job is ``fraction`` done."""
        fraction = min(max(float(fraction), 0.0), 1.0)
        if self.mode == "json":
            self.stream.write(json.dumps({"event": "progress", "stage": stage,
                                          "fraction": round(fraction, 4),
                                          "elapsed_s": round(self.elapsed, 2)}) + "\n")
            self.stream.flush()
        elif self.mode == "bar":
            width = 30
            fill = int(round(fraction * width))
            line = f"\r[{'#' * fill}{'.' * (width - fill)}] {fraction * 100:5.1f}% {stage:<28}"
            if line != self._last:
                self.stream.write(line)
                self.stream.flush()
                self._last = line
            if fraction >= 1.0:
                self.stream.write("\n")

    def log(self, message: str) -> None:
        """Report a line of text (a warning or a note)."""
        if self.mode == "json":
            self.stream.write(json.dumps({"event": "log", "message": message}) + "\n")
        elif self.mode == "bar":
            self.stream.write(("\n" if self._last else "") + message + "\n")
            self._last = ""
        self.stream.flush()

    @property
    def elapsed(self) -> float:
        """Seconds since this reporter was made."""
        return time.perf_counter() - self._start


def silent(stage: str, fraction: float) -> None:
    """A progress callback that reports nothing."""
