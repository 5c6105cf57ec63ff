"""End to end: ``dvfgeo run`` in 3d mode on a tiny simulated scene, tiles and resume."""

from __future__ import annotations

import json

import numpy as np

from dvf_geo.config import RunConfig, TilingConfig
from dvf_geo.products.evaluate import evaluate
from dvf_geo.products.laz import read_dvf
from dvf_geo.workflow.run import run


def test_3d_run_estimates_the_field(tiny_scene, tmp_path):
    info = run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "a")
    cloud, d, level = read_dvf(tmp_path / "a" / "displacements.laz")
    assert len(cloud) == info["counts"]["source_points"]
    for name in ("DVFPatch", "DVFMADD", "DVFResidual", "DVFInliers", "DVFTile"):
        assert name in cloud.dims
    assert set(np.unique(level)) <= {0, 1, 2, 3}
    assert np.isnan(d[level == 0]).all() and np.isfinite(d[level > 0]).all()
    report = evaluate(tmp_path / "a" / "displacements.laz", tiny_scene)
    # far better than C2C where things move, and good on stable ground
    assert report["overall"]["coverage"] > 0.6
    assert report["regions"]["stable"]["accurate_coverage"] > 0.6
    assert report["regions"]["slide"]["accurate_coverage"] > 0.4
    rj = json.loads((tmp_path / "a" / "run.json").read_text())
    assert rj["config"]["max_displacement"] == 10.0 and rj["tiles"][0]["status"] == "done"
    assert "level1" in rj["timings_s"] and "uncertainty" in rj["timings_s"]
    # every vector has a covariance, a rank and a significance; the others have none
    cov = np.column_stack([cloud.dims[f"DVFCov{a}"] for a in ("XX", "XY", "XZ", "YY", "YZ",
                                                               "ZZ")])
    rank, sig = cloud.dims["DVFRank"], cloud.dims["DVFSignificant"]
    assert np.isfinite(cov[level > 0]).all() and np.isnan(cov[level == 0]).all()
    assert (rank[level == 0] == 0).all() and (sig[level == 0] == 0).all()
    assert np.mean(rank[level > 0] == 3) > 0.5 and set(np.unique(rank)) <= {0, 1, 2, 3}
    assert (cov[:, 0] > 0).all() if (level > 0).all() else (cov[level > 0, 0] > 0).all()
    # a normal distance nearly everywhere, the vector's normal component where it has one
    nd = cloud.dims["DVFNormalDistance"].astype(float)
    n = np.column_stack([cloud.dims[f"DVFNormal{a}"] for a in "XYZ"]).astype(float)
    assert np.mean(np.isfinite(nd)) > 0.99 and (n[:, 2] >= 0).all()
    v = level > 0
    same = np.isclose(nd[v], np.einsum("ij,ij->i", d[v], n[v]), atol=1e-4)
    assert same.mean() > 0.8          # the others: the vector leaves the normal undetermined
    assert (cloud.dims["DVFNormalLoD95"][np.isfinite(nd)] > 0).all()
    assert rj["normal_coverage"] >= rj["coverage"]
    trust = report["overall"]
    assert trust["calibration"] > 0.8 and trust["normal_calibration"] > 0.8
    assert trust["false_alarms"] < 0.2 and trust["detection"] > 0.8


def test_tiled_run_matches_and_resumes(tiny_scene, tmp_path):
    cfg = RunConfig(tiling=TilingConfig(max_points_per_tile=8_000), max_displacement=5.0)
    info = run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "t", cfg)
    assert len(info["tiles"]) >= 3
    cloud, d, level = read_dvf(tmp_path / "t" / "displacements.laz")
    tiles = cloud.dims["DVFTile"]
    assert (tiles >= 0).all()                      # every point belongs to exactly one tile
    # an interrupted run (products gone, tile results kept) resumes every finished tile
    # and gives the same output
    for product in ("displacements.laz", "displacements.gpkg", "run.json"):
        (tmp_path / "t" / product).unlink()
    info2 = run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "t", cfg)
    assert all(t.get("resumed") for t in info2["tiles"] if t["status"] == "done")
    _, d2, level2 = read_dvf(tmp_path / "t" / "displacements.laz")
    np.testing.assert_array_equal(level, level2)
    np.testing.assert_array_equal(d, d2)


def test_only_patches_reaching_the_core_are_estimated(tiny_scene):
    from dvf_geo.engine import estimate_tile
    from dvf_geo.io import read_points

    src = read_points(tiny_scene / "source.laz").xyz
    tgt = read_points(tiny_scene / "target.laz").xyz
    cfg = RunConfig(max_displacement=5.0)
    core = np.flatnonzero(src[:, 0] < np.quantile(src[:, 0], 0.3))
    full = estimate_tile(src, tgt, cfg)
    part = estimate_tile(src, tgt, cfg, core=core)
    outside = np.ones(len(src), bool)
    outside[core] = False
    # beyond the core, only the patches that reach into it are estimated ...
    assert (part.level[outside] > 0).mean() < 0.6 * (full.level[outside] > 0).mean()
    # ... and the core is estimated about as fully as without the restriction
    assert (part.level[core] > 0).mean() > 0.95 * (full.level[core] > 0).mean()


def test_source_margin_narrows_the_source_context(tiny_scene, tmp_path):
    cfg = RunConfig(tiling=TilingConfig(max_points_per_tile=8_000, source_margin=1.0),
                    max_displacement=5.0)
    info = run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "m", cfg)
    wide = run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "w",
               RunConfig(tiling=TilingConfig(max_points_per_tile=8_000), max_displacement=5.0))
    for a, b in zip(info["tiles"], wide["tiles"]):
        assert a["core_points"] == b["core_points"] and a["target_context"] == b["target_context"]
        assert a["source_context"] <= b["source_context"]
    assert sum(t["source_context"] for t in info["tiles"]) < \
        sum(t["source_context"] for t in wide["tiles"])
    assert info["counts"]["source_points"] == wide["counts"]["source_points"]


def test_real_tls_scan_with_a_known_motion(tmp_path):
    """A real Riegl scan split into two samplings, one part moved rigidly."""
    from conftest import shared

    from dvf_geo.io import read_points, write_points

    scan = read_points(shared("lone-star", "lone-star.laz"))
    lo = scan.xyz.min(axis=0)
    keep = np.all((scan.xyz[:, :2] >= lo[:2] + 5) & (scan.xyz[:, :2] < lo[:2] + 25), axis=1)
    part = scan.subset(np.flatnonzero(keep))
    rng = np.random.default_rng(0)
    half = rng.random(len(part)) < 0.5
    src, tgt = part.subset(np.flatnonzero(half)), part.subset(np.flatnonzero(~half))
    centre = np.median(src.xyz, axis=0)
    moving_t = np.linalg.norm(tgt.xyz[:, :2] - centre[:2], axis=1) < 4.0
    shift = np.array([0.30, -0.20, 0.05])
    tgt.xyz[moving_t] += shift
    write_points(tmp_path / "s.laz", src)
    write_points(tmp_path / "t.laz", tgt)
    run(tmp_path / "s.laz", tmp_path / "t.laz", tmp_path / "o", RunConfig(max_displacement=2.0))
    cloud, d, level = read_dvf(tmp_path / "o" / "displacements.laz")
    r = np.linalg.norm(cloud.xyz[:, :2] - centre[:2], axis=1)
    truth = np.where((r < 4.0)[:, None], shift, 0.0)
    err = np.linalg.norm(d - truth, axis=1)
    res = 0.047                                  # mean scan resolution of each half
    stable, moved = r > 5.0, r < 3.0            # away from the discontinuity
    est_s, est_m = level[stable] > 0, level[moved] > 0
    # the moved part is found and located to about one scan resolution (|shift| = 0.36 m)
    assert est_m.mean() > 0.8
    assert np.mean(err[moved][est_m] < res) > 0.5
    assert np.median(err[moved][est_m]) < res
    # flat bare ground is often refused (its in-plane motion is unobservable), but what is
    # estimated on stable ground is right
    assert est_s.mean() > 0.3
    assert np.mean(err[stable][est_s] < res) > 0.6


def test_backward_check_marks_the_round_trips(tiny_scene, tmp_path):
    run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "b",
        RunConfig(check="backward"))
    cloud, d, level = read_dvf(tmp_path / "b" / "displacements.laz")
    ok = cloud.dims["DVFConsistent"]
    assert set(np.unique(ok)) <= {0, 1} and (ok[level == 0] == 0).all()
    assert ok[level > 0].mean() > 0.8                 # most vectors close their round trip
    report = evaluate(tmp_path / "b" / "displacements.laz", tiny_scene)
    assert report["overall"]["check_marked_right"] < 0.2
    rj = json.loads((tmp_path / "b" / "run.json").read_text())
    assert rj["config"]["check"] == "backward" and "backward_check" in rj["timings_s"]
