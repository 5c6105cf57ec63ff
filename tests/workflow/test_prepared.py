"""Epochs prepared once: the store returns what preparing again would; the shared frame."""

from __future__ import annotations

import dataclasses

import numpy as np

from dvf_geo.config import RunConfig
from dvf_geo.engine.descriptors import make_descriptor
from dvf_geo.engine.epoch import prepare_epoch
from dvf_geo.workflow.prepared import PreparedEpochs, keep_only
from dvf_geo.workflow.tasks import Frame
from dvf_geo.workflow.tiling import Tile


def _surface(seed: int = 0, n: int = 4000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0.0, 12.0, (n, 2))
    z = 0.3 * np.sin(xy[:, 0]) + 0.2 * np.cos(1.7 * xy[:, 1]) + rng.normal(0, 0.003, n)
    return np.column_stack([xy, z + 1.0])


def _same(a, b) -> None:
    for x, y in zip(dataclasses.astuple(a.ds), dataclasses.astuple(b.ds)):
        if x is not None:
            np.testing.assert_array_equal(x, y)
    for la, lb in zip(a.levels, b.levels, strict=True):
        np.testing.assert_array_equal(la, lb)
    for f in ("normals", "neighbours", "kp", "feat"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)


def test_a_prepared_epoch_is_what_preparing_again_gives(tmp_path):
    cfg, xyz = RunConfig(), _surface()
    args = (xyz, None, 0.15, np.zeros(3), cfg, make_descriptor(cfg.descriptor))
    fresh = prepare_epoch(*args)
    store = PreparedEpochs(tmp_path / "prepared")
    _same(store(*args), fresh)                                  # prepared and kept
    _same(store(*args), fresh)                                  # read back
    assert (store.hits, store.misses) == (1, 1) and len(set(store.used)) == 1
    # anything it depends on changes the entry: other points, voxel edge or settings
    other = dataclasses.replace(cfg, partition=dataclasses.replace(
        cfg.partition, **{f.name: getattr(cfg.partition, f.name) * 2
                          for f in dataclasses.fields(cfg.partition)
                          if isinstance(getattr(cfg.partition, f.name), float)}))
    store(xyz + 1e-3, *args[1:])
    store(xyz, None, 0.2, *args[3:])
    store(xyz, None, 0.15, np.zeros(3), other, args[5])
    assert store.hits == 1 and len(list((tmp_path / "prepared").glob("*.npz"))) == 4
    # a damaged entry is prepared again and replaced
    entry = tmp_path / "prepared" / store.used[0]
    entry.write_bytes(b"damaged")
    _same(store(*args), fresh)
    assert store.misses == 5
    _same(PreparedEpochs(tmp_path / "prepared")(*args), fresh)
    assert keep_only(tmp_path / "prepared", {store.used[0]}) == 3
    assert [f.name for f in (tmp_path / "prepared").glob("*.npz")] == [store.used[0]]


def test_an_epoch_missed_by_two_at_once_is_prepared_once(tmp_path, monkeypatch):
    """Two pairs that miss the same entry at the same time: the first prepares it, the
    other waits for its entry (a lock beside it, gone once the entry is there)."""
    import threading
    import time

    from dvf_geo.workflow import prepared

    calls = []

    def slow(*args):
        calls.append(threading.get_ident())
        time.sleep(0.3)                       # long enough for the other to arrive
        return prepare_epoch(*args)

    monkeypatch.setattr(prepared, "prepare_epoch", slow)
    cfg, xyz = RunConfig(), _surface(2)
    args = (xyz, None, 0.15, np.zeros(3), cfg, make_descriptor(cfg.descriptor))
    stores = [PreparedEpochs(tmp_path / "prepared") for _ in range(2)]
    results = [None, None]

    def one(k):
        results[k] = stores[k](*args)

    threads = [threading.Thread(target=one, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1
    assert sorted((s.hits, s.misses) for s in stores) == [(0, 1), (1, 0)]
    _same(results[0], results[1])
    assert [f.name for f in (tmp_path / "prepared").iterdir()] == [stores[0].used[0]]


def test_a_store_that_cannot_be_written_only_prepares(tmp_path):
    cfg, xyz = RunConfig(), _surface(1)
    (tmp_path / "file").write_text("not a folder")
    store = PreparedEpochs(tmp_path / "file" / "prepared")
    epoch = store(xyz, None, 0.15, np.zeros(3), cfg, None)
    assert store.misses == 1 and len(epoch.kp) == 0          # no descriptor: no key points


def test_a_frame_starts_each_tile_at_its_context_corner():
    frame = Frame((10.0, 20.0, -5.0), 0.1)
    inner = Tile(3, (0, 1), (50.0, 60.0), (80.0, 90.0), (False, False))
    np.testing.assert_array_equal(frame.at(inner, 4.0), [46.0, 56.0, -5.0])
    edge = Tile(0, (0, 2), (-np.inf, 21.0), (40.0, np.inf), (False, True))   # outer edges
    np.testing.assert_array_equal(frame.at(edge, 4.0), [10.0, 20.0, 17.0])
    assert frame.to_dict() == {"origin": [10.0, 20.0, -5.0], "voxel": 0.1}
