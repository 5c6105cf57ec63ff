"""The epochs of a series: from the command line or a manifest, checked before any work.

The rules (contracts.md, README "Time series"):

- epochs are in date order: E0, the reference, first. Duplicate or decreasing date-times
  are errors naming the epochs;
- ISO 8601 date-times (``2026-03-01``, ``2026-03-01T10:00:00Z``, ``...+01:00``); a date-time
  without a time zone is UTC. Without any dates the epochs are one day apart and the
  velocities are per epoch step;
- manifest paths are relative to the manifest's folder;
- every epoch shares the reference epoch's CRS;
- images are per epoch and optional: a pair runs in fusion mode where both of its epochs
  have images and cameras, else in 3d mode (logged once).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.stream import EpochFile
from ..io.table import iso, parse_time, read_table

#: Seconds per (Julian) year: velocities are given per year.
YEAR_S = 365.25 * 86400.0
#: Where no dates are given: the reference date and the step between epochs.
UNDATED_START, UNDATED_STEP = datetime(2000, 1, 1, tzinfo=timezone.utc), timedelta(days=1)


@dataclass(frozen=True)
class Epoch:
    """One epoch of a series: its point cloud, date-time (UTC) and optional images."""

    file: Path
    time: datetime
    images: Path | None = None
    cameras: Path | None = None

    def to_dict(self) -> dict:
        return {"file": str(self.file), "datetime": iso(self.time),
                "images": None if self.images is None else str(self.images),
                "cameras": None if self.cameras is None else str(self.cameras)}


@dataclass(frozen=True)
class Series:
    """The checked epochs, whether they were dated, and the time axis of the velocities."""

    epochs: tuple[Epoch, ...]
    dated: bool

    @property
    def unit(self) -> str:
        """The time unit of velocities and accelerations."""
        return "year" if self.dated else "epoch step"

    def times(self) -> np.ndarray:
        """Each epoch's time in :attr:`unit` since the reference epoch."""
        t0 = self.epochs[0].time
        s = np.array([(e.time - t0).total_seconds() for e in self.epochs])
        return s / (YEAR_S if self.dated else UNDATED_STEP.total_seconds())


def _folder(text: str, base: Path, where) -> Path | None:
    if not text.strip():
        return None
    p = Path(text.strip())
    p = p if p.is_absolute() else base / p
    if not p.is_dir():
        raise InputError(f"folder not found: {p}", where)
    return p


def read_manifest(path: str | os.PathLike) -> Series:
    """The epochs of an ``epochs.csv`` (header ``file,datetime`` + optional ``images,cameras``)."""
    table = read_table(path, "epochs")
    base = Path(path).parent
    col = {h.strip().lower(): i for i, h in enumerate(table.header)}
    missing = [c for c in ("file", "datetime") if c not in col]
    if missing:
        raise InputError(f"the header lacks {', '.join(missing)} (needs file,datetime and "
                         "optionally images,cameras)", path)
    epochs = []
    for row, line in zip(table.rows, table.lines):
        where = f"{path}: row {line}"
        f = Path(row[col["file"]])
        f = f if f.is_absolute() else base / f
        folders = [_folder(row[col[c]], base, where) if c in col else None
                   for c in ("images", "cameras")]
        if (folders[0] is None) != (folders[1] is None):
            raise InputError("give both images and cameras, or neither", where)
        epochs.append(Epoch(f, parse_time(row[col["datetime"]], where), *folders))
    return check_series(Series(tuple(epochs), True), str(path))


def series_from_args(files: list[str], dates: str | None) -> Series:
    """The epochs of ``dvfgeo series E0 E1 ... [--dates D0,D1,...]``."""
    if dates is None:
        times = [UNDATED_START + k * UNDATED_STEP for k in range(len(files))]
    else:
        texts = [t for t in dates.split(",") if t.strip()]
        if len(texts) != len(files):
            raise InputError(f"--dates gives {len(texts)} date-times for {len(files)} epochs")
        times = [parse_time(t, "--dates") for t in texts]
    return check_series(Series(tuple(Epoch(Path(f), t) for f, t in zip(files, times)),
                               dates is not None), "--dates")


def check_series(series: Series, where: str) -> Series:
    """Check the epochs before any work (see the module docstring)."""
    epochs = series.epochs
    if len(epochs) < 2:
        raise InputError(f"a series needs at least 2 epochs, {len(epochs)} given")
    for a, b in zip(epochs, epochs[1:]):
        if b.time == a.time:
            raise InputError(f"duplicate date-time {iso(a.time)} ({a.file.name} and "
                             f"{b.file.name})", where)
        if b.time < a.time:
            raise InputError(f"epochs not in date order: {b.file.name} ({iso(b.time)}) after "
                             f"{a.file.name} ({iso(a.time)})", where)
    files = [e.file.resolve() for e in epochs]
    if len(set(files)) < len(files):
        dup = next(f for f in files if files.count(f) > 1)
        raise InputError("the same file is given for two epochs", dup)
    ref = EpochFile.open(epochs[0].file)
    for e in epochs[1:]:
        crs = EpochFile.open(e.file).crs
        if (crs is None) != (ref.crs is None) or (crs is not None and crs != ref.crs):
            names = [c.name if c is not None else "no CRS" for c in (ref.crs, crs)]
            raise InputError(f"a different CRS from the reference epoch ({names[1]} vs "
                             f"{names[0]}); reproject it first", e.file)
    return series
