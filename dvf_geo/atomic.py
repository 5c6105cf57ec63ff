"""Safe output: atomic files (temporary name, rename when complete), JSON, output folders."""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from .errors import OutputExistsError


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


def prepare_out_dir(out: str | os.PathLike, products: tuple[str, ...], overwrite: bool,
                    create: bool = True) -> Path:
    """Check (and create) an output folder; refuse to replace products without ``overwrite``.

    With ``create=False`` only the check is made, so bad inputs found later leave nothing.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputExistsError("output exists and is not a folder", out)
    existing = [p for p in products if (out / p).exists()]
    if existing and not overwrite:
        raise OutputExistsError(f"output exists ({', '.join(existing)}; "
                                "use --overwrite to replace it)", out)
    if create:
        out.mkdir(parents=True, exist_ok=True)
        for p in existing:
            (out / p).unlink()
    return out


def write_json(path: str | os.PathLike, data: dict) -> Path:
    """Write JSON atomically (temporary name, then rename)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, default=str))
    return path
