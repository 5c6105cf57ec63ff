"""Benchmark ``dvfgeo series`` (issue 23) on simulated series not used for tuning.

For each (preset, seed, epochs): simulate the series (``--n-epochs``), run ``dvfgeo series``
on all epochs but the last in a child process that is killed once the first pairs have
finished, run it again (the resume: the pairs recomputed are counted), append the last epoch
(the same folder, ``--overwrite``: timed), then score against the truth of every epoch:

- accurate coverage (share of E0's points whose vector is within one mean scan resolution of
  the cumulative truth) and calibration (share of vectors whose error lies in their 95 %
  region) of the series' cumulative field, beside those of the direct pair E0-En alone;
- per region at the last epoch;
- the closure: the share of the points with direct and chained estimates whose joint test
  passes, and whether the points that fail have a truly wrong pair;
- time per added epoch against two pairwise runs (``dvfgeo run`` of the direct and the
  consecutive pair of the last epoch, with their products, timed in the same session): the
  append's wall time, and the marginal cost (the wall time of its two pairs plus the growth
  of the series' own work from n-1 to n epochs);
- M3C2 (py4dgeo) on the last direct pair: its normal distances' accuracy against the truth's
  normal component, beside the series' normal distances at the last epoch.

Usage::

    python benchmarks/bench_series.py --preset small --seeds 811:4 812:6 [--images] \
        [--out bench_series]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

from dvf_geo.dimensions import stored_covariance, within_95
from dvf_geo.io import read_points
from dvf_geo.products.laz import read_dvf
from dvf_geo.simulate import simulate
from dvf_geo.workflow.run import run
from dvf_geo.workflow.series import series
from dvf_geo.workflow.series_inputs import Series, read_manifest


def _first(scene: Path, k: int) -> Series:
    """The scene's series of its first ``k`` epochs."""
    spec = read_manifest(scene / "epochs.csv")
    return dataclasses.replace(spec, epochs=spec.epochs[:k])


def _series_child(scene: str, k: int, out: str) -> None:
    series(_first(Path(scene), k), out, log=lambda m: None)


def run_with_kill(scene: Path, k: int, out: Path, kill_after_pairs: int) -> dict:
    """Run the series of the first ``k`` epochs, kill it after ``kill_after_pairs``
    finished pairs, resume it."""
    ctx = mp.get_context("spawn")
    p = ctx.Process(target=_series_child, args=(str(scene), k, str(out)))
    p.start()
    while p.is_alive():
        done = len(list(out.glob("pairs/*/run.json")))
        if done >= kill_after_pairs:
            time.sleep(3.0)                  # into the next pair's tiles
            p.kill()
            break
        time.sleep(0.5)
    p.join()
    finished = len(list(out.glob("pairs/*/run.json")))
    t0 = time.perf_counter()
    info = series(_first(scene, k), out, log=lambda m: None)
    return {"info": info, "killed_with_finished_pairs": finished,
            "resume_wall_s": time.perf_counter() - t0}


def append_last(scene: Path, out: Path) -> dict:
    """Append the last epoch to the series in ``out``; the wall time."""
    t0 = time.perf_counter()
    info = series(read_manifest(scene / "epochs.csv"), out, overwrite=True, log=lambda m: None)
    return {"info": info, "append_wall_s": time.perf_counter() - t0}


def pairwise(scene: Path, root: Path, n: int) -> dict:
    """Wall time of ``dvfgeo run`` (all its products) on the two new pairs of epoch n."""
    out = {}
    for a in (0, n - 1):
        folder = root / f"E{a}-E{n}"
        t0 = time.perf_counter()
        run(scene / f"epochs/E{a}.laz", scene / f"epochs/E{n}.laz", folder, overwrite=True,
            log=lambda m: None)
        out[f"E{a}-E{n}"] = time.perf_counter() - t0
    return out


def scores(d: np.ndarray, cov: np.ndarray, truth: np.ndarray, res: float,
           sel: np.ndarray) -> dict:
    has = np.isfinite(truth).all(1) & sel
    vec = has & np.isfinite(d).all(1)
    err = d - truth
    cal = within_95(err[vec], cov[vec]).mean() if vec.any() else np.nan
    return {"points": int(has.sum()), "coverage": float(vec.sum() / max(has.sum(), 1)),
            "accurate": float((np.linalg.norm(err, axis=1)[vec] <= res).sum()
                              / max(has.sum(), 1)),
            "calibration": float(cal)}


def evaluate_series(scene: Path, out: Path, info: dict) -> dict:
    n = len(info["epochs"]) - 1
    cloud = read_points(out / "series.laz")
    regions = json.loads((scene / "scene.json").read_text())["regions"]
    res = info["pairs"][0]["mean_resolution_m"]
    per_epoch = {}
    for i in range(1, n + 1):
        tcloud, truth, _ = read_dvf(scene / "truth" / f"E{i}.laz")
        d = np.column_stack([cloud.dims[f"E{i}Displacement{c}"] for c in "XYZ"]).astype(float)
        dc, direct, _ = read_dvf(out / f"pairs/E0-E{i}/displacements.laz")
        all_ = np.ones(len(d), bool)
        cov, dcov = stored_covariance(cloud.dims, f"E{i}"), stored_covariance(dc.dims)
        row = {"series": scores(d, cov, truth, res, all_),
               "direct": scores(direct, dcov, truth, res, all_)}
        if i == n:
            region = tcloud.dims["Region"].astype(int)
            row["regions"] = {name: {
                "series": scores(d, cov, truth, res, region == int(code)),
                "direct": scores(direct, dcov, truth, res, region == int(code))}
                for code, name in regions.items() if (region == int(code)).any()}
            row["normal"] = _normal_scores(cloud, dc, truth, res, i)
        per_epoch[f"E{i}"] = row
    c = info["counts"]["closure"]
    return {"per_epoch": per_epoch, "closure_passed": c["passed_share"],
            "closure_tested": c["tested"], "shared_share": info["shared_share"],
            "variance_factor": info["variance_factor"],
            "closure_variance_factor": info["closure_variance_factor"]}


def _normal_scores(cloud, direct_cloud, truth, res, i) -> dict:
    """The series' normal distances at epoch i against the truth's normal component."""
    n = np.column_stack([direct_cloud.dims[f"DVFNormal{c}"] for c in "XYZ"]).astype(float)
    tn = np.einsum("ij,ij->i", truth, n)
    nd = cloud.dims[f"E{i}NormalDistance"].astype(float)
    has = np.isfinite(tn)
    ok = has & np.isfinite(nd)
    return {"normal_coverage": float(ok.sum() / has.sum()),
            "normal_accurate": float((np.abs(nd - tn)[ok] <= res).sum() / has.sum())}


def m3c2_last(scene: Path, out: Path, n: int, res: float) -> dict:
    folder = out / "m3c2"
    t0 = time.perf_counter()
    if not (folder / "run.json").exists():
        run(scene / "epochs/E0.laz", scene / f"epochs/E{n}.laz", folder, method="m3c2",
            log=lambda m: None)
    cloud, _, _ = read_dvf(folder / "displacements.laz")
    _, truth, _ = read_dvf(scene / "truth" / f"E{n}.laz")
    nrm = np.column_stack([cloud.dims[f"DVFNormal{c}"] for c in "XYZ"]).astype(float)
    nd = cloud.dims["DVFNormalDistance"].astype(float)
    tn = np.einsum("ij,ij->i", truth, nrm)
    has = np.isfinite(truth).all(1)
    ok = has & np.isfinite(nd) & np.isfinite(tn)
    return {"normal_coverage": float(ok.sum() / has.sum()),
            "normal_accurate": float((np.abs(nd - tn)[ok] <= res).sum() / has.sum()),
            "wall_s": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="small")
    ap.add_argument("--seeds", nargs="+", default=["811:4", "812:6"],
                    help="SEED:EPOCHS pairs")
    ap.add_argument("--kill-after", type=int, default=2, help="kill after this many pairs")
    ap.add_argument("--images", action="store_true",
                    help="simulate the camera images too: the pairs run in fusion mode")
    ap.add_argument("--out", default="bench_series")
    args = ap.parse_args()
    root = Path(args.out)
    root.mkdir(exist_ok=True)
    results = {}
    for spec in args.seeds:
        seed, n_epochs = map(int, spec.split(":"))
        scene = root / f"{args.preset}-{seed}-{n_epochs}"
        if not scene.exists():
            t0 = time.perf_counter()
            simulate(scene, args.preset, seed, images=args.images, n_epochs=n_epochs)
            print(f"simulated {scene} in {time.perf_counter() - t0:.0f} s", flush=True)
        out = root / f"series-{args.preset}-{seed}-{n_epochs}"
        n = n_epochs - 1                     # the last epoch; the first run has E0..E(n-1)
        kill = run_with_kill(scene, n, out, args.kill_after)
        first = kill["info"]
        appended = append_last(scene, out)
        info = appended["info"]
        ev = evaluate_series(scene, out, info)
        pair_s = {p["name"]: p["total_s"] for p in info["pairs"]}
        own = {k: i["timings_s"]["total"] - i["timings_s"]["pairs"]
               for k, i in (("first", first), ("all", info))}
        two = pairwise(scene, root / f"pairwise-{args.preset}-{seed}-{n_epochs}", n)
        # the append's pairs stage: its two new pairs (at once where they can run so) and
        # the others read back; not the sum of the two pairs' own times, which overlap
        new_pairs = info["timings_s"]["pairs"]
        res = info["pairs"][0]["mean_resolution_m"]
        results[spec] = {
            **ev, "m3c2_last": m3c2_last(scene, out, n, res),
            "pairs_recomputed_on_resume": first["pairs_computed"],
            "pairs_finished_before_kill": kill["killed_with_finished_pairs"],
            "pairs_computed_on_append": info["pairs_computed"],
            "pair_seconds": pair_s, "adjust_s": info["timings_s"].get("adjust"),
            "series_own_s": own, "series_timings_s": info["timings_s"],
            "append_wall_s": appended["append_wall_s"],
            "marginal_epoch_s": new_pairs + own["all"] - own["first"],
            "two_pairwise_runs_s": two, "two_pairwise_total_s": sum(two.values()),
            "mean_resolution_m": res}
        print(json.dumps({spec: results[spec]}, indent=1), flush=True)
    (root / "results.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
