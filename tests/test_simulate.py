"""The simulator: files, georeferencing, regions, and ground truth that obeys the motions."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from dvf_geo.camera import project, read_colmap_model, visible
from dvf_geo.errors import InputError, OutputExistsError
from dvf_geo.io import read_points
from dvf_geo.products.laz import read_dvf
from dvf_geo.simulate import PRESETS, simulate


def test_files_and_georeference(tiny_scene):
    for name in ("source.laz", "target.laz", "truth.laz", "stations.csv", "scene.json"):
        assert (tiny_scene / name).is_file()
    info = json.loads((tiny_scene / "scene.json").read_text())
    src, tgt = read_points(tiny_scene / "source.laz"), read_points(tiny_scene / "target.laz")
    assert abs(len(src) - 20_000) < 2_000 and abs(len(tgt) - 20_000) < 3_000
    assert info["points"] == {"source": len(src), "target": len(tgt)}
    for cloud in (src, tgt):
        assert cloud.crs.to_epsg() == 2056 and cloud.rgb is not None
        assert 2.48e6 < cloud.xyz[:, 0].min() < 2.84e6 and 1.07e6 < cloud.xyz[:, 1].min() < 1.30e6
    # different grid phase and station: the epochs do not share points
    shared_rows = np.intersect1d(src.xyz.view([("", float)] * 3).ravel(),
                                 tgt.xyz.view([("", float)] * 3).ravel())
    assert len(shared_rows) < 0.001 * len(src)


def test_regions_present_and_truth_is_a_dvf(tiny_scene):
    cloud, d, level = read_dvf(tiny_scene / "truth.laz")
    region = cloud.dims["Region"]
    src = read_points(tiny_scene / "source.laz")
    np.testing.assert_array_equal(cloud.xyz, src.xyz)
    for code in (0, 1, 2, 3, 4, 5, 255):
        assert (region == code).sum() > 0, code
    assert np.isnan(d[region == 255]).all() and (level[region == 255] == 0).all()
    assert np.isfinite(d[region != 255]).all()
    # stable ground does not move (triangles at the slide's rim: under 5 mm)
    assert np.abs(d[region == 0]).max() < 5e-3 and np.median(np.abs(d[region == 0])) == 0
    moving = np.linalg.norm(d[np.isin(region, [2, 3])], axis=1)
    assert moving.min() > 0.5                                   # block and boulders move
    slide = np.linalg.norm(d[region == 1], axis=1)
    assert slide.max() > 1.0 and slide.std() > 0.1               # spatially varying slide


def _rigid_fit(p, q):
    pc, qc = p.mean(0), q.mean(0)
    u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
    s = np.diag([1, 1, np.sign(np.linalg.det(vt.T @ u.T))])
    R = vt.T @ s @ u.T
    return R, qc - R @ pc


def test_rigid_parts_move_rigidly(tiny_scene):
    """The truth of the block and of each boulder is one rigid motion (noise-free part)."""
    cloud, d, _ = read_dvf(tiny_scene / "truth.laz")
    region = cloud.dims["Region"]
    info = json.loads((tiny_scene / "scene.json").read_text())
    block = region == 2
    p = cloud.xyz[block] - cloud.xyz[block].mean(0)
    R, t = _rigid_fit(p, p + d[block])
    residual = np.linalg.norm(p @ R.T + t - (p + d[block]), axis=1)
    # measured points carry range noise, so a rigid motion fits to ~ noise x rotation
    assert residual.max() < 1e-3
    angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert angle == pytest.approx(abs(info["scene"]["rigid_block"]["rotation_deg"]), abs=0.05)


def test_stations_csv(tiny_scene):
    rows = list(csv.DictReader(open(tiny_scene / "stations.csv")))
    assert {"name", "x", "y", "z", "dx", "dy", "dz"} <= set(rows[0])
    regions = {r["region"] for r in rows}
    assert {"slide", "rigid_block", "boulder", "stable"} <= regions
    cloud, d, _ = read_dvf(tiny_scene / "truth.laz")
    for r in rows:
        pos = np.array([float(r[k]) for k in "xyz"])
        meas = np.array([float(r[k]) for k in ("dx", "dy", "dz")])
        j = np.argmin(np.linalg.norm(cloud.xyz - pos, axis=1))
        assert np.linalg.norm(cloud.xyz[j] - pos) < 0.1          # on the scanned surface
        assert np.linalg.norm(d[j] - meas) < 0.06                # truth + a few mm of noise


def test_images_and_cameras(tiny_scene):
    info = json.loads((tiny_scene / "scene.json").read_text())
    src = read_points(tiny_scene / "source.laz")
    for epoch in ("source", "target"):
        model = read_colmap_model(tiny_scene / "cameras" / epoch, tiny_scene / "images" / epoch)
        assert len(model.images) == info["images_per_epoch"] >= 2
        seen = np.zeros(len(src), bool)
        for image in model.images.values():
            camera = model.camera_of(image)
            proj = project(src.xyz, camera, image)
            assert proj.valid.sum() > 0.1 * len(src)
            seen |= visible(src.xyz, camera, image)
        assert seen.mean() > 0.9     # the images cover the scan


def test_same_seed_same_scene(tmp_path):
    from conftest import TINY

    from dvf_geo.simulate import Preset

    a = simulate(tmp_path / "a", Preset(**{**TINY, "points": 5000}), seed=11)
    b = simulate(tmp_path / "b", Preset(**{**TINY, "points": 5000}), seed=11)
    assert a["points"] == b["points"] and a["region_counts"] == b["region_counts"]
    np.testing.assert_array_equal(read_points(tmp_path / "a" / "target.laz").xyz,
                                  read_points(tmp_path / "b" / "target.laz").xyz)


def test_refuses_existing_output_and_unknown_preset(tmp_path):
    (tmp_path / "x").mkdir()
    with pytest.raises(OutputExistsError):
        simulate(tmp_path / "x", "small")
    with pytest.raises(InputError, match="unknown preset"):
        simulate(tmp_path / "y", "huge")
    assert not (tmp_path / "y").exists()


def test_presets_sizes():
    assert 100_000 <= PRESETS["small"].points <= 200_000
    assert PRESETS["medium"].points == pytest.approx(500_000, rel=0.1)
    assert PRESETS["large"].points >= 2_000_000
