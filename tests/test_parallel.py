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
