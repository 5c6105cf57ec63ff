"""Benchmark the simulator: generation time, points and images per preset.

Usage: python benchmarks/bench_simulate.py [--presets small medium large] [--seeds 0]
Writes a Markdown table on stdout.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

from dvf_geo.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--presets", nargs="+", default=["small", "medium", "large"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    args = ap.parse_args()
    print("| preset | seed | source points | target points | images/epoch | image size | "
          "mean res. (m) | scene s | scan s | images s | total s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for preset in args.presets:
        for seed in args.seeds:
            tmp = Path(tempfile.mkdtemp(prefix="bench-sim-"))
            t = time.perf_counter()
            info = simulate(tmp / "scene", preset, seed)
            wall = time.perf_counter() - t
            ts = info["timings_s"]
            print(f"| {preset} | {seed} | {info['points']['source']:,} | "
                  f"{info['points']['target']:,} | {info['images_per_epoch']} | "
                  f"{info['image_size'][0]}x{info['image_size'][1]} | "
                  f"{info['mean_resolution_m']:.3f} | {ts['scene']:.1f} | {ts['scan']:.1f} | "
                  f"{ts['images']:.1f} | {wall:.1f} |", flush=True)
            shutil.rmtree(tmp)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak resident memory of the process: {peak:.0f} MB")


if __name__ == "__main__":
    main()
