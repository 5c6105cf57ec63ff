"""Baselines: C2C, M3C2 (checked against PDAL and CloudCompare on autzen-bmx), Piecewise ICP."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared

from dvf_geo.baselines import c2c_displacements, m3c2_displacements, piecewise_icp_displacements
from dvf_geo.config import M3C2Config, PiecewiseICPConfig, RunConfig
from dvf_geo.io import read_points
from dvf_geo.products.evaluate import evaluate
from dvf_geo.products.laz import read_dvf
from dvf_geo.workflow.run import run


def _autzen():
    a = read_points(shared("autzen-bmx", "autzen-bmx-2010.las"))
    b = read_points(shared("autzen-bmx", "autzen-bmx-2023.las"))
    cc = np.loadtxt(shared("autzen-bmx", "autzen-bmx-cc.txt"), delimiter=",", skiprows=1)
    pdal = np.loadtxt(shared("autzen-bmx", "autzen-bmx-m3c2.txt"), delimiter=",", skiprows=1)
    return a, b, cc, pdal


def test_m3c2_matches_pdal_and_cloudcompare_at_103_cores():
    a, b, cc, pdal = _autzen()
    assert len(cc) == len(pdal) == 103
    # With CloudCompare's normals, the same cylinder gives the same distances (mm level).
    _, d = m3c2_displacements(a.xyz, b.xyz, M3C2Config(cyl_radius=2.9, cyl_halflen=20.0), 10.0,
                              cores=cc[:, :3], normals=cc[:, 25:28])
    ok = np.isfinite(d) & np.isfinite(cc[:, 24]) & np.isfinite(pdal[:, 21])
    assert ok.sum() >= 95
    assert np.median(np.abs(d[ok] - cc[ok, 24])) < 0.002
    assert np.median(np.abs(d[ok] - pdal[ok, 21])) < 0.002
    # With its own normals (radius 1.5), still within centimetres for most cores.
    _, d2 = m3c2_displacements(a.xyz, b.xyz, M3C2Config(normal_radius=1.5, cyl_radius=2.9,
                                                        cyl_halflen=20.0), 10.0, cores=cc[:, :3])
    ok = np.isfinite(d2) & np.isfinite(cc[:, 24])
    assert np.median(np.abs(d2[ok] - cc[ok, 24])) < 0.05


def test_m3c2_reproduces_pdals_unit_test_at_3_cores():
    """PDAL's M3C2FilterTest: a cylinder shorter (half length 2.76) than its radius (10.49)."""
    a, b, _, _ = _autzen()
    cores = np.loadtxt(shared("autzen-bmx", "autzen-bmx-cores.txt"), delimiter=",", skiprows=1)
    _, d = m3c2_displacements(a.xyz, b.xyz, M3C2Config(normal_radius=5.24414,
                                                       cyl_radius=10.4882815,
                                                       cyl_halflen=2.763006), 10.0, cores=cores)
    np.testing.assert_allclose(d, [1.396, 0.670, 1.246], atol=0.01)


def test_m3c2_vector_is_distance_along_normal():
    a, b, cc, _ = _autzen()
    v, d = m3c2_displacements(a.xyz, b.xyz, M3C2Config(normal_radius=3.0, cyl_radius=3.0),
                              10.0, cores=cc[:10, :3])
    ok = np.isfinite(d)
    np.testing.assert_allclose(np.linalg.norm(v[ok], axis=1), np.abs(d[ok]), rtol=1e-9)


def test_c2c_and_piecewise_icp_on_a_shifted_surface():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 30, (40_000, 2))
    z = 0.4 * np.sin(xy[:, 0] * 1.1) * np.cos(xy[:, 1] * 0.8)
    src = np.column_stack([xy, z]) + [2.6e6, 1.2e6, 500.0]
    xy2 = rng.uniform(0, 30, (40_000, 2))
    tgt = np.column_stack([xy2, 0.4 * np.sin(xy2[:, 0] * 1.1) * np.cos(xy2[:, 1] * 0.8)])
    shift = np.array([0.3, -0.2, 0.0])
    tgt = tgt + [2.6e6, 1.2e6, 500.0] + shift
    d = c2c_displacements(src, tgt, 5.0)
    assert np.isfinite(d).all() and np.linalg.norm(d, axis=1).max() < 0.7
    d = piecewise_icp_displacements(src, tgt, PiecewiseICPConfig(tile_size=5.0, iterations=40))
    inner = np.all((xy > 6) & (xy < 24), axis=1)
    ok = inner & np.isfinite(d).all(axis=1)
    assert ok.sum() > 0.8 * inner.sum()
    # point-to-point ICP creeps towards the shift (|shift| = 0.36 m)
    assert np.median(np.linalg.norm(d[ok] - shift, axis=1)) < 0.15


@pytest.mark.parametrize("method", ["m3c2", "piecewise-icp"])
def test_baseline_methods_run_end_to_end(tiny_scene, tmp_path, method):
    info = run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / method,
               method=method)
    assert info["method"] == method and info["coverage"] > 0.3
    report = evaluate(tmp_path / method / "displacements.laz", tiny_scene)
    assert report["regions"]["stable"]["accurate_coverage"] > 0.3
    cloud, d, level = read_dvf(tmp_path / method / "displacements.laz")
    rank, nd = cloud.dims["DVFRank"], cloud.dims["DVFNormalDistance"].astype(float)
    if method == "m3c2":       # a rank-1 vector: py4dgeo's distance and LoD along the normal
        v = level > 0
        lod = cloud.dims["DVFNormalLoD95"].astype(float)
        assert np.isfinite(nd[v]).all() and np.isfinite(lod[v]).mean() > 0.99
        assert (rank[v & np.isfinite(lod)] == 1).all()   # py4dgeo's LoD can be NaN alone
        n = np.column_stack([cloud.dims[f"DVFNormal{a}"] for a in "XYZ"]).astype(float)
        assert np.allclose(np.einsum("ij,ij->i", d[v], n[v]), nd[v], atol=1e-4)
        assert (lod[v & np.isfinite(lod)] > 0).all()
        assert 0.5 < report["overall"]["normal_calibration"] <= 1.0
    else:                      # no uncertainty: rank 0, nothing significant, no normal
        assert (rank == 0).all() and np.isnan(nd).all()
        assert (cloud.dims["DVFSignificant"] == 0).all()


def test_registration_error_reaches_m3c2s_lod(tiny_scene, tmp_path):
    runs = {}
    for reg in (0.0, 0.05):
        cfg = RunConfig(registration_error=reg)
        run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / str(reg), cfg,
            method="m3c2")
        cloud, _, level = read_dvf(tmp_path / str(reg) / "displacements.laz")
        runs[reg] = cloud.dims["DVFNormalLoD95"].astype(float)[level > 0]
    # M3C2 adds it linearly: LoD = 1.96 (sqrt(σ1²/n1 + σ2²/n2) + reg)
    ok = np.isfinite(runs[0.0])
    assert ok.mean() > 0.99 and np.allclose(runs[0.05][ok] - runs[0.0][ok], 1.96 * 0.05,
                                            atol=1e-4)


def test_m3c2_gives_no_normal_where_py4dgeo_estimates_none(tiny_scene):
    """py4dgeo leaves the direction of a core point without a normal uninitialised: those
    points get NaN, and two runs agree exactly."""
    from dvf_geo.baselines.m3c2 import m3c2

    src = read_points(tiny_scene / "source.laz").xyz
    tgt = read_points(tiny_scene / "target.laz").xyz
    (d1, lod1, n1), (d2, lod2, n2) = (m3c2(src, tgt, M3C2Config(), 5.0) for _ in range(2))
    for a, b in ((d1, d2), (lod1, lod2), (n1, n2)):
        np.testing.assert_array_equal(a, b)                   # NaN where the other has NaN
    has = np.isfinite(n1).all(1)
    assert has.mean() > 0.99 and np.allclose(np.linalg.norm(n1[has], axis=1), 1.0)
    assert np.isnan(n1[~has]).all() and np.isnan(d1[~has]).all()
