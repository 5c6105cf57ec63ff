"""Benchmark the uncertainty and significance outputs (issue 19) against py4dgeo's M3C2.

Scenes: simulated presets and seeds (held out from the uncertainty model's constants, which
were chosen on small-3 and small-7), and the lone-star real scan split into two samplings
with a 4 m disc shifted by (0.30, -0.20, 0.05) m (real geometry, known truth), and a smooth
terrain of 2 m facets with one part shifted 0.37 m (``--smooth``). Each scene is
run with ``dvf`` (3d mode, optionally fusion) and with ``m3c2`` at the parameters a user would
pick for its spacing: normal radius 10 and cylinder radius 5 mean scan resolutions (1 m and
0.5 m at decimetre spacing), half-length the maximum displacement. Prints Markdown tables of
the trust scores of :mod:`dvf_geo.products.evaluate`, overall and per region, and the time of
the uncertainty stage.

Usage::

    python benchmarks/bench_trust.py --presets small --seeds 101 202 [--lone-star] \
        [--smooth] [--fusion] [--check] [--out bench_trust]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dvf_geo.config import RunConfig, load_config
from dvf_geo.dimensions import dvf_dimensions
from dvf_geo.io import PointCloud, read_points, write_points
from dvf_geo.products.evaluate import evaluate
from dvf_geo.resolution import mean_resolution
from dvf_geo.simulate import simulate
from dvf_geo.workflow.run import run

COLUMNS = ("point_coverage", "accurate_coverage", "calibration", "confidently_wrong",
           "false_alarms", "detection", "normal_coverage", "normal_accurate",
           "normal_calibration", "check_caught", "check_marked_right")
LONE_STAR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "lone-star" \
    / "lone-star.laz"


def lone_star_scene(out: Path, crop: bool = True, thin: int = 1) -> Path:
    """The lone-star split as a scene folder that ``evaluate`` reads (truth.laz, scene.json):
    the 20 m x 20 m crop (``crop``) or the whole scan, keeping every ``thin``-th point."""
    scan = read_points(LONE_STAR)
    lo = scan.xyz.min(axis=0)
    keep = np.all((scan.xyz[:, :2] >= lo[:2] + 5) & (scan.xyz[:, :2] < lo[:2] + 25), axis=1) \
        if crop else np.ones(len(scan), bool)
    keep[np.arange(len(keep)) % thin != 0] = False
    part = scan.subset(np.flatnonzero(keep))
    half = np.random.default_rng(0).random(len(part)) < 0.5
    src, tgt = part.subset(np.flatnonzero(half)), part.subset(np.flatnonzero(~half))
    centre = np.median(src.xyz, axis=0)
    shift = np.array([0.30, -0.20, 0.05])
    moving_t = np.linalg.norm(tgt.xyz[:, :2] - centre[:2], axis=1) < 4.0
    tgt.xyz[moving_t] += shift
    out.mkdir(parents=True, exist_ok=True)
    write_points(out / "source.laz", src)
    write_points(out / "target.laz", tgt)
    moving = np.linalg.norm(src.xyz[:, :2] - centre[:2], axis=1) < 4.0
    truth = np.where(moving[:, None], shift, 0.0)
    dims = dvf_dimensions(truth, np.ones(len(src), np.uint8))
    dims["Region"] = moving.astype(np.uint8)
    write_points(out / "truth.laz", PointCloud(src.xyz, crs=src.crs), dims)
    (out / "scene.json").write_text(json.dumps({"regions": {"0": "stable", "1": "moved disc"}}))
    return out


def smooth_terrain_scene(out: Path, seed: int = 0) -> Path:
    """A geometry-poor scene: two independent samplings (5 mm noise) of a smooth terrain of
    2 m triangular facets (60 m x 60 m, heights varying 0.1 m about a 10 % slope), the part
    beyond x = 35 m shifted by (0.30, 0.20, -0.08) m (0.37 m)."""
    rng = np.random.default_rng(seed)
    step, size = 2.0, 60.0
    g = np.arange(0.0, size + step, step)
    heights = 0.1 * g[:, None] + rng.normal(0.0, 0.1, (len(g), len(g)))

    def terrain(xy):                      # piecewise-linear on the grid's triangles
        i = np.clip((xy / step).astype(int), 0, len(g) - 2)
        f = xy / step - i
        h00, h10 = heights[i[:, 0], i[:, 1]], heights[i[:, 0] + 1, i[:, 1]]
        h01, h11 = heights[i[:, 0], i[:, 1] + 1], heights[i[:, 0] + 1, i[:, 1] + 1]
        upper = f[:, 0] + f[:, 1] > 1
        return np.where(upper, h11 + (1 - f[:, 0]) * (h01 - h11) + (1 - f[:, 1]) * (h10 - h11),
                        h00 + f[:, 0] * (h10 - h00) + f[:, 1] * (h01 - h00))

    shift = np.array([0.30, 0.20, -0.08])
    clouds = []
    for k in range(2):
        xy = rng.uniform(0.0, size, (250_000, 2))
        xyz = np.column_stack([xy, terrain(xy) + rng.normal(0.0, 0.005, len(xy))])
        if k == 1:
            xyz[xy[:, 0] > 35.0] += shift     # the part beyond x = 35 m moved
        clouds.append(PointCloud(xyz + [2_600_000.0, 1_200_000.0, 500.0]))
    out.mkdir(parents=True, exist_ok=True)
    write_points(out / "source.laz", clouds[0])
    write_points(out / "target.laz", clouds[1])
    moving = clouds[0].xyz[:, 0] - 2_600_000.0 > 35.0
    dims = dvf_dimensions(np.where(moving[:, None], shift, 0.0), np.ones(len(moving), np.uint8))
    dims["Region"] = moving.astype(np.uint8)
    write_points(out / "truth.laz", PointCloud(clouds[0].xyz), dims)
    (out / "scene.json").write_text(json.dumps({"regions": {"0": "stable", "1": "moved part"}}))
    return out


def m3c2_config(scene: Path, max_displacement: float) -> RunConfig:
    """M3C2 as a user would set it for the scene's spacing."""
    res = mean_resolution(read_points(scene / "source.laz").xyz)
    cfg = RunConfig(max_displacement=max_displacement)
    cfg.m3c2.normal_radius, cfg.m3c2.cyl_radius = 10 * res, 5 * res
    return cfg


def table(title: str, rows: dict[str, dict]) -> str:
    lines = [f"#### {title}", "", "| run | region | " + " | ".join(COLUMNS) + " |",
             "|---|---|" + "---|" * len(COLUMNS)]
    for name, report in rows.items():
        for region, s in [("overall", report["overall"]), *report["regions"].items()]:
            cells = ["-" if s.get(c) is None else f"{s[c]:.3f}" for c in COLUMNS]
            lines.append(f"| {name} | {region} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def bench(scene: Path, out: Path, fusion: bool, max_displacement: float,
          check: bool = False) -> dict[str, dict]:
    rows, info = {}, {}
    cfg = load_config(None, max_displacement=max_displacement, mode="3d")
    info["dvf 3d"] = run(scene / "source.laz", scene / "target.laz", out / "dvf3d", cfg,
                         overwrite=True, log=lambda m: None)
    if check:
        cfg = load_config(None, max_displacement=max_displacement, mode="3d", check="backward")
        info["dvf 3d, backward check"] = run(scene / "source.laz", scene / "target.laz",
                                             out / "check", cfg, overwrite=True,
                                             log=lambda m: None)
    if fusion:
        images = {f"{e}_{k}": scene / ("images" if k == "images" else "cameras") / e
                  for e in ("source", "target") for k in ("images", "cameras")}
        info["dvf fusion"] = run(scene / "source.laz", scene / "target.laz", out / "fusion",
                                 load_config(None, max_displacement=max_displacement),
                                 overwrite=True, log=lambda m: None, **images)
    mcfg = m3c2_config(scene, max_displacement)
    info["m3c2"] = run(scene / "source.laz", scene / "target.laz", out / "m3c2", mcfg,
                       method="m3c2", overwrite=True, log=lambda m: None)
    folders = {"dvf 3d": "dvf3d", "dvf 3d, backward check": "check", "dvf fusion": "fusion",
               "m3c2": "m3c2"}
    for name, i in info.items():
        rows[name] = evaluate(out / folders[name] / "displacements.laz", scene)
        t = i["timings_s"]
        rows[name]["time"] = {"total_s": t["total"], "uncertainty_s": t.get("uncertainty"),
                              "check_s": t.get("backward_check"),
                              "m3c2_radii": (mcfg.m3c2.normal_radius, mcfg.m3c2.cyl_radius)
                              if name == "m3c2" else None}
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", nargs="*", default=["small"])
    ap.add_argument("--seeds", nargs="*", type=int, default=[101, 202])
    ap.add_argument("--lone-star", action="store_true")
    ap.add_argument("--smooth", action="store_true", help="Also the smooth-terrain scene.")
    ap.add_argument("--smooth-seeds", nargs="*", type=int, default=[1],
                    help="Its seeds (0 was used to develop the normal distance's LoD).")
    ap.add_argument("--fusion", action="store_true")
    ap.add_argument("--check", action="store_true", help="Also run dvf 3d --check backward.")
    ap.add_argument("--out", type=Path, default=Path("bench_trust"))
    a = ap.parse_args()
    scenes = []
    for preset in a.presets:
        for seed in a.seeds:
            scene = a.out / f"{preset}-{seed}" / "scene"
            if not (scene / "truth.laz").exists():
                simulate(scene, preset, seed, overwrite=True, images=a.fusion)
            scenes.append((f"{preset}-{seed}", scene, a.fusion, 10.0))
    for seed in a.smooth_seeds if a.smooth else []:
        scenes.append((f"smooth terrain {seed}",
                       smooth_terrain_scene(a.out / f"smooth-{seed}" / "scene", seed), False, 2.0))
    if a.lone_star:
        scenes.append(("lone-star split", lone_star_scene(a.out / "lone-star" / "scene"),
                       False, 2.0))
    for name, scene, fusion, maxd in scenes:
        rows = bench(scene, a.out / name, fusion, maxd, a.check)
        print(table(name, rows))
        print()
        for run_name, r in rows.items():
            t = r["time"]
            print(f"- {run_name}: total {t['total_s']:.1f} s, uncertainty stage "
                  f"{t['uncertainty_s'] or 0:.1f} s"
                  + (f", backward check {t['check_s']:.1f} s" if t["check_s"] else "")
                  + (f"; M3C2 normal radius {t['m3c2_radii'][0]:.2f} m, cylinder radius "
                     f"{t['m3c2_radii'][1]:.2f} m" if t["m3c2_radii"] else ""))
        print(flush=True)


if __name__ == "__main__":
    main()
