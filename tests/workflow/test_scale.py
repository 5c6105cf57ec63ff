"""Scale: COPC bounded reads per tile, Dask execution, resume after a killed driver."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from dvf_geo.config import RunConfig, TilingConfig
from dvf_geo.io import read_points
from dvf_geo.io.copc import prepare_copc
from dvf_geo.io.stream import EpochFile
from dvf_geo.workflow.run import run
from dvf_geo.workflow.tiling import CountGrid, plan_from_counts

CFG = RunConfig(tiling=TilingConfig(max_points_per_tile=6_000), max_displacement=5.0)
DIMS = ("DisplacementX", "DisplacementY", "DisplacementZ", "DVFLevel", "DVFPatch", "DVFTile")


@pytest.fixture(scope="module")
def copc_scene(tiny_scene, tmp_path_factory) -> Path:
    """The tiny scene's epochs as COPC files."""
    out = tmp_path_factory.mktemp("copc")
    for epoch in ("source", "target"):
        prepare_copc(tiny_scene / f"{epoch}.laz", out / f"{epoch}.copc.laz")
    return out


@pytest.fixture(scope="module")
def sequential(copc_scene, tmp_path_factory) -> Path:
    """The reference: a tiled run in this process."""
    out = tmp_path_factory.mktemp("seq") / "run"
    run(copc_scene / "source.copc.laz", copc_scene / "target.copc.laz", out, CFG)
    return out


def _same_output(a: Path, b: Path) -> None:
    x, y = read_points(a / "displacements.laz"), read_points(b / "displacements.laz")
    np.testing.assert_array_equal(x.xyz, y.xyz)
    for name in DIMS:
        np.testing.assert_array_equal(x.dims[name], y.dims[name], err_msg=name)


def test_plan_from_counts_bounds_tile_sizes():
    rng = np.random.default_rng(1)
    src = rng.random((30_000, 3)) * [200, 100, 10]
    tgt = src + [0.5, 0, 0]
    grid = CountGrid.covering(np.minimum(src.min(0), tgt.min(0)),
                              np.maximum(src.max(0), tgt.max(0)))
    tiles = plan_from_counts(grid, grid.count(src), grid.count(tgt), 5_000)
    owners = np.sum([t.core_mask(src) for t in tiles], axis=0)
    assert len(tiles) >= 6 and (owners == 1).all()          # every point in one core
    assert max(t.core_mask(src).sum() for t in tiles) < 5_000


def test_epoch_file_counts_and_bounded_reads(copc_scene, tiny_scene):
    laz, copc = EpochFile.open(tiny_scene / "source.laz"), EpochFile.open(
        copc_scene / "source.copc.laz")
    assert copc.copc and not laz.copc and laz.count == copc.count
    grid = CountGrid.covering(laz.lo, laz.hi, cells=64)
    counts = [e.count_grid(grid) for e in (laz, copc)]
    np.testing.assert_array_equal(counts[0], counts[1])
    assert counts[0].sum() == laz.count
    box = (laz.lo + 10, laz.lo + [30, 25, 1e3])
    a, b = laz.read(box), copc.read(box)
    assert 0 < len(a) == len(b) < laz.count
    np.testing.assert_array_equal(np.sort(a.xyz, axis=0), np.sort(b.xyz, axis=0))


def test_copc_run_writes_every_point_once(sequential, copc_scene):
    info = json.loads((sequential / "run.json").read_text())
    assert info["counts"]["tiles"] >= 3 and info["counts"]["tiles_failed"] == 0
    out = read_points(sequential / "displacements.laz")
    src = read_points(copc_scene / "source.copc.laz")
    order = lambda xyz: xyz[np.lexsort(xyz.T)]  # noqa: E731
    np.testing.assert_array_equal(order(out.xyz), order(src.xyz))
    assert info["coverage"] > 0.6


def test_two_dask_workers_equal_the_sequential_run(sequential, copc_scene, tmp_path):
    info = run(copc_scene / "source.copc.laz", copc_scene / "target.copc.laz",
               tmp_path / "dask", CFG, workers=2)
    assert info["execution"]["executor"] == "dask" and info["execution"]["workers"] == 2
    assert len({t["worker_pid"] for t in info["tiles"] if "worker_pid" in t}) == 2
    _same_output(sequential, tmp_path / "dask")


def _run_killing_workers(copc_scene: Path, out: Path, doomed, limit: int) -> tuple[dict, list]:
    """A run on a local cluster while a watcher kills (SIGKILL) each worker that processes a
    task whose key ``doomed(key)`` accepts, ``limit`` times at most; the run's record and
    the killed workers' pids."""
    from dask.distributed import Client

    from dvf_geo.workflow.cluster import local_cluster

    cluster = local_cluster(2)
    client = Client(cluster)
    killed: list[int] = []
    stop = threading.Event()

    def watch():
        deadline = time.time() + 300
        while time.time() < deadline and len(killed) < limit and not stop.is_set():
            for w, keys in client.processing().items():
                if any(doomed(str(k)) for k in keys):
                    pid = client.run(os.getpid, workers=[w])[w]
                    if pid not in killed:
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
            time.sleep(0.1)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        info = run(copc_scene / "source.copc.laz", copc_scene / "target.copc.laz", out, CFG,
                   scheduler=cluster.scheduler_address)
    finally:
        stop.set()
        watcher.join()
        client.close()
        cluster.close()
    return info, killed


def test_killed_worker_task_is_retried(sequential, copc_scene, tmp_path):
    info, killed = _run_killing_workers(copc_scene, tmp_path / "k", lambda key: True, 1)
    assert killed and info["counts"]["tiles_failed"] == 0
    assert killed[0] not in {t.get("worker_pid") for t in info["tiles"]}
    _same_output(sequential, tmp_path / "k")


def test_tile_whose_workers_keep_dying_is_split(sequential, copc_scene, tmp_path):
    """A tile whose workers are killed on every try (as by the OOM killer) is estimated in
    halves; the other tiles are untouched and a resume recomputes nothing."""
    out = tmp_path / "s"
    info, killed = _run_killing_workers(copc_scene, out,
                                        lambda key: key.startswith("dvfgeo-tile-0000-"), 2)
    assert len(killed) == 2 and info["counts"]["tiles_failed"] == 0
    assert info["execution"]["tiles_split"] == 1
    tile0 = next(t for t in info["tiles"] if t["index"] == 0)
    assert tile0["split"] == 2 and [p["status"] for p in tile0["parts"]] == ["done"] * 2
    assert sum(p["core_points"] for p in tile0["parts"]) == tile0["core_points"]
    assert not list((out / ".tiles").glob("*-parts"))
    x, y = read_points(sequential / "displacements.laz"), read_points(out / "displacements.laz")
    np.testing.assert_array_equal(x.xyz, y.xyz)
    other = x.dims["DVFTile"] != 0
    for name in DIMS:
        np.testing.assert_array_equal(x.dims[name][other], y.dims[name][other], err_msg=name)
    est = lambda c: (c.dims["DVFLevel"][~other] > 0).mean()  # noqa: E731
    assert est(y) > est(x) - 0.15
    for product in out.glob("displacements.*"):       # as if killed before the merge
        product.unlink()
    (out / "run.json").unlink()
    again = run(copc_scene / "source.copc.laz", copc_scene / "target.copc.laz", out, CFG)
    assert all(t.get("resumed") for t in again["tiles"])
    z = read_points(out / "displacements.laz")
    for name in DIMS:
        np.testing.assert_array_equal(y.dims[name], z.dims[name], err_msg=name)


def test_killed_driver_resumes_without_recomputing(sequential, copc_scene, tmp_path):
    out = tmp_path / "r"
    cmd = [sys.executable, "-m", "dvf_geo.cli", "run", "--source",
           str(copc_scene / "source.copc.laz"), "--target", str(copc_scene / "target.copc.laz"),
           "--out", str(out), "--max-displacement", "5", "--config", str(tmp_path / "c.toml"),
           "-q"]
    (tmp_path / "c.toml").write_text("[tiling]\nmax_points_per_tile = 6000\n")
    proc = subprocess.Popen(cmd)
    deadline = time.time() + 300
    while time.time() < deadline and not list((out / ".tiles").glob("tile_*.npz")):
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)                  # kill -9 after the first tile
    proc.wait()
    finished = {p.name for p in (out / ".tiles").glob("tile_*.npz")}
    assert finished and not (out / "run.json").exists()
    subprocess.run(cmd, check=True)
    info = json.loads((out / "run.json").read_text())
    resumed = {f"tile_{t['index']:04d}" for t in info["tiles"] if t.get("resumed")}
    assert {name.split("-")[0] for name in finished} <= resumed
    _same_output(sequential, out)


def test_points_beyond_wrong_header_bounds_are_kept(tiny_scene, tmp_path):
    import struct

    from dvf_geo.io import write_points

    src = read_points(tiny_scene / "source.laz")
    path = write_points(tmp_path / "source.las", src)
    with open(path, "r+b") as fh:               # a writer that left the header's max x short
        fh.seek(179)
        max_x = struct.unpack("<d", fh.read(8))[0]
        fh.seek(179)
        fh.write(struct.pack("<d", max_x - 5.0))
    assert EpochFile.open(path).hi[0] == max_x - 5.0
    info = run(path, tiny_scene / "target.laz", tmp_path / "o", CFG)
    assert info["counts"]["source_points"] == len(src) and info["counts"]["tiles"] >= 3


def _resumable(sequential, out: Path) -> list[Path]:
    """A copy of the finished run, as if killed just before the merge: its tile results."""
    import shutil

    shutil.copytree(sequential, out)
    for product in out.glob("displacements.*"):
        product.unlink()
    (out / "run.json").unlink()
    return sorted((out / ".tiles").glob("tile_*.npz"))


def test_a_resume_checks_each_tile_result_once(sequential, copc_scene, tmp_path, monkeypatch):
    from dvf_geo.workflow import tasks

    stored = _resumable(sequential, tmp_path / "r")
    checked = []
    digest = tasks._digest
    monkeypatch.setattr(tasks, "_digest", lambda data: checked.append(1) or digest(data))
    run(copc_scene / "source.copc.laz", copc_scene / "target.copc.laz", tmp_path / "r", CFG)
    assert len(checked) == len(stored)            # at the start, not again at the merge
    _same_output(sequential, tmp_path / "r")


def test_a_tile_result_damaged_after_the_start_is_caught_at_the_merge(
        sequential, copc_scene, tmp_path, monkeypatch):
    from dvf_geo.workflow import run as run_module

    stored = _resumable(sequential, tmp_path / "m")
    merge = run_module.merge

    def damage_then_merge(*args, **kwargs):
        raw = bytearray(stored[1].read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        stored[1].write_bytes(bytes(raw))
        return merge(*args, **kwargs)

    monkeypatch.setattr(run_module, "merge", damage_then_merge)
    logs = []
    run(copc_scene / "source.copc.laz", copc_scene / "target.copc.laz", tmp_path / "m", CFG,
        log=logs.append)
    assert sum("not usable" in m for m in logs) == 1
    _same_output(sequential, tmp_path / "m")


def test_damaged_tile_results_are_recomputed_not_trusted(sequential, copc_scene, tmp_path):
    out = tmp_path / "d"
    stored = _resumable(sequential, out)
    assert len(stored) >= 3
    first = stored[0].read_bytes()
    stored[0].write_bytes(first[: len(first) // 2])                          # cut short
    raw = bytearray(stored[1].read_bytes())
    raw[len(raw) // 2] ^= 0xFF                                               # one bit flip
    stored[1].write_bytes(bytes(raw))
    stored[2].write_bytes(first)                         # another tile's result in its place
    logs = []
    info = run(copc_scene / "source.copc.laz", copc_scene / "target.copc.laz", out, CFG,
               log=logs.append)
    damaged = [m for m in logs if "not usable" in m]
    assert len(damaged) == 3 and all("computing the tile again" in m for m in damaged)
    assert any("another tile" in m for m in damaged)
    resumed = {t["index"] for t in info["tiles"] if t.get("resumed")}
    assert len(resumed) == len(info["tiles"]) - 3
    _same_output(sequential, out)
