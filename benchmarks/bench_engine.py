"""Benchmark the engine against the baselines on simulated scenes not used for tuning.

For each preset and seed: simulate a scene, run ``dvf`` (3d mode) with the default
configuration, its ablations and the baselines, score each with the evaluator, and print
Markdown tables (accuracy per region, wall time per stage, peak memory). ``--fusion`` adds
the image modes (fusion, 2d) and the image matchers; ``--pose-errors`` reruns fusion on
copies of each scene whose camera poses are off by other amounts (pixels).

Usage::

    python benchmarks/bench_engine.py --presets small medium --seeds 101 202 \
        [--ablations] [--fusion] [--matchers] [--pose-errors 0 5] [--out bench_out]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import time
from pathlib import Path

from dvf_geo.config import load_config
from dvf_geo.products.evaluate import evaluate
from dvf_geo.simulate import simulate
from dvf_geo.workflow.run import run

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
    "dvf 3d, point-to-point ICP": ("dvf", '[fine]\nicp = "point_to_point"\n'),
    "dvf 3d, max pooling": ("dvf", '[coarse]\npooling = "max"\n'),
    "dvf 3d, no local motion selection": ("dvf", "[fine]\nlocal_selection = false\n"),
    "dvf 3d, no unexplained patches": ("dvf", "[fine]\nunexplained_patches = false\n"),
    "dvf 3d, no object registration": ("dvf", "[fine]\nobject_max_rotation_deg = 0\n"),
    "dvf 3d, previous defaults (FPFH max_nn 100, 10 ICP iterations, 4 propagation rounds)": (
        "dvf", "[descriptor]\nmax_nn = 100\n[fine]\nicp_iterations = 10\npropagation_rounds = 4\n"),
}


#: Variants that use the images (``--fusion``): 3d mode for reference, fusion, 2d.
FUSION = {
    "dvf 3d": ("dvf", 'mode = "3d"\n'),
    "dvf fusion (default)": ("dvf", ""),
    "dvf 2d": ("dvf", 'mode = "2d"\n'),
    "dvf fusion, prefer-2d rule": ("dvf", '[images]\nfusion_rule = "prefer-2d"\n'),
    "dvf fusion, 1 image per tile": ("dvf", "[images]\nper_tile = 1\n"),
    "dvf fusion, no pose correction": ("dvf", "[images]\ncorrect_poses = false\n"),
}
MATCHER_VARIANTS = {
    f"dvf fusion, {m}": ("dvf", f'[images]\nmatcher = "{m}"\n')
    for m in ("sift", "xfeat-semidense", "xfeat-lighterglue")}
IMAGE_VARIANTS = set(FUSION) | set(MATCHER_VARIANTS)


def _image_args(scene: Path) -> dict:
    return {f"{e}_{k}": scene / ("images" if k == "images" else "cameras") / e
            for e in ("source", "target") for k in ("images", "cameras")}


def _child(queue, scene: Path, out: Path, method: str, toml: str, images: bool) -> None:
    cfg_path = out.with_suffix(".toml")
    cfg_path.write_text(toml)
    cfg = load_config(cfg_path)
    t = time.perf_counter()
    info = run(scene / "source.laz", scene / "target.laz", out, cfg, method, overwrite=True,
               log=lambda m: None, **(_image_args(scene) if images else {}))
    wall = time.perf_counter() - t
    queue.put((info["timings_s"], wall, _peak_kib()))


def _peak_kib() -> int:
    """Peak resident memory (KiB) of this process and of the engine's helper process
    together (the sum of their peaks: an upper bound of the run's): VmHWM, which a spawned
    child does not inherit from its parent (ru_maxrss does)."""
    from dvf_geo.engine.beside import helper_pid

    total = 0
    for who in ("self", helper_pid()):
        try:
            lines = Path(f"/proc/{who}/status").read_text().splitlines()
        except OSError:                  # no helper: /proc/None
            continue
        total += next((int(x.split()[1]) for x in lines if x.startswith("VmHWM:")), 0)
    return total or resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def measure(scene: Path, out: Path, method: str, toml: str, images: bool = False):
    """Run one variant in a child process; return (timings, wall s, peak RSS MB)."""
    q = mp.get_context("spawn").Queue()
    p = mp.get_context("spawn").Process(target=_child,
                                       args=(q, scene, out, method, toml, images))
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
    ap.add_argument("--fusion", action="store_true", help="also run the image modes")
    ap.add_argument("--matchers", action="store_true", help="also compare the matchers")
    ap.add_argument("--no-baselines", action="store_true", help="skip 3d default and baselines")
    ap.add_argument("--pose-errors", nargs="*", type=float, default=[],
                    help="also run fusion on scenes with these camera pose errors (px)")
    ap.add_argument("--out", default="bench_out")
    ap.add_argument("--only", nargs="+", help="run only these variants (names as printed)")
    args = ap.parse_args()
    root = Path(args.out)
    root.mkdir(exist_ok=True)
    variants = {} if args.no_baselines else dict(VARIANTS)
    variants |= (ABLATIONS if args.ablations else {}) | (FUSION if args.fusion else {})
    variants |= MATCHER_VARIANTS if args.matchers else {}
    if args.only:
        variants = {k: v for k, v in {**VARIANTS, **ABLATIONS, **FUSION,
                                      **MATCHER_VARIANTS}.items() if k in args.only}
    acc_rows, time_rows = [], []
    for preset in args.presets:
        for seed in args.seeds:
            scene = root / f"{preset}-{seed}"
            if not (scene / "scene.json").exists():
                simulate(scene, preset, seed, overwrite=True)
            jobs = [(scene, name, v, "") for name, v in variants.items()]
            for err in args.pose_errors:      # the same scene, its poses off by ``err`` px
                other = root / f"{preset}-{seed}-pose{err:g}"
                if not (other / "scene.json").exists():
                    simulate(other, preset, seed, pose_error_px=err, overwrite=True)
                jobs.append((other, "dvf fusion (default)", FUSION["dvf fusion (default)"],
                             f", pose error {err:g} px"))
            for where, name, (method, toml), note in jobs:
                label = name + note
                out = root / f"{where.name}-{name.replace(' ', '_').replace(',', '')}"
                timings, wall, rss = measure(where, out, method, toml, name in IMAGE_VARIANTS)
                rep = evaluate(out / "displacements.laz", where)
                o, r = rep["overall"], rep["regions"]
                acc = " | ".join(f"{r[k]['accurate_coverage']:.3f}" if k in r else "-"
                                 for k in REGIONS)
                acc_rows.append(f"| {preset} | {seed} | {label} | {o['coverage']:.3f} | "
                                f"{o['accurate_coverage']:.3f} | {acc} | {o['epe_median']:.3f} | "
                                f"{o['epe_p90']:.3f} |")
                stages = ", ".join(f"{k} {v:.1f}" for k, v in timings.items() if k != "total")
                share = timings.get("image_matching", 0.0) / max(timings["total"], 1e-9)
                time_rows.append(f"| {preset} | {seed} | {label} | {wall:.1f} | {rss:.0f} | "
                                 f"{100 * share:.0f} % | {stages} |")
                print(acc_rows[-1], flush=True)
    print("\n| preset | seed | method | coverage | accurate | " + " | ".join(REGIONS)
          + " | EPE median (m) | EPE p90 (m) |")
    print("|---" * (7 + len(REGIONS)) + "|")
    print("\n".join(acc_rows))
    print("\n| preset | seed | method | wall s | peak RSS MB | image matching share | "
          "seconds per stage |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(time_rows))


if __name__ == "__main__":
    main()
