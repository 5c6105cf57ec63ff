"""GeoPackage output: float64 coordinates, attributes, thinning, empty fields, QGIS styles."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pyogrio
import pytest
import shapely
from pyproj import CRS

from dvf_geo.errors import OutputExistsError
from dvf_geo.io import PointCloud
from dvf_geo.products.gis import (
    DEFAULT_ARROWS,
    STYLES_DIR,
    grid_pick,
    grid_size_for,
    vector_attributes,
    write_gpkg,
)

LV95 = np.array([2_600_000.0, 1_200_000.0, 500.0])


def _read(path, layer):
    return pyogrio.read_dataframe(path, layer=layer)


def _surface(n: int, seed: int = 0) -> np.ndarray:
    """n points scattered on a 100 m x 80 m undulating surface in LV95."""
    rng = np.random.default_rng(seed)
    xy = rng.random((n, 2)) * [100.0, 80.0]
    z = 5.0 * np.sin(xy[:, 0] / 15.0) + 0.05 * xy[:, 1]
    return LV95 + np.column_stack([xy, z])


def test_vector_attributes_angles():
    d = np.array([[1.0, 0, 0], [0, 1, 1], [-1, 0, 0], [0, -2, 0], [0, 0, -1], [0, 0, 0]])
    a = vector_attributes(d)
    np.testing.assert_allclose(a["azimuth"][:4], [90.0, 0.0, 270.0, 180.0], atol=1e-12)
    np.testing.assert_allclose(a["elevation_angle"][:5], [0.0, 45.0, 0.0, 0.0, -90.0])
    np.testing.assert_allclose(a["magnitude"], [1.0, np.sqrt(2), 1.0, 2.0, 1.0, 0.0])
    assert np.isnan(a["azimuth"][4:]).all() and np.isnan(a["elevation_angle"][5])
    tiny = vector_attributes(np.array([[-1e-300, 1.0, 0.0]]))["azimuth"]
    assert 0.0 <= tiny[0] < 360.0


def test_lv95_millimetres_attributes_and_arrows(tmp_path):
    offsets = np.array([[0.0011, 0.0022, 0.0033], [12.3456, 7.0009, -1.2345],
                        [33.0001, 44.9999, 2.5], [50.0, 60.0, 0.0]])
    xyz = LV95 + offsets
    d = np.array([[0.001, 0.002, -0.003], [1.0, 0.0, 0.0], [np.nan] * 3, [0.0, 1.0, 1.0]])
    level = np.array([1, 2, 3, 1], dtype=np.uint8)        # the NaN vector counts as level 0
    patch = np.array([7, 8, 9, 10], dtype=np.int32)
    anchored = np.array([True, False, True, False])
    cloud = PointCloud(xyz, crs=CRS.from_epsg(2056))
    info = write_gpkg(tmp_path / "f.gpkg", cloud, d, level, {"patch": patch,
                                                             "image_anchored": anchored})
    assert info["points"] == info["arrows"] == info["estimated_points"] == 3
    keep = [0, 1, 3]
    for layer, gtype in (("displacements", "Point Z"), ("arrows", "LineString Z")):
        meta = pyogrio.read_info(tmp_path / "f.gpkg", layer=layer)
        assert meta["geometry_type"] == gtype and meta["crs"] == "EPSG:2056"
        df = _read(tmp_path / "f.gpkg", layer)
        for col in ("dx", "dy", "dz", "magnitude", "azimuth", "elevation_angle", "level",
                    "patch", "image_anchored"):
            assert col in df.columns, col
        np.testing.assert_array_equal(df["patch"], patch[keep])
        np.testing.assert_array_equal(df["level"], level[keep])
        np.testing.assert_array_equal(df["dx"], d[keep, 0])
        np.testing.assert_allclose(df["azimuth"], [np.degrees(np.arctan2(1, 2)), 90.0, 0.0])
    pts = shapely.get_coordinates(_read(tmp_path / "f.gpkg", "displacements").geometry,
                                  include_z=True)
    np.testing.assert_array_equal(pts, xyz[keep])          # float64, millimetres kept exactly
    lines = _read(tmp_path / "f.gpkg", "arrows").geometry
    ends = shapely.get_coordinates(lines, include_z=True).reshape(-1, 2, 3)
    np.testing.assert_array_equal(ends[:, 0], xyz[keep])
    np.testing.assert_allclose(ends[:, 1] - ends[:, 0], d[keep], atol=1e-9)


def test_empty_field_writes_valid_empty_layers(tmp_path):
    cloud = PointCloud(_surface(100), crs=CRS.from_epsg(2056))
    info = write_gpkg(tmp_path / "e.gpkg", cloud, np.full((100, 3), np.nan),
                      np.zeros(100, np.uint8), {"patch": np.zeros(100, np.int32)},
                      max_points=10)
    assert info["points"] == info["arrows"] == 0
    for layer, gtype in (("displacements", "Point Z"), ("arrows", "LineString Z")):
        meta = pyogrio.read_info(tmp_path / "e.gpkg", layer=layer)
        assert meta["features"] == 0 and meta["geometry_type"] == gtype
        assert meta["crs"] == "EPSG:2056" and "magnitude" in list(meta["fields"])


def test_thinning_is_even_deterministic_and_capped(tmp_path):
    xyz = _surface(60_000)
    size = grid_size_for(xyz, 3000)
    pick = grid_pick(xyz, size)
    assert 0.8 * 3000 <= len(pick) <= 3000
    np.testing.assert_array_equal(pick, grid_pick(xyz, size))            # deterministic
    # one pick per voxel, and every 10 m square of the surface keeps some points
    cells = np.floor((xyz[pick] - xyz.min(axis=0)) / size).astype(int)
    assert len(np.unique(cells, axis=0)) == len(pick)
    coarse = np.floor((xyz[pick, :2] - LV95[:2]) / 10.0).astype(int)
    assert len(np.unique(coarse, axis=0)) == 10 * 8
    # the same points whatever the input order (not random rows)
    perm = np.random.default_rng(1).permutation(len(xyz))
    np.testing.assert_array_equal(np.sort(perm[grid_pick(xyz[perm], size)]), pick)

    d = np.tile([0.1, -0.2, 0.05], (len(xyz), 1))
    cloud = PointCloud(xyz, crs=CRS.from_epsg(2056))
    info = write_gpkg(tmp_path / "t.gpkg", cloud, d, np.ones(len(xyz), np.uint8),
                      max_points=3000)
    assert info["points"] <= 3000 and info["voxel_size_m"] > 0
    assert 0.8 * DEFAULT_ARROWS <= info["arrows"] <= 1.05 * DEFAULT_ARROWS
    assert pyogrio.read_info(tmp_path / "t.gpkg", layer="displacements")["features"] == \
        info["points"]
    # an explicit spacing: one arrow per occupied horizontal cell
    info = write_gpkg(tmp_path / "s.gpkg", cloud, d, np.ones(len(xyz), np.uint8),
                      arrow_spacing=5.0)
    arrows = shapely.get_coordinates(_read(tmp_path / "s.gpkg", "arrows").geometry)[::2]
    cells = np.floor((arrows - xyz[:, :2].min(axis=0)) / 5.0).astype(int)
    assert info["arrow_spacing_m"] == 5.0 and len(np.unique(cells, axis=0)) == len(arrows)
    assert len(arrows) == 20 * 16


@pytest.mark.parametrize("name, symbol", [("displacements", "marker"), ("arrows", "line")])
def test_qgis_styles_are_graduated_on_magnitude(name, symbol):
    root = ET.parse(STYLES_DIR / f"{name}.qml").getroot()
    assert root.tag == "qgis" and root.get("version", "").startswith("3.")
    renderer = root.find("renderer-v2")
    assert renderer.get("type") == "graduatedSymbol" and renderer.get("attr") == "magnitude"
    ranges = renderer.findall("ranges/range")
    symbols = renderer.findall("symbols/symbol")
    assert len(ranges) == len(symbols) >= 5
    assert {s.get("type") for s in symbols} == {symbol}
    assert {r.get("symbol") for r in ranges} == {s.get("name") for s in symbols}
    lower = [float(r.get("lower")) for r in ranges]
    upper = [float(r.get("upper")) for r in ranges]
    assert lower[0] == 0.0 and lower[1:] == upper[:-1]


def test_normal_distance_style_is_diverging_and_greys_out_within_lod():
    root = ET.parse(STYLES_DIR / "normal_distances.qml").getroot()
    renderer = root.find("renderer-v2")
    assert renderer.get("type") == "graduatedSymbol"
    assert renderer.get("attr") == "normal_distance"
    ranges = renderer.findall("ranges/range")
    lower = np.array([float(r.get("lower")) for r in ranges])
    upper = np.array([float(r.get("upper")) for r in ranges])
    assert np.all(lower[1:] == upper[:-1]) and np.allclose(lower, -upper[::-1])
    colours = {e.get("value") for e in renderer.find("symbols").iter("Option")
               if e.get("name") == "color"}
    assert len(colours) == len(ranges)
    expressions = [e.get("value") for e in renderer.iter("Option")
                   if e.get("name") == "expression"]
    assert expressions and all('"normal_significant" = 0' in x for x in expressions)


def test_normal_distance_layer_holds_points_without_vectors(tmp_path):
    xyz = _surface(400)
    cloud = PointCloud(xyz, crs=CRS.from_epsg(2056))
    d = np.full((400, 3), np.nan)
    d[:100] = [0.0, 0.0, 0.3]
    level = (np.arange(400) < 100).astype(np.uint8)
    distance = np.where(np.arange(400) < 300, 0.3, np.nan)
    distance[200:250] = 0.01
    lod = np.full(400, 0.05)
    info = write_gpkg(tmp_path / "n.gpkg", cloud, d, level,
                      {"normal_distance": distance, "normal_lod95": lod})
    layer = _read(tmp_path / "n.gpkg", "normal_distances")
    assert info["normal_points"] == len(layer) == 300 and info["points"] == 100
    assert (layer["level"] == 0).sum() == 200
    assert np.array_equal(layer["normal_significant"], np.abs(layer["normal_distance"]) > 0.05)
    assert (layer["normal_significant"] == 0).sum() == 50
    got = shapely.get_coordinates(layer.geometry, include_z=True)
    assert np.allclose(np.sort(got[:, 2]), np.sort(xyz[:300, 2]))
    styles = _read(tmp_path / "n.gpkg", "layer_styles")
    assert sorted(styles["f_table_name"]) == ["arrows", "displacements", "normal_distances"]
    thin = write_gpkg(tmp_path / "t.gpkg", cloud, d, level,
                      {"normal_distance": distance, "normal_lod95": lod}, max_points=50)
    assert 40 <= thin["normal_points"] <= 50 and thin["points"] <= 50


def test_styles_stored_as_layer_defaults(tmp_path):
    cloud = PointCloud(_surface(50), crs=CRS.from_epsg(2056))
    write_gpkg(tmp_path / "f.gpkg", cloud, np.zeros((50, 3)), np.ones(50, np.uint8))
    assert "layer_styles" in pyogrio.list_layers(tmp_path / "f.gpkg")[:, 0]
    styles = _read(tmp_path / "f.gpkg", "layer_styles")
    assert sorted(styles["f_table_name"]) == ["arrows", "displacements"]
    assert styles["useAsDefault"].all() and (styles["f_geometry_column"] == "geom").all()
    for qml in styles["styleQML"]:
        assert ET.fromstring(qml).find("renderer-v2").get("attr") == "magnitude"
    write_gpkg(tmp_path / "n.gpkg", cloud, np.zeros((50, 3)), np.ones(50, np.uint8),
               styles=False)
    assert "layer_styles" not in pyogrio.list_layers(tmp_path / "n.gpkg")[:, 0]


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    calls = []
    real = pyogrio.write_dataframe

    def failing(frame, path, layer, **kw):
        calls.append(layer)
        if layer == "arrows":
            raise OSError("disk full")
        return real(frame, path, layer=layer, **kw)

    monkeypatch.setattr(pyogrio, "write_dataframe", failing)
    cloud = PointCloud(_surface(20), crs=CRS.from_epsg(2056))
    with pytest.raises(OSError):
        write_gpkg(tmp_path / "f.gpkg", cloud, np.zeros((20, 3)), np.ones(20, np.uint8))
    assert calls == ["displacements", "arrows"] and list(tmp_path.iterdir()) == []


def test_run_writes_the_geopackage(tiny_scene, tmp_path, monkeypatch):
    from dvf_geo.workflow import run as run_module

    monkeypatch.setattr(run_module, "GPKG_MAX_POINTS", 2000)
    out = tmp_path / "r"
    info = run_module.run(tiny_scene / "source.laz", tiny_scene / "target.laz", out,
                          method="c2c")
    rj = json.loads((out / "run.json").read_text())
    assert rj["gpkg"] == info["gpkg"] and 0 < rj["gpkg"]["points"] <= 2000
    assert rj["gpkg"]["voxel_size_m"] > 0 and rj["gpkg"]["arrows"] > 0
    assert rj["gpkg"]["estimated_points"] == info["counts"]["estimated_points"]
    meta = pyogrio.read_info(out / "displacements.gpkg", layer="displacements")
    assert meta["features"] == rj["gpkg"]["points"] and meta["crs"] == "EPSG:2056"
    with pytest.raises(OutputExistsError, match="displacements.gpkg"):
        run_module.run(tiny_scene / "source.laz", tiny_scene / "target.laz", out,
                       method="c2c")
