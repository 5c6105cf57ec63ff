"""The generalisation suite (issue 20): random scenes and lone-star splits, in two halves.

Scenes:

- ``random-S``: ``dvfgeo simulate --preset random --seed S`` for S in 0..N-1 (3d mode, no
  images);
- ``lone-star-S``: a 20 m x 20 m window of the real lone-star scan at a random place, its
  points split at random into two epochs, a disc of random centre and radius (2-5 m) moved by
  a random rigid motion (0.1-0.5 m, 0-5 degrees about the disc centre), for S in 0..K-1.

The halves are fixed before any tuning and never change: **odd seeds are the evaluation
half, even seeds the development half** (:func:`half`). Tune on ``--half dev`` only.

Each scene is run with ``dvf`` (3d) and the baselines (c2c, m3c2 with normal radius 10 and
cylinder radius 5 mean resolutions, piecewise-icp), and on request with ``dvf-fusion``
(fusion mode: the random scenes are then simulated with their images, the same points; the
lone-star splits have no images and are left out of it), all with the maximum displacement
max(2 m, 1.5 x the largest true displacement), and scored by :func:`evaluate`. Results are
cached per scene and method (``OUT/results``), so an interrupted suite resumes. Prints
Markdown: per region, the median and the worst decile (10th percentile over scenes) of the
accurate coverage, and per method the share of wrong vectors, confidently wrong points,
calibration and the time per point.

Usage::

    python benchmarks/bench_suite.py --random 30 --lone-star 6 --half eval [--out bench_suite]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from bench_trust import LONE_STAR, m3c2_config
from dvf_geo.config import RunConfig, load_config
from dvf_geo.dimensions import dvf_dimensions
from dvf_geo.io import PointCloud, read_points, write_points
from dvf_geo.products.evaluate import evaluate
from dvf_geo.simulate import simulate
from dvf_geo.workflow.run import run

METHODS = ("dvf", "m3c2", "c2c", "piecewise-icp", "dvf-fusion")
#: What runs without ``--methods``.
DEFAULT_METHODS = METHODS[:4]
#: Scores reported per method (means over scenes, and the worst scene).
SCENE_SCORES = ("accurate_coverage", "wrong", "confidently_wrong", "calibration")


def half(seed: int) -> str:
    """The half a seed belongs to: ``eval`` (odd) or ``dev`` (even). Fixed before tuning."""
    return "eval" if seed % 2 else "dev"


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def lone_star_split(out: Path, seed: int) -> Path:
    """A lone-star split with a random rigid disc motion, as a scene folder for evaluate."""
    if (out / "truth.laz").exists():
        return out
    rng = np.random.default_rng(seed)
    scan = read_points(LONE_STAR)
    lo, hi = scan.xyz.min(axis=0), scan.xyz.max(axis=0)
    corner = lo[:2] + rng.uniform(0, 1, 2) * np.maximum(hi[:2] - lo[:2] - 20.0, 0.0)
    keep = np.all((scan.xyz[:, :2] >= corner) & (scan.xyz[:, :2] < corner + 20.0), axis=1)
    part = scan.subset(np.flatnonzero(keep))
    first = rng.random(len(part)) < 0.5
    src, tgt = part.subset(np.flatnonzero(first)), part.subset(np.flatnonzero(~first))
    centre = src.xyz[rng.integers(len(src))].copy()
    radius = rng.uniform(2.0, 5.0)
    axis = rng.normal(size=3)
    R = _rotation(axis / np.linalg.norm(axis), np.radians(rng.uniform(0.0, 5.0)))
    direction = rng.normal(size=3)
    shift = direction / np.linalg.norm(direction) * rng.uniform(0.1, 0.5)

    def moved(xyz):
        return (xyz - centre) @ R.T + centre + shift

    on_t = np.linalg.norm(tgt.xyz[:, :2] - centre[:2], axis=1) < radius
    tgt.xyz[on_t] = moved(tgt.xyz[on_t])
    on_s = np.linalg.norm(src.xyz[:, :2] - centre[:2], axis=1) < radius
    truth = np.zeros_like(src.xyz)
    truth[on_s] = moved(src.xyz[on_s]) - src.xyz[on_s]
    out.mkdir(parents=True, exist_ok=True)
    write_points(out / "source.laz", src)
    write_points(out / "target.laz", tgt)
    dims = dvf_dimensions(truth, np.ones(len(src), np.uint8))
    dims["Region"] = on_s.astype(np.uint8)
    write_points(out / "truth.laz", PointCloud(src.xyz, crs=src.crs), dims)
    (out / "scene.json").write_text(json.dumps({
        "regions": {"0": "stable", "1": "moved disc"},
        "lone_star_split": {"seed": seed, "corner": corner.tolist(), "centre": centre.tolist(),
                            "radius_m": radius, "rotation_deg": float(np.degrees(
                                np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))),
                            "shift_m": shift.tolist()}}))
    return out


def max_displacement(scene: Path) -> float:
    """What the runs are told to expect: max(2 m, 1.5 x the largest true displacement)."""
    truth = read_points(scene / "truth.laz")
    d = np.column_stack([truth.dims[f"Displacement{c}"] for c in "XYZ"])
    top = float(np.nanmax(np.linalg.norm(d, axis=1))) if len(d) else 0.0
    return round(max(2.0, 1.5 * top), 2)


def score(scene: Path, name: str, method: str, out: Path) -> dict:
    """Run one method on one scene (cached) and return its evaluation."""
    cache = out / "results" / f"{name}.{method}.json"
    if cache.exists():
        return json.loads(cache.read_text())
    maxd = max_displacement(scene)
    fusion = method == "dvf-fusion"
    cfg: RunConfig = m3c2_config(scene, maxd) if method == "m3c2" else \
        load_config(None, max_displacement=maxd, mode="fusion" if fusion else "3d")
    images = {f"{e}_{k}": scene / k / e for e in ("source", "target")
              for k in ("images", "cameras")} if fusion else {}
    folder = out / "runs" / name / method
    t0 = time.perf_counter()
    info = run(scene / "source.laz", scene / "target.laz", folder, cfg,
               method="dvf" if fusion else method, overwrite=True, log=lambda m: None,
               **images)
    wall = time.perf_counter() - t0
    report = evaluate(folder / "displacements.laz", scene)
    report["time"] = {"wall_s": wall, "points": info["counts"]["source_points"],
                      "max_displacement": maxd}
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(report))
    (folder / "displacements.laz").unlink(missing_ok=True)   # keep the suite's disk small
    return report


def _wrong(s: dict) -> float | None:
    """Share of all points with a vector more than one resolution off."""
    if s.get("point_coverage") is None or s.get("accurate_coverage") is None:
        return None
    return max(s["point_coverage"] - s["accurate_coverage"], 0.0)


def tables(results: dict[str, dict[str, dict]]) -> str:
    """Markdown: per region and method the median and worst decile of accurate coverage,
    and per method the scene scores."""
    methods = [m for m in METHODS if any(m in r for r in results.values())]
    regions = sorted({reg for r in results.values() for rep in r.values()
                      for reg in rep["regions"]})
    lines = ["| region | scenes | " + " | ".join(f"{m} median / p10" for m in methods) + " |",
             "|---|---|" + "---|" * len(methods)]
    for region in ["overall", *regions]:
        cells, count = [], 0
        for m in methods:
            v = [(rep[m]["overall"] if region == "overall" else
                  rep[m]["regions"].get(region, {})).get("accurate_coverage")
                 for rep in results.values() if m in rep]
            v = np.array([x for x in v if x is not None], dtype=np.float64)
            count = max(count, len(v))
            cells.append(f"{np.median(v):.3f} / {np.percentile(v, 10):.3f}" if len(v) else "-")
        lines.append(f"| {region} | {count} | " + " | ".join(cells) + " |")
    lines += ["", "| method | " + " | ".join(f"{k} mean / worst" for k in SCENE_SCORES)
              + " | µs per point (median) |", "|---|" + "---|" * (len(SCENE_SCORES) + 1)]
    for m in methods:
        reps = [rep[m] for rep in results.values() if m in rep]
        cells = []
        for k in SCENE_SCORES:
            v = [_wrong(r["overall"]) if k == "wrong" else r["overall"].get(k) for r in reps
                 if k != "confidently_wrong" or r["overall"].get("calibration") is not None]
            v = np.array([x for x in v if x is not None], dtype=np.float64)
            worst = (np.min(v) if k in ("accurate_coverage", "calibration") else np.max(v)) \
                if len(v) else None
            cells.append(f"{v.mean():.3f} / {worst:.3f}" if len(v) else "-")
        us = np.median([1e6 * r["time"]["wall_s"] / max(r["time"]["points"], 1) for r in reps])
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {us:.1f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--random", type=int, default=30, help="random scenes (seeds 0..N-1)")
    ap.add_argument("--lone-star", type=int, default=6, help="lone-star splits (seeds 0..K-1)")
    ap.add_argument("--half", choices=("dev", "eval", "all"), default="dev")
    ap.add_argument("--methods", nargs="*", default=list(DEFAULT_METHODS), choices=METHODS)
    ap.add_argument("--out", type=Path, default=Path("bench_suite"))
    a = ap.parse_args()
    scenes = [(f"random-{s}", s, "random") for s in range(a.random)] + \
        [(f"lone-star-{s}", s, "lone-star") for s in range(a.lone_star)]
    scenes = [x for x in scenes if a.half == "all" or half(x[1]) == a.half]
    results: dict[str, dict[str, dict]] = {}
    images = "dvf-fusion" in a.methods
    for name, seed, kind in scenes:
        folder = a.out / "scenes" / name
        ready = (folder / "truth.laz").exists() and ((folder / "images").exists() or not images)
        if kind == "random" and not ready:
            simulate(folder, "random", seed, overwrite=True, images=images)
        elif kind == "lone-star":
            lone_star_split(folder, seed)
        results[name] = {m: score(folder, name, m, a.out) for m in a.methods
                         if m != "dvf-fusion" or kind == "random"}
        dvf = results[name].get("dvf", {}).get("overall", {})
        print(f"<!-- {name}: dvf accurate {dvf.get('accurate_coverage')}, "
              f"wrong {_wrong(dvf) if dvf else None} -->", flush=True)
    print(f"#### Suite, {a.half} half: {len(results)} scenes\n")
    print(tables(results))


if __name__ == "__main__":
    main()
