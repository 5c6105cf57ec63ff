"""Kill a tiled run at random moments and resume it: the output must be bit-identical.

A small simulated scene (seed not used for tuning) is run once without interruption, with
tiles of ``--tile-points`` points. Then, ``--kills`` times, the same run into a fresh folder
is killed with SIGKILL after a random delay (uniform over the uninterrupted run's wall
time): the driver, or (with ``--workers 2``, every other time) one Dask worker process, and
once that worker is gone also the driver. The run is then started again with the same
command until it finishes, and its ``displacements.laz`` is compared with the reference,
every dimension of every point. Prints one line per kill and the count of identical
outputs.

Usage::

    python benchmarks/bench_kill.py [--kills 20] [--workers 2] [--seed 707] [--out bench_kill]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil

from dvf_geo.io import read_points
from dvf_geo.simulate import simulate

DVFGEO = [sys.executable, "-m", "dvf_geo.cli"]


def tiled_scene(root: Path, seed: int, tile_points: int) -> tuple[Path, Path]:
    """The small simulated scene of ``seed`` under ``root`` (made once) and a configuration
    file with tiles of ``tile_points`` points."""
    root.mkdir(exist_ok=True)
    scene = root / "scene"
    if not (scene / "scene.json").exists():
        simulate(scene, "small", seed, overwrite=True, images=False)
    config = root / "tiles.toml"
    config.write_text(f"[tiling]\nmax_points_per_tile = {tile_points}\n")
    return scene, config


def command(scene: Path, out: Path, workers: int, config: Path, *extra: str,
            cluster: bool = False) -> list[str]:
    """``dvfgeo run`` of the scene into ``out``; on Dask workers where ``workers`` > 1 (or
    ``cluster``: also a cluster of one)."""
    cmd = [*DVFGEO, "run", "--source", str(scene / "source.laz"), "--target",
           str(scene / "target.laz"), "--out", str(out), "--config", str(config), "-q",
           "--progress", "none"]
    return cmd + (["--workers", str(workers)] if workers > 1 or cluster else []) + list(extra)


def identical(a: Path, b: Path) -> bool:
    x, y = read_points(a / "displacements.laz"), read_points(b / "displacements.laz")
    if not np.array_equal(x.xyz, y.xyz) or set(x.dims) != set(y.dims):
        return False
    return all(np.array_equal(x.dims[k], y.dims[k], equal_nan=True) for k in x.dims)


def kill_after(cmd: list[str], delay: float, worker: bool) -> str:
    """Start ``cmd``; after ``delay`` s kill a worker (then the driver) or the driver."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t = time.time()
    while time.time() - t < delay and proc.poll() is None:
        time.sleep(0.02)
    if proc.poll() is not None:
        return "finished before the kill"
    what = "driver"
    if worker:
        kids = [k for k in psutil.Process(proc.pid).children(recursive=True)
                if "distributed" in " ".join(k.cmdline()) or "spawn" in " ".join(k.cmdline())]
        if kids:
            kids[-1].kill()
            what = "worker, then driver"
            time.sleep(0.5)
    for k in psutil.Process(proc.pid).children(recursive=True):
        k.kill()
    proc.kill()
    proc.wait()
    return what


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--seed", type=int, default=707)
    ap.add_argument("--tile-points", type=int, default=20_000)
    ap.add_argument("--out", default="bench_kill")
    args = ap.parse_args()
    root = Path(args.out)
    scene, config = tiled_scene(root, args.seed, args.tile_points)
    ref = root / "reference"
    shutil.rmtree(ref, ignore_errors=True)
    t = time.time()
    subprocess.run(command(scene, ref, args.workers, config), check=True)
    wall = time.time() - t
    rng = np.random.default_rng(args.seed)
    same = 0
    for k in range(args.kills):
        out = root / f"killed-{k:02d}"
        shutil.rmtree(out, ignore_errors=True)
        cmd = command(scene, out, args.workers, config)
        delay = float(rng.uniform(0.0, 0.95 * wall))
        what = kill_after(cmd, delay, args.workers > 1 and k % 2 == 1)
        stored = len(list((out / ".tiles").glob("tile_*.npz")))
        rc = 0 if (out / "run.json").exists() else \
            subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode
        ok = rc == 0 and identical(ref, out)
        same += ok
        print(f"kill {k + 1}: {what} after {delay:.1f} s of {wall:.1f} s, {stored} tile(s) "
              f"stored; resumed: exit {rc}, {'identical' if ok else 'DIFFERENT'}", flush=True)
        shutil.rmtree(out, ignore_errors=True)
    print(f"{same} of {args.kills} killed and resumed runs identical to the uninterrupted one")


if __name__ == "__main__":
    main()
