"""How many cores a process may use, and row-wise work split over two threads.

numpy's batched linear algebra and ``einsum`` release the interpreter, so a function that
treats every row of its arrays alone (a covariance per point, its eigendecomposition) runs
on both cores when its rows are split in two. Not inside a Dask worker: the workers already
keep the cores busy.
"""

from __future__ import annotations

import os
import sys
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, TypeVar

import numpy as np

A = TypeVar("A")
B = TypeVar("B")

#: Below this many rows one thread does it (the split costs more than it saves).
MIN_ROWS = 40_000


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:          # not on Linux
        return os.cpu_count() or 1


def in_dask_worker() -> bool:
    """Whether this process is a Dask worker."""
    if "distributed" not in sys.modules:
        return False
    from distributed import get_worker
    try:
        get_worker()
    except ValueError:
        return False
    return True


def two_free() -> bool:
    """Whether two cores are free for this process's own threads."""
    return cores() >= 2 and not in_dask_worker()


def at_once(first: Callable[[], A], second: Callable[[], B]) -> tuple[A, B]:
    """``first()`` and ``second()``, two independent calls (neither reads what the other
    writes), the first on a second thread where two cores are free: the same results as
    one after the other."""
    if not two_free():
        return first(), second()
    with ThreadPoolExecutor(1) as pool:
        pending = pool.submit(first)
        b = second()
        return pending.result(), b


def by_rows(fn: Callable, *arrays: np.ndarray):
    """``fn(*arrays)`` for a ``fn`` whose every output row depends only on the same row of
    its inputs (an array or a tuple of arrays out): the first half of the rows on a second
    thread where two cores are free, so the result is the same as in one call."""
    n = len(arrays[0])
    if n < MIN_ROWS or not two_free():
        return fn(*arrays)
    cut = n // 2
    with ThreadPoolExecutor(1) as pool:
        first = pool.submit(fn, *(a[:cut] for a in arrays))
        second = fn(*(a[cut:] for a in arrays))
        first = first.result()
    if isinstance(first, tuple):
        return tuple(np.concatenate([a, b]) for a, b in zip(first, second))
    return np.concatenate([first, second])
