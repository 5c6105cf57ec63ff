"""Row-wise work on two threads gives what one call gives."""

from __future__ import annotations

import numpy as np

from dvf_geo import parallel


def _rows(a: np.ndarray, b: np.ndarray):
    lam, V = np.linalg.eigh(a)
    return lam * b[:, None], V


def test_rows_split_over_threads_give_one_calls_result(monkeypatch):
    rng = np.random.default_rng(0)
    m = rng.normal(size=(parallel.MIN_ROWS + 7, 3, 3))
    a, b = m @ m.transpose(0, 2, 1), rng.normal(size=len(m))
    whole = _rows(a, b)
    monkeypatch.setattr(parallel, "cores", lambda: 2)
    split = parallel.by_rows(_rows, a, b)
    for x, y in zip(whole, split, strict=True):
        np.testing.assert_array_equal(x, y)
    single = parallel.by_rows(lambda x: x.sum(axis=(1, 2)), a)       # one array out
    np.testing.assert_array_equal(single, a.sum(axis=(1, 2)))
    monkeypatch.setattr(parallel, "cores", lambda: 1)                 # one core: one call
    calls = []
    parallel.by_rows(lambda x: calls.append(len(x)) or x, a)
    assert calls == [len(a)]


def test_two_calls_at_once_run_beside_each_other_where_two_cores_are_free(monkeypatch):
    import threading

    where = []

    def first():
        where.append(("first", threading.current_thread() is threading.main_thread()))
        return 1

    def second():
        where.append(("second", threading.current_thread() is threading.main_thread()))
        return "b"

    monkeypatch.setattr(parallel, "cores", lambda: 2)
    assert parallel.at_once(first, second) == (1, "b")
    assert sorted(where) == [("first", False), ("second", True)]
    monkeypatch.setattr(parallel, "cores", lambda: 1)                 # one core: in turn
    where.clear()
    assert parallel.at_once(first, second) == (1, "b")
    assert where == [("first", True), ("second", True)]


def test_planes_and_cylinders_split_over_threads_are_unchanged(monkeypatch):
    """The engine's row-wise users (the local planes, the cylinders' sides) give on two
    threads what they give on one."""
    from scipy.spatial import cKDTree

    from dvf_geo.engine.normal_distance import cylinder_distance
    from dvf_geo.engine.partition import local_planes

    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 10, size=(3000, 2))
    src = np.column_stack([xy, 0.1 * np.sin(xy[:, 0]) + rng.normal(0, 0.005, 3000)])
    tgt = src + [0.0, 0.0, 0.05] + rng.normal(0, 0.005, src.shape)
    which = np.arange(0, 3000, 3)

    def both():
        mean, normal = local_planes(src, 12)
        tn = local_planes(tgt, 12)[1]
        return (mean, normal) + cylinder_distance(src, normal, which, cKDTree(src),
                                                  cKDTree(tgt), tgt, tn, 0.2, 1.0)

    monkeypatch.setattr(parallel, "cores", lambda: 1)
    one = both()
    monkeypatch.setattr(parallel, "cores", lambda: 2)
    monkeypatch.setattr(parallel, "MIN_ROWS", 100)
    two = both()
    assert np.isfinite(one[2]).mean() > 0.9
    for x, y in zip(one, two, strict=True):
        np.testing.assert_array_equal(x, y)


def test_idle_openmp_threads_sleep_unless_the_user_says_otherwise():
    """dvf_geo makes idle OpenMP threads wait passively (two workers on two cores would
    otherwise spin on each other's time), and passes it to Dask workers; a user's own
    OMP_WAIT_POLICY stands."""
    import os
    import subprocess
    import sys

    code = ("import os, dvf_geo; from dvf_geo.workflow import cluster; "
            "print(os.environ['OMP_WAIT_POLICY'], cluster._WAIT)")
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["PASSIVE", "PASSIVE"]
    out = subprocess.run([sys.executable, "-c", code], env=env | {"OMP_WAIT_POLICY": "ACTIVE"},
                         capture_output=True, text=True, check=True).stdout.split()
    assert out == ["ACTIVE", "ACTIVE"]
