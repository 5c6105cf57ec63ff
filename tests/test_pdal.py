"""The PDAL pipelines and the built-in executor (``dvfgeo pdal run``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pyproj import CRS

from dvf_geo.cli import main
from dvf_geo.errors import ConfigError, OutputExistsError, PointCloudError
from dvf_geo.io import PointCloud, read_points, write_points
from dvf_geo.pdal import executor
from dvf_geo.pdal.executor import build, load_pipeline, normalise, run_pipeline
from dvf_geo.pdal.options import STAGES, resolve
from dvf_geo.pdal.smrf import smrf
from dvf_geo.pdal.stages import (crop, outlier, range_mask, reprojection, split_tiles,
                                 transformation)

from conftest import ROOT, shared

PIPELINES = ROOT / "pdal_pipelines"
LONE_STAR = ("lone-star", "lone-star.laz")
LIDARHD = ("lidarhd", "las_with_several_extra_byte_bloc.laz")


def _opts(stage: str, **given) -> dict:
    return resolve(stage, given)


@pytest.fixture(scope="module")
def lone_star() -> PointCloud:
    """A 10 m x 10 m crop of the lone-star scan (about 12k points)."""
    return read_points(shared(*LONE_STAR), (np.array([515380.0, 4918350.0]),
                                            np.array([515390.0, 4918360.0])))


@pytest.fixture(scope="module")
def lidarhd() -> PointCloud:
    """A 30 m x 30 m crop of the lidarhd tile (EPSG:2154, extra bytes)."""
    return read_points(shared(*LIDARHD), (np.array([484800.0, 6632740.0]),
                                          np.array([484830.0, 6632770.0])))


def _run(tmp_path: Path, stages: list, sets=(), **kw) -> dict:
    path = tmp_path / "p.json"
    path.write_text(json.dumps(stages))
    return run_pipeline(path, sets, engine="builtin", **kw)


# ---------------------------------------------------------------- shipped pipelines


@pytest.mark.parametrize("path", sorted(PIPELINES.glob("*.json")), ids=lambda p: p.name)
def test_shipped_pipeline_parses_and_is_supported(path):
    items = load_pipeline(path)
    assert all(item["type"] in STAGES for item in items)
    stages = build(items)
    assert stages[0].type.startswith("readers.") and stages[-1].type.startswith("writers.")


def test_shipped_pipelines_are_the_documented_ones():
    names = {p.name for p in PIPELINES.glob("*.json")}
    assert {"preprocess.json", "preprocess-ground.json", "georeference.json", "tile.json",
            "copc.json", "export.json"} <= names
    readme = (PIPELINES / "README.md").read_text()
    assert all(n in readme for n in names)


# ---------------------------------------------------------------- outlier + range


def test_statistical_outliers_marked_7_and_removed_by_range(lone_star, tmp_path):
    cloud = lone_star.subset(np.arange(0, len(lone_star), 6))  # ~2000 points
    far = cloud.xyz[:5] + np.array([0.0, 0.0, 3.0])
    cloud = PointCloud(np.vstack([cloud.xyz, far]),
                       classification=np.zeros(len(cloud) + 5, np.uint8))
    opt = _opts("filters.outlier")
    assert (opt["method"], opt["mean_k"], opt["multiplier"]) == ("statistical", 8, 2.0)
    marked = outlier(cloud, opt)[0]
    cls = marked.classification
    assert np.all(cls[-5:] == 7)
    # brute force: mean distance to the 8 nearest others > mean + 2 std (ddof 1)
    d = np.linalg.norm(cloud.xyz[:, None] - cloud.xyz[None], axis=2)
    mu = np.sort(d, axis=1)[:, 1:9].mean(axis=1)
    expect = mu > mu.mean() + 2.0 * mu.std(ddof=1)
    assert np.array_equal(cls == 7, expect)
    kept = range_mask(marked, "Classification![7:7]")
    assert kept.sum() == len(cloud) - expect.sum()


def test_radius_outlier_defaults():
    rng = np.random.default_rng(1)
    xyz = np.vstack([rng.uniform(0, 2, (400, 3)), [[50.0, 50.0, 50.0]]])
    opt = _opts("filters.outlier", method="radius")
    assert (opt["radius"], opt["min_k"], opt["class"]) == (1.0, 2, 7)
    cls = outlier(PointCloud(xyz), opt)[0].classification
    assert cls[-1] == 7 and np.all(cls[:-1] == 0)


def test_range_syntax():
    z = np.arange(0.0, 50.0)
    cloud = PointCloud(np.column_stack([z, z, z]), classification=(np.arange(50) % 8)
                       .astype(np.uint8))
    assert range_mask(cloud, "Z[10:]").sum() == 40
    assert np.array_equal(np.flatnonzero(range_mask(cloud, "Z(10:20]")), np.arange(11, 21))
    assert np.array_equal(range_mask(cloud, "Z!(20:40]"), (z <= 20) | (z > 40))
    assert np.array_equal(range_mask(cloud, "Z[:5)"), z < 5)
    c = cloud.classification
    ored = range_mask(cloud, "Classification[1:2], Classification[6:7]")
    assert np.array_equal(ored, np.isin(c, [1, 2, 6, 7]))
    anded = range_mask(cloud, "Classification[1:2],Z[0:20]")
    assert np.array_equal(anded, np.isin(c, [1, 2]) & (z <= 20))
    assert np.array_equal(range_mask(cloud, "Classification![7:7]"), c != 7)
    for bad in ("Z[1;2]", "Z[a:2]", "Nope[1:2]", ""):
        with pytest.raises(ConfigError):
            range_mask(cloud, bad)


# ---------------------------------------------------------------- smrf


def test_smrf_plane_ground_boxes_not():
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 60, (30_000, 2))
    z = 100.0 + 0.05 * xy[:, 0] + rng.normal(0, 0.02, len(xy))
    box = np.zeros(len(xy), bool)
    for x0, y0 in ((10, 10), (35, 20), (20, 42)):
        inside = (xy[:, 0] > x0) & (xy[:, 0] < x0 + 6) & (xy[:, 1] > y0) & (xy[:, 1] < y0 + 6)
        z[inside] += 4.0
        box |= inside
    opt = _opts("filters.smrf")
    assert (opt["cell"], opt["slope"], opt["threshold"], opt["window"], opt["scalar"]) == (
        1.0, 0.15, 0.5, 18.0, 1.25)
    cls = smrf(PointCloud(np.column_stack([xy, z])), opt).classification
    assert np.mean(cls[~box] == 2) > 0.95
    assert np.mean(cls[box] == 2) < 0.05
    assert set(np.unique(cls)) <= {1, 2}


# ---------------------------------------------------------------- crop, transformation


def test_crop_keeps_exactly_the_points_inside(lone_star):
    xyz = lone_star.xyz
    opt = _opts("filters.crop", bounds="([515382, 515386.5], [4918352, 4918355])")
    inside = ((xyz[:, 0] >= 515382) & (xyz[:, 0] <= 515386.5) & (xyz[:, 1] >= 4918352)
              & (xyz[:, 1] <= 4918355))
    assert 0 < inside.sum() < len(xyz)
    assert np.array_equal(crop(lone_star, opt)[0].xyz, xyz[inside])
    out = crop(lone_star, dict(opt, outside=True))[0]
    assert np.array_equal(out.xyz, xyz[~inside])
    zmid = float(np.median(xyz[:, 2]))
    opt3 = _opts("filters.crop", bounds=f"([515382, 515386.5], [4918352, 4918355], "
                                        f"[{zmid}, 9999])")
    assert len(crop(lone_star, opt3)[0]) == int((inside & (xyz[:, 2] >= zmid)).sum())


def test_transformation_exact_float64_and_written_to_mm(tmp_path):
    rng = np.random.default_rng(0)
    local = rng.uniform(-50, 50, (2000, 3))
    a = np.deg2rad(30.0)
    m = np.array([[np.cos(a), -np.sin(a), 0, 2_600_000.123],
                  [np.sin(a), np.cos(a), 0, 1_200_000.456], [0, 0, 1, 450.789], [0, 0, 0, 1]])
    opt = _opts("filters.transformation", matrix=" ".join(repr(float(v)) for v in m.ravel()))
    moved = transformation(PointCloud(local), opt)[0].xyz
    assert np.array_equal(moved, local @ m[:3, :3].T + m[:3, 3])
    back = transformation(PointCloud(moved), dict(opt, invert=True))[0].xyz
    assert np.abs(back - local).max() < 1e-8
    src = tmp_path / "local.laz"
    write_points(src, PointCloud(local))
    _run(tmp_path, [str(src), {"type": "filters.transformation", "matrix": opt["matrix"]
                               .ravel().tolist()},
                    {"type": "writers.las", "filename": str(tmp_path / "lv95.laz"),
                     "a_srs": "EPSG:2056", "scale_x": 0.0001, "scale_y": 0.0001,
                     "scale_z": 0.0001, "offset_x": "auto", "offset_y": "auto",
                     "offset_z": "auto"}])
    out = read_points(tmp_path / "lv95.laz")
    assert out.crs.to_epsg() == 2056
    expect = read_points(src).xyz @ m[:3, :3].T + m[:3, 3]
    assert len(out) == 2000 and np.abs(out.xyz - expect).max() < 1e-3


# ---------------------------------------------------------------- reprojection, writers


def test_reprojection_2154_to_4326_and_back(lidarhd):
    assert lidarhd.crs.to_epsg() == 2154 and len(lidarhd) > 100
    geo = reprojection(lidarhd, _opts("filters.reprojection", out_srs="EPSG:4326"))[0]
    assert geo.crs.to_epsg() == 4326
    assert np.all((geo.xyz[:, 0] > -5) & (geo.xyz[:, 0] < 10))   # longitude first
    assert np.all((geo.xyz[:, 1] > 41) & (geo.xyz[:, 1] < 52))
    back = reprojection(geo, _opts("filters.reprojection", out_srs="EPSG:2154"))[0]
    assert np.abs(back.xyz - lidarhd.xyz).max() < 1e-3


def test_writer_a_srs_extra_dims_and_export_pipeline(lidarhd, tmp_path):
    src = tmp_path / "hd.laz"
    write_points(src, lidarhd)
    out = tmp_path / "hd-out.laz"
    _run(tmp_path, [str(src), {"type": "writers.las", "filename": str(out),
                               "a_srs": "EPSG:2056", "extra_dims": "Deviation=double",
                               "forward": "all"}])
    got = read_points(out)
    assert got.crs.equals(CRS.from_epsg(2056)) and len(got) == len(lidarhd)
    assert got.dims["Deviation"].dtype == np.float64 and "ExtraBytes" not in got.dims
    assert np.allclose(got.dims["Deviation"], lidarhd.dims["Deviation"])
    # export.json: the displacement dimensions with their PDAL types
    n = 500
    d = np.random.default_rng(2).normal(size=(n, 3))
    dvf = tmp_path / "displacements.laz"
    write_points(dvf, PointCloud(lidarhd.xyz[:n], crs=lidarhd.crs),
                 {"DisplacementX": d[:, 0], "DisplacementY": d[:, 1], "DisplacementZ": d[:, 2],
                  "DisplacementMagnitude": np.linalg.norm(d, axis=1),
                  "DVFLevel": np.ones(n, np.int32)})
    exported = tmp_path / "export.laz"
    run_pipeline(PIPELINES / "export.json", [f"readers.las.filename={dvf}",
                                              f"writers.las.filename={exported}"],
                 engine="builtin")
    got = read_points(exported)
    assert got.dims["DVFLevel"].dtype == np.uint8
    assert got.dims["DisplacementMagnitude"].dtype == np.float64
    assert np.array_equal(got.dims["DisplacementX"], d[:, 0])
    assert got.crs.to_epsg() == 2154


# ---------------------------------------------------------------- splitter


def test_splitter_buffered_tiles_cores_partition(tmp_path):
    rng = np.random.default_rng(4)
    xy = rng.uniform([3.0, 7.0], [250.0, 180.0], (5000, 2))
    tiles = split_tiles(xy, 100.0, 10.0, (0.0, 0.0))
    core_count = np.zeros(len(xy), int)
    total = 0
    for (i, j), ids in tiles:
        p = xy[ids]
        assert np.all((p[:, 0] >= i * 100 - 10) & (p[:, 0] < (i + 1) * 100 + 10))
        core = ((p[:, 0] >= i * 100) & (p[:, 0] < (i + 1) * 100) & (p[:, 1] >= j * 100)
                & (p[:, 1] < (j + 1) * 100))
        core_count[ids[core]] += 1
        total += len(ids)
    assert np.all(core_count == 1) and total > len(xy)  # cores partition, tiles overlap
    src = tmp_path / "in.laz"
    write_points(src, PointCloud(np.column_stack([xy, np.zeros(len(xy))])))
    info = run_pipeline(PIPELINES / "tile.json", [f"readers.las.filename={src}",
                                                  f"writers.las.filename={tmp_path}/t_#.laz"],
                        engine="builtin")
    assert len(info["outputs"]) == len(tiles) == len(list(tmp_path.glob("t_*.laz")))
    assert sum(o["points"] for o in info["outputs"]) == total


class _Bindings:
    """PDAL's Python bindings as far as dvfgeo uses them (``Pipeline(json).execute()``),
    running the pipeline with the built-in executor: it names a ``#`` template's files as
    PDAL does (numbered from 1)."""

    class Pipeline:
        def __init__(self, text: str) -> None:
            self.stages = build(normalise(json.loads(text)))

        def execute(self) -> int:
            outputs = executor._builtin(self.stages, True, lambda m: None)
            return sum(o["points"] for o in outputs)


def test_bindings_path_reports_every_tile(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pdal", _Bindings)
    src = tmp_path / "in.laz"
    xy = np.random.default_rng(8).uniform([0.0, 0.0], [250.0, 90.0], (3000, 2))
    write_points(src, PointCloud(np.column_stack([xy, np.zeros(len(xy))])))
    out = tmp_path / "tiles"
    out.mkdir()
    sets = [f"readers.las.filename={src}", f"writers.las.filename={out}/t_#.laz"]
    info = run_pipeline(PIPELINES / "tile.json", sets)
    assert info["engine"] == "pdal"
    written = sorted(out.iterdir())
    names = [f"t_{i}.laz" for i in range(1, len(written) + 1)]      # in PDAL's order
    assert len(written) > 3 and [Path(o["filename"]).name for o in info["outputs"]] == names
    assert [o["points"] for o in info["outputs"]] == [len(read_points(out / n)) for n in names]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    stamp = [f.stat().st_mtime_ns for f in written]
    with pytest.raises(OutputExistsError):          # the tiles exist: nothing replaced
        run_pipeline(PIPELINES / "tile.json", sets)
    assert [f.stat().st_mtime_ns for f in sorted(out.iterdir())] == stamp
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    assert len(run_pipeline(PIPELINES / "tile.json", sets, overwrite=True)["outputs"]) \
        == len(written)
    one = run_pipeline(PIPELINES / "preprocess.json", [f"readers.las.filename={src}",
                                                       f"writers.las.filename={tmp_path}/p.laz"])
    assert one["outputs"] == [{"filename": str(tmp_path / "p.laz"),
                               "points": len(read_points(tmp_path / "p.laz"))}]


# ---------------------------------------------------------------- forms and errors


def test_pipeline_forms_tags_and_inputs(tmp_path):
    src = tmp_path / "a.laz"
    write_points(src, PointCloud(np.random.default_rng(5).uniform(0, 10, (300, 3))))
    info = _run(tmp_path, {"pipeline": [
        {"filename": str(src), "tag": "r"},
        {"type": "filters.crop", "bounds": "([0, 5], [0, 10])", "tag": "c", "inputs": ["r"]},
        {"type": "writers.las", "filename": str(tmp_path / "b.las"), "inputs": "c"}]})
    assert info["outputs"][0]["points"] == int((read_points(src).xyz[:, 0] <= 5).sum())
    assert [s["type"] for s in normalise(["x.laz", "y.copc.laz"])] == ["readers.las",
                                                                      "writers.copc"]
    _run(tmp_path, [str(src), str(tmp_path / "c.copc.laz")])
    assert len(read_points(tmp_path / "c.copc.laz")) == 300


def test_errors(tmp_path):
    src = tmp_path / "a.laz"
    write_points(src, PointCloud(np.random.default_rng(6).uniform(0, 10, (100, 3))))
    out = str(tmp_path / "o.laz")
    with pytest.raises(ConfigError, match="unknown stage 'filters.nope'.*filters.smrf"):
        _run(tmp_path, [str(src), {"type": "filters.nope"}, out])
    with pytest.raises(ConfigError, match="unknown option 'mean_kk'"):
        _run(tmp_path, [str(src), {"type": "filters.outlier", "mean_kk": 3}, out])
    with pytest.raises(ConfigError, match="'mean_k' must be an integer"):
        _run(tmp_path, [str(src), {"type": "filters.outlier", "mean_k": "many"}, out])
    with pytest.raises(ConfigError, match="16 numbers"):
        _run(tmp_path, [str(src), {"type": "filters.transformation", "matrix": "1 0 0"}, out])
    with pytest.raises(PointCloudError, match="file not found"):
        _run(tmp_path, [str(tmp_path / "missing.laz"), out])
    with pytest.raises(ConfigError, match="not found in the point cloud"):
        _run(tmp_path, [str(src), {"type": "writers.las", "filename": out,
                                   "extra_dims": "Missing=double"}])
    assert not Path(out).exists()  # nothing half-written
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())
    _run(tmp_path, [str(src), out])
    with pytest.raises(OutputExistsError):
        _run(tmp_path, [str(src), out])
    _run(tmp_path, [str(src), out], overwrite=True)


def test_cli_one_line_error_and_success(tmp_path):
    src = tmp_path / "a.laz"
    write_points(src, PointCloud(np.random.default_rng(7).uniform(0, 10, (100, 3))))
    runner = CliRunner()
    args = ["pdal", "run", str(PIPELINES / "preprocess.json"),
            "--set", f"readers.las.filename={src}",
            "--set", f"writers.las.filename={tmp_path / 'o.laz'}"]
    res = runner.invoke(main, args + ["--set", "filters.outlier.multiplier=lots"])
    assert res.exit_code != 0
    assert res.output.strip().count("\n") == 0 and "multiplier" in res.output
    res = runner.invoke(main, args + ["-q"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "o.laz").exists()
    res = runner.invoke(main, args + ["-q"])
    assert res.exit_code != 0 and "--overwrite" in res.output


def test_smrf_returns_option_on_lidarhd(lidarhd):
    opt = _opts("filters.smrf")
    assert opt["returns"] == ("last", "only")
    out = smrf(lidarhd, opt).classification
    rn, nr = lidarhd.dims["return_number"], lidarhd.dims["number_of_returns"]
    used = (rn == nr)
    assert set(np.unique(out[used])) <= {1, 2} and (out[used] == 2).any()
    assert np.array_equal(out[~used], lidarhd.classification[~used])  # untouched


def test_override_by_tag_and_crop_pipeline(tmp_path):
    src = shared(*LONE_STAR)
    out = tmp_path / "roi.laz"
    info = run_pipeline(PIPELINES / "preprocess.json", [
        f"stage.input.filename={src}", f"writers.las.filename={out}",
        "filters.crop.bounds=([515390, 515395], [4918362, 4918366])"], engine="builtin")
    got = read_points(out)
    assert info["outputs"][0]["points"] == len(got) > 0
    assert np.all((got.xyz[:, 0] >= 515390) & (got.xyz[:, 0] <= 515395))
    assert not np.any(got.classification == 7)
    assert np.allclose(got.scale, 0.00025)  # forward "all" kept the input's scale
