"""A tiled run under a real memory limit: the kernel's out-of-memory killer, not a mock.

The run is started in a new memory control group (cgroup v1 or v2, below this process's
own; needs root and a writable cgroup file system) whose limit is ``--limit`` (default:
``--share`` of the peak of the uninterrupted reference run, measured in its own control
group). Three runs of the same small simulated scene, tiled:

1. the reference, without a limit (its peak sets the default limit);
2. with the defaults under the limit: the budget is then a share of the control group's
   limit, so the run either fits (fewer workers) or stops before any work with a one-line
   error;
3. with ``--memory`` far above the limit (a user who overrides the budget): workers are
   killed by the kernel, and each tile whose workers keep dying is estimated again in parts.

Prints, for each run, its exit status (or that the kernel killed the driver itself), wall
time, the kernel's out-of-memory kills in the group, the tiles split, and, against the
reference, the tiles that are bit-identical and the share of points with an estimate.

Usage::

    python benchmarks/bench_oom.py [--workers 2] [--seed 707] [--out bench_oom]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np

from bench_kill import command, tiled_scene
from dvf_geo.io import read_points



class Group:
    """A memory control group below this process's own (v2 or v1)."""

    def __init__(self, name: str) -> None:
        lines = Path("/proc/self/cgroup").read_text().splitlines()
        v1 = [ln.split(":", 2)[2] for ln in lines if "memory" in ln.split(":")[1].split(",")]
        v2 = [ln.split(":", 2)[2] for ln in lines if ln.split(":")[1] == ""]
        if v1:
            self.path = Path("/sys/fs/cgroup/memory", v1[0].strip("/"), name)
            self.limit_file, self.peak_file = "memory.limit_in_bytes", "memory.max_usage_in_bytes"
        elif v2:
            root = next(r for r in ("/sys/fs/cgroup", "/sys/fs/cgroup/unified")
                        if Path(r, "cgroup.controllers").exists())
            self.path = Path(root, v2[0].strip("/"), name)
            self.limit_file, self.peak_file = "memory.max", "memory.peak"
        else:
            raise SystemExit("no memory control group here")
        self.path.mkdir(exist_ok=True)

    def limit(self, size: int | None) -> None:
        text = str(size) if size else ("max" if self.limit_file == "memory.max" else "-1")
        (self.path / self.limit_file).write_text(text)

    def peak(self) -> int:
        return int((self.path / self.peak_file).read_text())

    def kills(self) -> int:
        for name in ("memory.events", "memory.oom_control"):
            f = self.path / name
            if f.exists():
                for line in f.read_text().splitlines():
                    if line.startswith("oom_kill "):
                        return int(line.split()[1])
        return -1

    def run(self, cmd: list[str], log: Path, timeout: float) -> int | None:
        """Run ``cmd`` in the group, its output to ``log``; its exit status (None: it ran
        past ``timeout``). Whatever it leaves running in the group is killed."""
        procs = str(self.path / "cgroup.procs")

        def join() -> None:
            with open(procs, "w") as f:
                f.write(str(os.getpid()))
        with open(log, "w") as out:
            p = subprocess.Popen(cmd, preexec_fn=join, stdout=out, stderr=subprocess.STDOUT)
            try:
                rc = p.wait(timeout)
            except subprocess.TimeoutExpired:
                rc = None
        for pid in (self.path / "cgroup.procs").read_text().split():
            try:
                os.kill(int(pid), signal.SIGKILL)
            except OSError:
                pass
        p.wait()
        return rc

    def remove(self) -> None:
        try:
            self.path.rmdir()
        except OSError:
            pass


def tiles(out: Path) -> dict[int, dict]:
    return {t["index"]: t for t in json.loads((out / "run.json").read_text())["tiles"]}


def compare(ref: Path, out: Path) -> str:
    a, b = read_points(ref / "displacements.laz"), read_points(out / "displacements.laz")
    ta, tb = tiles(ref), tiles(out)
    tile = a.dims["DVFTile"]
    same = 0
    for k in ta:
        sel = tile == k
        same += all(np.array_equal(a.dims[d][sel], b.dims[d][sel], equal_nan=True)
                    for d in a.dims)
    split = [k for k, t in tb.items() if t.get("split")]
    has = np.isfinite(b.dims["DisplacementX"]).mean()
    ref_has = np.isfinite(a.dims["DisplacementX"]).mean()
    return (f"{same} of {len(ta)} tiles bit-identical, split {split}, points with a vector "
            f"{has:.4f} (reference {ref_has:.4f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=707)
    ap.add_argument("--tile-points", type=int, default=40_000)
    ap.add_argument("--share", type=float, default=0.7)
    ap.add_argument("--limit", type=int, default=None, help="bytes (default: see above)")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per run")
    ap.add_argument("--out", default="bench_oom")
    args = ap.parse_args()
    root = Path(args.out)
    scene, config = tiled_scene(root, args.seed, args.tile_points)

    group, peak = Group(f"dvfgeo-bench-oom-{os.getpid()}"), 0
    try:
        runs = [("reference, no limit", root / "reference", ())]
        runs += [("defaults under the limit", root / "defaults", ()),
                 ("--memory 64GB under the limit", root / "override", ("--memory", "64GB"))]
        for k, (what, out, extra) in enumerate(runs):
            shutil.rmtree(out, ignore_errors=True)
            if k == 0:
                group.limit(None)
            elif k == 1:
                limit = args.limit or int(args.share * peak)
                group.limit(limit)
                print(f"limit {limit / 1e9:.2f} GB ({args.share:.0%} of the reference's peak)"
                      if not args.limit else f"limit {limit / 1e9:.2f} GB")
            kills0, t = group.kills(), time.time()
            log = root / f"{out.name}.log"
            rc = group.run(command(scene, out, args.workers, config, *extra, cluster=True), log,
                           args.timeout)
            wall = time.time() - t
            if k == 0:
                peak = group.peak()
            tail = ([ln for ln in log.read_text().splitlines() if "error" in ln] or [""])[-1]
            status = {None: f"still running after {args.timeout:.0f} s",
                      -signal.SIGKILL: "the driver was killed"}.get(rc, f"exit {rc}")
            line = (f"{what}: {status}, {wall:.1f} s, out-of-memory kills "
                    f"{group.kills() - kills0}")
            if k == 0:
                line += f", peak {peak / 1e9:.2f} GB"
            if (out / "run.json").exists():
                ex = json.loads((out / "run.json").read_text())["execution"]
                line += (f", workers {ex.get('workers')}, tiles split {ex.get('tiles_split')}"
                         + ("" if k == 0 else "; " + compare(root / "reference", out)))
            elif tail:
                line += f"; {tail}"
            print(line, flush=True)
    finally:
        group.remove()


if __name__ == "__main__":
    main()
