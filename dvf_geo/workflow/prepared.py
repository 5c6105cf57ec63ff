"""Epochs prepared once: a store of :func:`~dvf_geo.engine.epoch.prepare_epoch`'s results.

A series estimates each epoch against several others (E0 against every later epoch, each
epoch against the next), and every pair voxelises, partitions and describes both of its
epochs again. Where the pairs share one frame (origin and voxel edge), an epoch's
preparation is the same in each of them: :class:`PreparedEpochs` keeps it under a digest
of everything it depends on (the points, their grey values, the voxel edge, the grid
origin, the partition and descriptor settings and dvf-geo's version), so a hit returns
exactly what preparing again would. A damaged or unreadable entry is prepared again and
replaced; the folder can be deleted at any time. Pairs that run at the same time (a series'
two new pairs, Dask workers) and miss the same entry prepare it once: the first holds a lock
on it, the others wait for its entry.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from .. import __version__
from ..atomic import atomic_path
from ..config import RunConfig
from ..engine.epoch import Epoch, prepare_epoch
from ..engine.sampling import Downsampled


def _digest(xyz: np.ndarray, grey, voxel: float, origin: np.ndarray, cfg: RunConfig,
            descriptor) -> str:
    h = hashlib.sha256()
    for a in (xyz, grey, np.asarray(origin, np.float64)):
        if a is not None:
            a = np.ascontiguousarray(a)
            h.update(f"{a.dtype.str}|{a.shape}|".encode())
            h.update(a.data)
        h.update(b"|")
    d = cfg.to_dict()
    h.update(json.dumps([repr(float(voxel)), d["partition"], d["descriptor"], d["sampling"],
                         descriptor is None, __version__], sort_keys=True).encode())
    return h.hexdigest()[:24]


class PreparedEpochs:
    """:func:`~dvf_geo.engine.epoch.prepare_epoch` that keeps its results in ``folder``
    (created on first use); counts its ``hits`` and ``misses`` and names the entries it
    ``used``."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.hits = self.misses = 0
        self.used: list[str] = []

    def __call__(self, xyz: np.ndarray, grey, voxel: float, origin: np.ndarray,
                 cfg: RunConfig, descriptor) -> Epoch:
        path = self.folder / f"{_digest(xyz, grey, voxel, origin, cfg, descriptor)}.npz"
        self.used.append(path.name)
        epoch = self._load(path, len(xyz), voxel)
        if epoch is None:
            with _exclusive(path):          # another process preparing it: its entry
                epoch = self._load(path, len(xyz), voxel)
                if epoch is None:
                    self.misses += 1
                    epoch = prepare_epoch(xyz, grey, voxel, origin, cfg, descriptor)
                    try:             # a store that cannot be written only costs time later
                        self.folder.mkdir(parents=True, exist_ok=True)
                        with atomic_path(path, suffix=".tmp.npz") as tmp:
                            np.savez(tmp, **_arrays(epoch))
                    except OSError:
                        pass
                    return epoch
        self.hits += 1
        return epoch

    @staticmethod
    def _load(path: Path, n: int, voxel: float) -> Epoch | None:
        if not path.is_file():
            return None
        try:
            with np.load(path) as z:
                a = {k: z[k] for k in z.files}
            levels = [a[f"level{k}"] for k in range(int(a["levels"]))]
            ds = Downsampled(a["xyz"], a["grey"] if "grey" in a else None, a["point_voxel"],
                             a["counts"], float(voxel))
            epoch = Epoch(ds, levels, a["normals"], a["neighbours"].astype(np.int64),
                          a["kp"], a["feat"])
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            return None
        return epoch if len(ds.point_voxel) == n else None

    def record(self) -> dict:
        """What a tile's record says of its prepared epochs."""
        return {"hits": self.hits, "misses": self.misses, "used": self.used}


@contextmanager
def _exclusive(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on the entry ``path`` (a lock file beside it, removed when the
    entry exists: whoever waited on it loads the entry first); without one where the file
    system (or the platform) has no locks."""
    try:
        import fcntl

        path.parent.mkdir(parents=True, exist_ok=True)
        lock = path.with_name(f".{path.name}.lock")
        f = open(lock, "ab")
    except (ImportError, OSError):
        yield
        return
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX)
        except OSError:
            pass
        try:
            yield
        finally:
            if path.is_file():
                lock.unlink(missing_ok=True)


def keep_only(folder: str | Path, names: set[str]) -> int:
    """Remove the entries of ``folder`` not named in ``names`` (and the locks a killed
    preparation left); how many entries were removed."""
    removed = 0
    folder = Path(folder)
    for f in folder.glob("*.npz") if folder.is_dir() else ():
        if f.name not in names:
            f.unlink(missing_ok=True)
            removed += 1
    for f in folder.glob(".*.npz.lock") if folder.is_dir() else ():
        f.unlink(missing_ok=True)
    return removed


def _arrays(epoch: Epoch) -> dict[str, np.ndarray]:
    """An epoch's arrays to store (the neighbour indices as int32: the same values)."""
    ds = epoch.ds
    a = {"xyz": ds.xyz, "point_voxel": ds.point_voxel, "counts": ds.counts,
         "normals": epoch.normals, "neighbours": epoch.neighbours.astype(np.int32),
         "kp": epoch.kp, "feat": epoch.feat, "levels": np.array(len(epoch.levels))}
    if ds.grey is not None:
        a["grey"] = ds.grey
    return a | {f"level{k}": lab for k, lab in enumerate(epoch.levels)}
