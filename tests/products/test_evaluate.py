"""The scorer, calibrated by its two reference fields (truth and C2C)."""

from __future__ import annotations

import numpy as np
import pytest

from dvf_geo.baselines import c2c_displacements
from dvf_geo.io import read_points
from dvf_geo.products.evaluate import evaluate, format_table, match_points
from dvf_geo.products.laz import read_dvf, write_dvf


def test_truth_scores_perfectly(tiny_scene):
    report = evaluate(tiny_scene / "truth.laz", tiny_scene)
    for scores in [report["overall"], *report["regions"].values()]:
        assert scores["coverage"] == 1.0 and scores["point_coverage"] == 1.0
        assert scores["accurate_coverage"] == 1.0 and scores["epe_p90"] == 0.0
    assert set(report["regions"]) == {"stable", "slide", "rigid_block", "boulder",
                                      "geometry_poor", "texture_poor"}
    assert "outlier" not in report["regions"]
    assert "overall" in format_table(report)


def test_c2c_reference(tiny_scene, tmp_path):
    src, tgt = (read_points(tiny_scene / f) for f in ("source.laz", "target.laz"))
    d = c2c_displacements(src.xyz, tgt.xyz, 10.0)
    write_dvf(tmp_path / "c2c.laz", src, d, np.isfinite(d).all(axis=1).astype(np.uint8))
    report = evaluate(tmp_path / "c2c.laz", tiny_scene)
    r = report["regions"]
    assert report["overall"]["coverage"] > 0.99
    # C2C is fine where nothing moves and wrong where things move by metres
    assert r["stable"]["accurate_coverage"] > 0.7
    for name in ("rigid_block", "boulder"):
        assert r[name]["accurate_coverage"] < 0.2 and r[name]["epe_median"] > 0.5


def test_partial_field_and_errors(tiny_scene, tmp_path):
    cloud, truth, level = read_dvf(tiny_scene / "truth.laz")
    res = evaluate(tiny_scene / "truth.laz", tiny_scene)["resolution"]
    est = truth.copy()
    est[::2] = np.nan                                    # every other point unestimated
    est[1::4] += [2 * res, 0, 0]                          # a quarter wrong by 2 resolutions
    write_dvf(tmp_path / "half.laz", cloud, est, level)
    o = evaluate(tmp_path / "half.laz", tiny_scene)["overall"]
    assert o["point_coverage"] == pytest.approx(0.5, abs=0.01)
    assert 0.5 < o["coverage"] < 1.0                      # voxels still hit by the other half
    assert o["accurate_coverage"] == pytest.approx(0.25, abs=0.01)
    assert o["epe_median"] == pytest.approx(res, rel=1.0)  # half exact, half 2*res


def test_subset_dvf_counts_missing_points(tiny_scene, tmp_path):
    cloud, truth, level = read_dvf(tiny_scene / "truth.laz")
    keep = np.arange(len(cloud)) % 3 != 0
    write_dvf(tmp_path / "sub.laz", cloud.subset(keep), truth[keep], level[keep])
    report = evaluate(tmp_path / "sub.laz", tiny_scene)
    assert report["overall"]["point_coverage"] == pytest.approx(2 / 3, abs=0.01)
    assert report["matched_points"] < report["source_points"]


def test_match_points_tolerance():
    ref = np.array([[2.6e6, 1.2e6, 500.0], [2.6e6 + 1, 1.2e6, 500.0]])
    q = np.array([[2.6e6 + 1.00005, 1.2e6, 500.0], [2.6e6 + 0.5, 1.2e6, 500.0]])
    np.testing.assert_array_equal(match_points(ref, q, 1e-4), [1, -1])


def test_trust_scores_of_known_errors(tiny_scene, tmp_path):
    """The truth plus an error of 1 sigma (0.01 m along x) with a covariance of 1 cm per axis:
    every vector lies inside its 95 % region; with 0.04 m (4 sigma) none does."""
    from click.testing import CliRunner

    from dvf_geo.cli import main
    from dvf_geo.dimensions import uncertainty_dimensions

    src = read_points(tiny_scene / "source.laz")
    _, truth, _ = read_dvf(tiny_scene / "truth.laz")
    n = len(src)
    cov6 = np.tile([1e-4, 0, 0, 1e-4, 0, 1e-4], (n, 1))
    normal = np.tile([0.0, 0.0, 1.0], (n, 1))
    scores = {}
    for err in (0.01, 0.04):
        d = truth + [err, 0.0, 0.0]
        unc = uncertainty_dimensions(d, cov6, normal, d[:, 2], np.full(n, 1e-4))
        path = tmp_path / f"{err}.laz"
        write_dvf(path, src, d, np.ones(n, np.uint8), unc)
        scores[err] = evaluate(path, tiny_scene)
    assert scores[0.01]["overall"]["calibration"] == 1.0
    assert scores[0.04]["overall"]["calibration"] == 0.0
    assert scores[0.01]["overall"]["normal_calibration"] == 1.0       # no error along z
    assert scores[0.01]["regions"]["stable"]["false_alarms"] == 0.0   # 1 sigma: not significant
    assert scores[0.04]["regions"]["stable"]["false_alarms"] == 1.0
    curve = scores[0.01]["calibration_curve"]
    assert curve["nominal"][-1] == 0.99 and curve["vectors"][-1] == 1.0
    r = CliRunner().invoke(main, ["evaluate", "--dvf", str(tmp_path / "0.01.laz"), "--truth",
                                  str(tiny_scene), "--plot", str(tmp_path / "cal.png")])
    assert r.exit_code == 0 and (tmp_path / "cal.png").read_bytes()[:4] == b"\x89PNG"
    r = CliRunner().invoke(main, ["evaluate", "--dvf", str(tiny_scene / "truth.laz"),
                                  "--truth", str(tiny_scene), "--plot", str(tmp_path / "x.png")])
    assert r.exit_code != 0 and "no uncertainty dimensions" in r.output
    assert not (tmp_path / "x.png").exists()
