"""The descriptor search within a spatial radius (dvf_geo.engine.search)."""

from __future__ import annotations

import numpy as np
import pytest

from dvf_geo.engine import search
from dvf_geo.engine.search import descriptor_neighbours


def _cloud(n: int, dim: int = 16, seed: int = 0, clusters: int = 40):
    """Points on a 40 x 40 m plane with clustered unit descriptors; targets are the
    sources shifted by 0.5 m with slightly perturbed descriptors."""
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(0, 40, (n, 2)), rng.normal(0, 0.05, n)])
    centre = rng.normal(size=(clusters, dim))
    f = centre[rng.integers(0, clusters, n)] + 0.3 * rng.normal(size=(n, dim))
    g = f + 0.05 * rng.normal(size=(n, dim))
    unit = lambda a: (a / np.linalg.norm(a, axis=1, keepdims=True)).astype(np.float32)  # noqa
    return xyz, unit(f), xyz + [0.5, 0.0, 0.0], unit(g)


def _brute(q, qf, t, tf, radius, k):
    cost = 2.0 - 2.0 * (qf @ tf.T)
    d = np.linalg.norm(q[:, None] - t[None], axis=2)
    cost[d > radius] = np.inf
    out = set()
    for i, row in enumerate(cost):
        for j in np.argsort(row, kind="stable")[:k]:
            if np.isfinite(row[j]):
                out.add((i, int(j)))
    return out


@pytest.mark.parametrize("radius", [1.5, 6.0])
def test_exact_search_is_brute_force(radius):
    q, qf, t, tf = _cloud(1500)
    i, j, c = descriptor_neighbours(q, qf, t, tf, radius, 2, "exact")
    assert set(zip(i.tolist(), j.tolist())) == _brute(q, qf, t, tf, radius, 2)
    assert np.all(np.linalg.norm(q[i] - t[j], axis=1) <= radius)
    assert np.all(np.diff(i) >= 0)                   # sorted by query, then cost
    same = np.flatnonzero(np.diff(i) == 0)
    assert np.all(c[same + 1] >= c[same])


def test_blocks_do_not_change_the_answer(monkeypatch):
    q, qf, t, tf = _cloud(1500)
    full = descriptor_neighbours(q, qf, t, tf, 8.0, 2, "inverted")
    exact = descriptor_neighbours(q, qf, t, tf, 8.0, 2, "exact")
    monkeypatch.setattr(search, "BLOCK", 500)
    for before, search_ in ((full, "inverted"), (exact, "exact")):
        after = descriptor_neighbours(q, qf, t, tf, 8.0, 2, search_)
        np.testing.assert_array_equal(before[0], after[0])
        np.testing.assert_array_equal(before[1], after[1])
        np.testing.assert_allclose(before[2], after[2], atol=1e-5)    # float32 sums


def test_inverted_file_finds_most_true_matches_and_respects_the_radius():
    q, qf, t, tf = _cloud(6000, seed=1)
    i, j, _ = descriptor_neighbours(q, qf, t, tf, 30.0, 1, "inverted", seed=3)
    assert np.all(np.linalg.norm(q[i] - t[j], axis=1) <= 30.0)
    ei, ej, _ = descriptor_neighbours(q, qf, t, tf, 30.0, 1, "exact")
    exact = dict(zip(ei.tolist(), ej.tolist()))
    agree = np.mean([exact.get(a) == b for a, b in zip(i.tolist(), j.tolist())])
    assert len(i) > 0.95 * len(q) and agree > 0.8
    # fixed seed: the same answer twice
    again = descriptor_neighbours(q, qf, t, tf, 30.0, 1, "inverted", seed=3)
    np.testing.assert_array_equal(again[1], j)


def test_auto_is_exact_for_a_small_radius_and_bounded_for_a_large_one(monkeypatch):
    q, qf, t, tf = _cloud(6000, seed=2)
    small = descriptor_neighbours(q, qf, t, tf, 1.0, 2, "auto")
    for a, b in zip(small, descriptor_neighbours(q, qf, t, tf, 1.0, 2, "exact")):
        np.testing.assert_array_equal(a, b)
    looked = []
    real = search._inverted_blocks
    monkeypatch.setattr(search, "_inverted_blocks",
                        lambda *a: (looked.append(len(qi) * len(ti)) or (qi, ti)
                                    for qi, ti in real(*a)))
    descriptor_neighbours(q, qf, t, tf, 100.0, 2, "auto")
    assert looked and sum(looked) < 3 * search.CANDIDATES * len(q)


def test_empty_inputs():
    q, qf, t, tf = _cloud(10)
    assert all(len(a) == 0 for a in descriptor_neighbours(q[:0], qf[:0], t, tf, 1.0, 2))
    assert all(len(a) == 0 for a in descriptor_neighbours(q, qf, t[:0], tf[:0], 1.0, 2))
