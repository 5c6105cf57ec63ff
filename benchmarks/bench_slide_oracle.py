"""How far a piecewise-rigid field can go on a simulated slide (issue 20's analysis).

For each run folder of a simulated scene, the share of the slide's points within one mean
resolution of the truth: of the run itself; of the best rigid motion per patch (the truth's
Kabsch fit on each of the run's patches, ``DVFPatch`` at its ``DVFLevel``); of the best
translation per patch; and of a blend of the best motions of the K nearest patches
(Gaussian weights, the median spacing of the patch centroids). Also the slide's largest
motion over the scene's mean resolution, which separates the slides that fail.

Usage::

    python benchmarks/bench_slide_oracle.py SCENE_DIR RUN_DIR [SCENE_DIR RUN_DIR ...] [--k 4]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from dvf_geo.products.evaluate import UNSCORED, _truth, match_points
from dvf_geo.products.laz import read_dvf
from dvf_geo.resolution import mean_resolution

SLIDE = 1


def kabsch(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rigid motion (R, t) that takes ``p`` closest to ``q`` (least squares)."""
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, qc - r @ pc


def oracle(scene: Path, run: Path, k: int) -> dict:
    """The slide's scores of one run (see the module's docstring)."""
    tcloud, tdisp, region, _ = _truth(scene)
    cloud, est, _ = read_dvf(run / "displacements.laz")
    idx = match_points(cloud.xyz, tcloud.xyz,
                       float(max(np.max(cloud.scale), np.max(tcloud.scale))))
    keep = (idx >= 0) & ~np.isin(region, UNSCORED)
    res = mean_resolution(tcloud.xyz[keep])
    xyz, truth, reg = tcloud.xyz[keep], tdisp[keep], region[keep]
    key = cloud.dims["DVFPatch"][idx[keep]].astype(np.int64) * 4 \
        + cloud.dims["DVFLevel"][idx[keep]]
    est = est[idx[keep]].astype(np.float64)
    slide = reg == SLIDE
    rigid = np.zeros(len(xyz), bool)
    shift = np.zeros(len(xyz), bool)
    centroids, motions = [], []
    for g in np.unique(key[key >= 4]):                 # patches of levels 1-3
        m = np.flatnonzero(key == g)
        if len(m) < 3:
            continue
        r, t = kabsch(xyz[m], xyz[m] + truth[m])
        rigid[m] = np.linalg.norm(xyz[m] @ r.T + t - xyz[m] - truth[m], axis=1) <= res
        shift[m] = np.linalg.norm(truth[m] - truth[m].mean(axis=0), axis=1) <= res
        centroids.append(xyz[m].mean(axis=0))
        motions.append((r, t))
    cen = np.array(centroids)
    tree = cKDTree(cen)
    sigma = float(np.median(tree.query(cen, 2)[0][:, 1]))
    s = np.flatnonzero(slide)
    dist, j = tree.query(xyz[s], k)
    dist, j = dist.reshape(len(s), -1), j.reshape(len(s), -1)
    rs = np.array([m[0] for m in motions])
    ts = np.array([m[1] for m in motions])
    pred = np.einsum("nkab,nb->nka", rs[j], xyz[s]) + ts[j] - xyz[s][:, None]
    w = np.exp(-0.5 * (dist / sigma) ** 2) + 1e-12
    blend = (w[..., None] * pred).sum(axis=1) / w.sum(axis=1)[:, None]
    valid = np.isfinite(est).all(axis=1)
    engine = valid & (np.linalg.norm(np.where(valid[:, None], est - truth, np.inf),
                                     axis=1) <= res)
    info = json.loads((scene / "scene.json").read_text())
    largest = info.get("random_parameters", {}).get("slide", {}).get("max_m")
    return {"slide_points": int(slide.sum()), "resolution_m": res,
            "largest_motion_resolutions": largest / info["mean_resolution_m"]
            if largest else None,
            "engine": float(engine[slide].mean()), "rigid_per_patch": float(rigid[slide].mean()),
            "translation_per_patch": float(shift[slide].mean()),
            f"blend_of_{k}": float((np.linalg.norm(blend - truth[s], axis=1) <= res).mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pairs", nargs="+", type=Path, help="SCENE_DIR RUN_DIR, repeated")
    ap.add_argument("--k", type=int, default=4, help="patches in the blend")
    args = ap.parse_args()
    if len(args.pairs) % 2:
        ap.error("give a run folder for every scene folder")
    rows = [(sc, oracle(sc, rn, args.k)) for sc, rn in zip(args.pairs[::2], args.pairs[1::2])]
    keys = list(rows[0][1])
    print("| scene | " + " | ".join(keys) + " |")
    print("|---|" + "---|" * len(keys))
    for sc, r in rows:
        cells = [f"{v:.3f}" if isinstance(v, float) else str(v) for v in r.values()]
        print(f"| {sc.name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
