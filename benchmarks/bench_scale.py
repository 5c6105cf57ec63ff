"""Benchmark the scale path: simulated epochs of millions of points, COPC, Dask workers.

For each size: simulate a scene without images (the large preset's density over a larger
slope, seed not used for tuning), convert both epochs to COPC (``dvfgeo prepare``), then run
``dvfgeo run --mode 3d --workers N`` for each N as a separate process, sampling the resident
memory of the driver and of every worker process. Each run is scored against the truth.
``--kill-test`` also kills the driver (SIGKILL) of a 2-worker run once some tiles are done,
restarts it and compares the output with the uninterrupted run's.

Usage::

    python benchmarks/bench_scale.py --points 2e6 8e6 20e6 --workers 1 2 \
        [--seed 303] [--kill-test] [--out bench_scale]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import psutil

from dvf_geo.products.evaluate import evaluate
from dvf_geo.simulate import PRESETS, simulate

DVFGEO = [sys.executable, "-m", "dvf_geo.cli"]


def scaled_preset(points: int):
    """The large preset's density and layout over an area grown with the point count."""
    base = PRESETS["large"]
    f = float(np.sqrt(points / base.points))
    return replace(base, points=int(points), width=base.width * f, length=base.length * f,
                   distance=base.distance * f, n_boulders=int(round(base.n_boulders * f * f)))


class MemoryMonitor(threading.Thread):
    """Samples the resident memory of a process and its descendants every 0.5 s."""

    def __init__(self, pid: int) -> None:
        super().__init__(daemon=True)
        self.root = psutil.Process(pid)
        self.driver = self.worker = self.total = 0
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                kids = self.root.children(recursive=True)
                drv = self.root.memory_info().rss
                rss = [k.memory_info().rss for k in kids if k.is_running()]
            except psutil.Error:
                break
            self.driver = max(self.driver, drv)
            self.worker = max([self.worker, *rss])
            self.total = max(self.total, drv + sum(rss))
            time.sleep(0.5)


def timed(cmd: list[str], kill_when=None) -> tuple[float, MemoryMonitor, int]:
    """Run ``cmd``; return (wall s, memory monitor, return code). ``kill_when()`` true:
    the process is killed with SIGKILL."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd)
    mon = MemoryMonitor(proc.pid)
    mon.start()
    while proc.poll() is None:
        if kill_when is not None and kill_when():
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.2)
    rc = proc.wait()
    mon.stop.set()
    mon.join()
    return time.perf_counter() - t, mon, rc


def gb(x: int) -> str:
    return f"{x / 2**30:.2f}"


def _same(a: Path, b: Path) -> bool:
    from dvf_geo.io import read_points

    x, y = read_points(a), read_points(b)
    return bool(np.array_equal(x.xyz, y.xyz) and all(
        np.array_equal(x.dims[k], y.dims[k], equal_nan=True)
        for k in ("DisplacementX", "DisplacementY", "DisplacementZ", "DVFLevel")))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", nargs="+", type=float, default=[2e6])
    ap.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--seed", type=int, default=303)
    ap.add_argument("--kill-test", action="store_true")
    ap.add_argument("--out", default="bench_scale")
    args = ap.parse_args()
    root = Path(args.out)
    root.mkdir(exist_ok=True)
    rows, sims = [], []
    for n in args.points:
        name = f"scale-{n / 1e6:g}M"
        scene = root / name
        if not (scene / "scene.json").exists():
            t = time.perf_counter()
            info = simulate(scene, scaled_preset(int(n)), args.seed, overwrite=True,
                            images=False)
            sims.append(f"| {name} | {info['points']['source']:,} | {info['points']['target']:,}"
                        f" | {info['mean_resolution_m']:.3f} | {time.perf_counter() - t:.0f} |")
        for epoch in ("source", "target"):
            copc = scene / f"{epoch}.copc.laz"
            if not copc.exists():
                wall, mon, _ = timed([*DVFGEO, "prepare", str(scene / f"{epoch}.laz"),
                                      str(copc), "-q"])
                print(f"{name}: prepare {epoch} {wall:.0f} s, peak {gb(mon.total)} GB",
                      flush=True)
        for w in args.workers:
            out = root / f"{name}-w{w}"
            cmd = [*DVFGEO, "run", "--source", str(scene / "source.copc.laz"), "--target",
                   str(scene / "target.copc.laz"), "--out", str(out), "--mode", "3d",
                   "--workers", str(w), "--overwrite", "-q"]
            wall, mon, rc = timed(cmd)
            if rc != 0:
                rows.append(f"| {name} | - | {w} | - | failed (exit {rc}) | | | | | | |")
                continue
            info = json.loads((out / "run.json").read_text())
            rep = evaluate(out / "displacements.laz", scene)["overall"]
            rows.append(f"| {name} | {info['counts']['source_points']:,} | {w} | "
                        f"{info['counts']['tiles']} | {wall:.0f} | "
                        f"{wall / info['counts']['source_points'] * 1e6:.0f} | "
                        f"{gb(mon.driver)} | {gb(mon.worker)} | {gb(mon.total)} | "
                        f"{rep['coverage']:.3f} | {rep['accurate_coverage']:.3f} |")
            print(rows[-1], flush=True)
        if args.kill_test:
            ref, out = root / f"{name}-w2", root / f"{name}-killed"
            cmd = [*DVFGEO, "run", "--source", str(scene / "source.copc.laz"), "--target",
                   str(scene / "target.copc.laz"), "--out", str(out), "--mode", "3d",
                   "--workers", "2", "--overwrite", "-q"]
            tiles = out / ".tiles"
            done = lambda: len(list(tiles.glob("tile_*.npz"))) >= 2  # noqa: E731
            timed(cmd, kill_when=done)
            before = len(list(tiles.glob("tile_*.npz")))
            cmd.remove("--overwrite")
            wall, _, rc = timed(cmd)
            info = json.loads((out / "run.json").read_text())
            resumed = sum(bool(t.get("resumed")) for t in info["tiles"])
            same = _same(ref / "displacements.laz", out / "displacements.laz")
            print(f"kill test {name}: killed after {before} finished tiles; the restart "
                  f"resumed {resumed} of {info['counts']['tiles']} tiles, took {wall:.0f} s, "
                  f"output identical to the uninterrupted run: {same}", flush=True)
    if sims:
        print("\n| scene | source points | target points | mean res. (m) | simulate s |")
        print("|---|---|---|---|---|")
        print("\n".join(sims))
    print("\n| scene | source points | workers | tiles | wall s | us per point | driver peak GB "
          "| worker peak GB | total peak GB | coverage | accurate |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print(f"\ncpu count {os.cpu_count()}")


if __name__ == "__main__":
    main()
