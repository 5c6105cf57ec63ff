"""Benchmark speed and memory against the maximum displacement and the density (issue 21).

Scenes (none used for tuning): the simulator's medium preset (0.50M + 0.50M points, images),
and the whole lone-star real scan split into two samplings with a 4 m disc shifted (259k
points per epoch at 0.05 m spacing), also thinned to every second point. Each scene runs
``dvf`` in 3d mode at every maximum displacement (the descriptor search's default, ``auto``,
and the exact search at one of them), ``dvf`` in fusion mode where there are images, and
py4dgeo's M3C2 (normal radius 10, cylinder radius 5 mean scan resolutions, half-length the
maximum displacement) in the same run. Every run is a fresh process: its wall time, the
seconds per stage and its peak resident memory are printed beside its accuracy.

Usage::

    python benchmarks/bench_speed.py [--max-displacements 2 5 10 20] [--exact-at 10] \
        [--scenes medium lone-star lone-star-half] [--out bench_speed]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench_engine import measure
from bench_trust import lone_star_scene

from dvf_geo.io import read_points
from dvf_geo.products.evaluate import evaluate
from dvf_geo.resolution import mean_resolution
from dvf_geo.simulate import simulate

STAGES = ("partition_descriptors", "point_matches", "image_matching", "level1", "level2",
          "level3", "unexplained", "uncertainty", "write")


def scene(root: Path, name: str) -> Path:
    """Create (once) and return the scene folder."""
    where = root / name
    if not (where / "scene.json").exists():
        if name == "medium":
            simulate(where, "medium", 606, overwrite=True)
        else:
            lone_star_scene(where, crop=False, thin=2 if name.endswith("half") else 1)
    return where


def variants(where: Path, dmax: list[float], exact_at: float | None):
    """(label, method, TOML, images) of every run of one scene."""
    res = mean_resolution(read_points(where / "source.laz").xyz)
    images = (where / "images").is_dir()
    for d in dmax:
        yield f"dvf 3d, {d:g} m", "dvf", f'max_displacement = {d}\nmode = "3d"\n', False
        if d == exact_at:
            yield (f"dvf 3d exact search, {d:g} m", "dvf",
                   f'max_displacement = {d}\nmode = "3d"\n[coarse]\nsearch = "exact"\n', False)
        if images and (d == exact_at or exact_at is None or exact_at <= 0):
            yield f"dvf fusion, {d:g} m", "dvf", f"max_displacement = {d}\n", True
        yield (f"m3c2, {d:g} m", "m3c2", f"max_displacement = {d}\n[m3c2]\n"
               f"normal_radius = {10 * res}\ncyl_radius = {5 * res}\n", False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-displacements", nargs="+", type=float, default=[2, 5, 10, 20])
    ap.add_argument("--exact-at", type=float, default=10.0,
                    help="the maximum displacement with the exact search and fusion runs (0: no "
                    "exact search, fusion at every maximum displacement)")
    ap.add_argument("--scenes", nargs="+", default=["medium", "lone-star", "lone-star-half"])
    ap.add_argument("--out", default="bench_speed")
    args = ap.parse_args()
    root = Path(args.out)
    root.mkdir(exist_ok=True)
    rows, m3c2_wall = [], {}
    for name in args.scenes:
        where = scene(root, name)
        for label, method, toml, images in variants(where, args.max_displacements,
                                                    args.exact_at):
            out = root / f"{name}-{label.replace(' ', '_').replace(',', '')}"
            timings, wall, rss = measure(where, out, method, toml, images)
            o = evaluate(out / "displacements.laz", where)["overall"]
            d = label.rsplit(", ", 1)[1]
            if method == "m3c2":
                m3c2_wall[name, d] = wall
            stages = ", ".join(f"{k} {timings[k]:.1f}" for k in STAGES if k in timings)
            rows.append([name, label, wall, rss, o, stages, d])
            print(f"| {name} | {label} | {wall:.1f} | {rss:.0f} | "
                  f"{o['accurate_coverage']:.3f} |", flush=True)
    print("\n| scene | run | wall s | x M3C2 | peak RSS MB | accurate | normal accurate | "
          "calibration | seconds per stage |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, label, wall, rss, o, stages, d in rows:
        ratio = wall / m3c2_wall.get((name, d), float("nan"))
        cal = "-" if o.get("calibration") is None else f"{o['calibration']:.3f}"
        print(f"| {name} | {label} | {wall:.1f} | {ratio:.2f} | {rss:.0f} | "
              f"{o['accurate_coverage']:.3f} | {o['normal_accurate']:.3f} | {cal} | {stages} |")


if __name__ == "__main__":
    main()
