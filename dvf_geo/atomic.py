"""Safe output: atomic files (temporary name, rename when complete), JSON, output folders."""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from .errors import OutputError, OutputExistsError, output_fault


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary sibling of ``path``; rename it to ``path`` if the block succeeds.

    Nothing that looks finished is left behind when the block fails: the temporary file
    is removed. ``suffix`` ends the temporary name (e.g. ``.tmp.npz`` for numpy).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextmanager
def output_faults(out: str | os.PathLike) -> Iterator[None]:
    """Turn an OS error that means the output cannot be written (a full or read-only file
    system, the folder removed) into a one-line :class:`OutputError` naming ``out``."""
    try:
        yield
    except OSError as exc:
        fault = output_fault(exc, out)
        if fault is None:
            raise
        raise fault from None


@contextmanager
def staged_products(out: str | os.PathLike, products: tuple[str, ...],
                    mark: str = "run.json") -> Iterator[Path]:
    """Yield a staging folder inside ``out`` to write the products into. When the block
    succeeds they replace the previous products together (``mark``, the sign of a
    finished run, last; previous products this run did not write are removed); when it
    fails, the previous products are left as they were."""
    import shutil

    out = Path(out)
    for old in out.glob(".staging-*"):     # a killed run's (callers hold the run lock)
        shutil.rmtree(old, ignore_errors=True)
    stage = out / f".staging-{os.getpid()}"
    stage.mkdir()
    try:
        yield stage
        (out / mark).unlink(missing_ok=True)
        for p in sorted(products, key=lambda p: p == mark):            # the mark last
            if (stage / p).exists():
                os.replace(stage / p, out / p)
            else:
                (out / p).unlink(missing_ok=True)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def prepare_out_dir(out: str | os.PathLike, products: tuple[str, ...], overwrite: bool,
                    create: bool = True, keep: bool = False) -> Path:
    """Check (and create) an output folder; refuse to replace products without ``overwrite``.

    With ``create=False`` only the check is made, so bad inputs found later leave nothing.
    Existing products are removed (``overwrite``) unless ``keep``: products written through
    :func:`staged_products` replace them only once they are complete.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputExistsError("output exists and is not a folder", out)
    existing = [p for p in products if (out / p).exists()]
    if existing and not overwrite:
        raise OutputExistsError(f"output exists ({', '.join(existing)}; "
                                "use --overwrite to replace it)", out)
    if create:
        try:
            out.mkdir(parents=True, exist_ok=True)
            probe = out / f".dvfgeo-write-test-{os.getpid()}"
            probe.write_bytes(b"")
            probe.unlink()
            if not keep:
                for p in existing:
                    (out / p).unlink()
        except OSError as exc:
            raise _unwritable(out, exc) from None
    return out


def _unwritable(out: str | os.PathLike, exc: OSError) -> OutputError:
    return OutputError(f"cannot write to the output folder ({exc.strerror or exc})", out)


@contextmanager
def run_lock(out: str | os.PathLike) -> Iterator[None]:
    """Hold ``OUT/.dvfgeo.lock`` for the block: a second run into the same folder gets a
    one-line :class:`OutputError`. The lock is the operating system's (``flock``), so a
    killed run leaves none behind."""
    import fcntl

    path = Path(out) / ".dvfgeo.lock"
    try:
        Path(out).mkdir(parents=True, exist_ok=True)
        fh = open(path, "a+")
    except OSError as exc:
        raise _unwritable(out, exc) from None
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            owner = fh.read().strip() or "unknown"
            raise OutputError(f"another dvfgeo run (pid {owner}) is writing to this folder",
                              out) from None
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))
        fh.flush()
        yield
    finally:
        fh.close()


def check_free_space(out: str | os.PathLike, needed: int) -> None:
    """Raise :class:`OutputError` where the folder's file system has less than ``needed``
    bytes free."""
    import shutil

    free = shutil.disk_usage(out).free
    if free < needed:
        raise OutputError(f"{free / 1e9:.2f} GB free, the products and tile results need "
                          f"about {needed / 1e9:.2f} GB", out)


def write_json(path: str | os.PathLike, data: dict) -> Path:
    """Write JSON atomically (temporary name, then rename)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, default=str))
    return path
