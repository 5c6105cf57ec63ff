"""Benchmark the 3D engine against the baselines on simulated scenes not used for tuning.

For each preset and seed: simulate a scene, run ``dvf`` (3d mode) with the default
configuration, its ablations and the baselines, score each with the evaluator, and print
Markdown tables (accuracy per region, wall time per stage, peak memory).

Usage::

    python benchmarks/bench_engine.py --presets small medium --seeds 101 202 \
        [--ablations] [--out bench_out]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import shutil
import time
from pathlib import Path

from dvf_geo.config import load_config
from dvf_geo.evaluate import evaluate
from dvf_geo.run import run
from dvf_geo.simulate import simulate

REGIONS = ("stable", "slide", "rigid_block", "boulder", "geometry_poor", "texture_poor")

#: name -> (method, configuration overrides as TOML text)
VARIANTS = {
    "dvf 3d (default)": ("dvf", ""),
    "c2c": ("c2c", ""),
    "m3c2": ("m3c2", ""),
    "piecewise-icp": ("piecewise-icp", ""),
}
ABLATIONS = {
    "dvf 3d, no refinement": ("dvf", "[refinement]\nenabled = false\n"),
    "dvf 3d, MADD paper thresholds": ("dvf", '[refinement]\nthresholds = "paper"\n'),
    "dvf 3d, level 1 only": ("dvf", "levels = [1]\n"),
    "dvf 3d, level 2 only": ("dvf", "levels = [2]\n"),
    "dvf 3d, level 3 only": ("dvf", "levels = [3]\n"),
    "dvf 3d, nested levels": ("dvf", "[partition]\nnested = true\n"),
    "dvf 3d, point-to-point ICP": ("dvf", '[fine]\nicp = "point_to_point"\n'),
    "dvf 3d, max pooling": ("dvf", '[coarse]\npooling = "max"\n'),
    "dvf 3d, no local motion selection": ("dvf", "[fine]\nlocal_selection = false\n"),
    "dvf 3d, relief in partition": ("dvf", "[partition]\nrelief_weight = 3.0\nrelief_k = 50\n"),
}


def _child(queue, scene: Path, out: Path, method: str, toml: str) -> None:
    cfg_path = out.with_suffix(".toml")
    cfg_path.write_text(toml)
    cfg = load_config(cfg_path)
    t = time.perf_counter()
    info = run(scene / "source.laz", scene / "target.laz", out, cfg, method, overwrite=True,
               log=lambda m: None)
    wall = time.perf_counter() - t
    queue.put((info["timings_s"], wall, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss))


def measure(scene: Path, out: Path, method: str, toml: str):
    """Run one variant in a child process; return (timings, wall s, peak RSS MB)."""
    q = mp.get_context("fork").Queue()
    p = mp.get_context("fork").Process(target=_child, args=(q, scene, out, method, toml))
    p.start()
    result = q.get()
    p.join()
    timings, wall, rss = result
    return timings, wall, rss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["small"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[101])
    ap.add_argument("--ablations", action="store_true", help="also run the ablations")
    ap.add_argument("--out", default="bench_out")
    ap.add_argument("--only", nargs="+", help="run only these variants (names as printed)")
    args = ap.parse_args()
    root = Path(args.out)
    root.mkdir(exist_ok=True)
    variants = {**VARIANTS, **(ABLATIONS if args.ablations else {})}
    if args.only:
        variants = {k: v for k, v in variants.items() if k in args.only}
    acc_rows, time_rows = [], []
    for preset in args.presets:
        for seed in args.seeds:
            scene = root / f"{preset}-{seed}"
            if not (scene / "scene.json").exists():
                simulate(scene, preset, seed, overwrite=True)
            for name, (method, toml) in variants.items():
                out = root / f"{preset}-{seed}-{name.replace(' ', '_').replace(',', '')}"
                timings, wall, rss = measure(scene, out, method, toml)
                rep = evaluate(out / "displacements.laz", scene)
                o, r = rep["overall"], rep["regions"]
                acc = " | ".join(f"{r[k]['accurate_coverage']:.3f}" if k in r else "-"
                                 for k in REGIONS)
                acc_rows.append(f"| {preset} | {seed} | {name} | {o['coverage']:.3f} | "
                                f"{o['accurate_coverage']:.3f} | {acc} | {o['epe_median']:.3f} | "
                                f"{o['epe_p90']:.3f} |")
                stages = ", ".join(f"{k} {v:.1f}" for k, v in timings.items() if k != "total")
                time_rows.append(f"| {preset} | {seed} | {name} | {wall:.1f} | {rss:.0f} | "
                                 f"{stages} |")
                print(acc_rows[-1], flush=True)
            shutil.rmtree(scene / "images", ignore_errors=True)
    print("\n| preset | seed | method | coverage | accurate | " + " | ".join(REGIONS)
          + " | EPE median (m) | EPE p90 (m) |")
    print("|---" * (7 + len(REGIONS)) + "|")
    print("\n".join(acc_rows))
    print("\n| preset | seed | method | wall s | peak RSS MB | seconds per stage |")
    print("|---|---|---|---|---|---|")
    print("\n".join(time_rows))


if __name__ == "__main__":
    main()
