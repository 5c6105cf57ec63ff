"""End to end: ``dvfgeo series`` on a tiny simulated 4-epoch series; resume; bad input."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import TINY

from dvf_geo.cli import main
from dvf_geo.dimensions import within_95
from dvf_geo.engine import beside
from dvf_geo.errors import InputError, OutputExistsError
from dvf_geo.io import read_points, write_points
from dvf_geo.products.compare import compare
from dvf_geo.products.compare_series import epoch_field
from dvf_geo.products.laz import read_dvf
from dvf_geo.simulate import Preset, simulate
from dvf_geo.workflow.run import run
from dvf_geo.workflow.series import PREPARED, series
from dvf_geo.workflow.series_inputs import read_manifest, series_from_args
from dvf_geo.workflow.tasks import Frame

N_EPOCHS = 4


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("series") / "scene"
    simulate(out, Preset(**TINY), seed=7, images=False, n_epochs=N_EPOCHS)
    return out


@pytest.fixture(scope="module")
def done(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("series_run") / "s"
    info = series(read_manifest(scene / "epochs.csv"), out, log=lambda m: None)
    return out, info


def _cumulative(cloud, i):
    d, _, cov = epoch_field(cloud, i)
    return d, cov


def test_products_and_their_dimensions(done, scene):
    out, info = done
    for name in ("series.laz", "series.gpkg", "series.json", "report.html"):
        assert (out / name).is_file()
    assert [p["name"] for p in info["pairs"]] == ["E0-E1", "E0-E2", "E1-E2", "E0-E3", "E2-E3"]
    assert all((out / p["folder"] / "run.json").is_file() for p in info["pairs"])
    assert info["time_unit"] == "year" and info["dated"]
    cloud = read_points(out / "series.laz")
    ref = read_points(scene / "epochs" / "E0.laz")
    assert len(cloud) == len(ref) and np.array_equal(cloud.xyz, ref.xyz)
    for i in range(1, N_EPOCHS):
        for k in ("DisplacementX", "DisplacementY", "DisplacementZ", "LoD95", "Significant"):
            assert f"E{i}{k}" in cloud.dims
    for k in ("VelocityX", "VelocityY", "VelocityZ", "VelocityLoD95", "AccelerationX",
              "DVFClosure"):
        assert k in cloud.dims
    assert np.isfinite(cloud.dims["AccelerationX"]).any()        # 3 later epochs
    c = info["counts"]["closure"]
    assert c["tested"] > 0.5 * len(cloud) and c["passed_share"] > 0.85
    assert 0.0 <= info["shared_share"] <= 0.9
    # the closures widen the pairs' covariances, never narrow them
    assert info["variance_factor"] == max(1.0, info["closure_variance_factor"])


def test_cumulative_field_is_as_accurate_as_the_direct_pair(done, scene):
    out, _ = done
    cloud = read_points(out / "series.laz")
    res = json.loads((out / "pairs/E0-E3/run.json").read_text())["mean_resolution_m"]
    _, truth, _ = read_dvf(scene / "truth" / f"E{N_EPOCHS - 1}.laz")
    _, direct, _ = read_dvf(out / "pairs/E0-E3/displacements.laz")
    d, cov = _cumulative(cloud, N_EPOCHS - 1)
    has = np.isfinite(truth).all(1)
    accurate = (np.linalg.norm(d - truth, axis=1) <= res)[has].mean()
    direct_accurate = (np.linalg.norm(direct - truth, axis=1) <= res)[has].mean()
    assert accurate >= direct_accurate - 0.01
    ok = has & np.isfinite(d).all(1)
    assert ok.mean() >= (has & np.isfinite(direct).all(1)).mean() - 1e-9
    assert within_95(d[ok] - truth[ok], cov[ok]).mean() > 0.8
    # never fewer normal distances (M3C2's kind of answer) than the direct pair
    dc = read_points(out / "pairs/E0-E3/displacements.laz")
    nd = cloud.dims[f"E{N_EPOCHS - 1}NormalDistance"]
    assert np.isfinite(nd).sum() >= np.isfinite(dc.dims["DVFNormalDistance"]).sum()
    # nothing moves in the first interval: E1 is not significant where the truth is ~0
    _, truth1, _ = read_dvf(scene / "truth" / "E1.laz")
    still = np.isfinite(truth1).all(1) & (np.linalg.norm(truth1, axis=1) < 1e-9)
    assert still.mean() > 0.9 and cloud.dims["E1Significant"][still].mean() < 0.2


def test_resume_recomputes_nothing_finished(done, scene, tmp_path):
    out, info = done
    copy = tmp_path / "s"
    shutil.copytree(out, copy)
    for name in ("series.json", "series.laz"):
        (copy / name).unlink()
    (copy / "pairs/E2-E3/run.json").unlink()            # killed during the last pair
    again = series(read_manifest(scene / "epochs.csv"), copy, log=lambda m: None)
    status = {p["name"]: p["status"] for p in again["pairs"]}
    assert status.pop("E2-E3") == "computed" and set(status.values()) == {"reused"}
    with pytest.raises(OutputExistsError):
        series(read_manifest(scene / "epochs.csv"), copy, log=lambda m: None)
    # an epoch fewer: the folder's pairs are all reused, the products replaced
    short = series_from_args([str(scene / f"epochs/E{k}.laz") for k in range(3)], None)
    info3 = series(short, copy, overwrite=True, log=lambda m: None)
    assert info3["pairs_computed"] == 0 and info3["time_unit"] == "epoch step"


def test_each_epoch_is_prepared_once_as_it_would_be_alone(done, scene, tmp_path):
    out, info = done
    recs = {p["name"]: json.loads((out / p["folder"] / "run.json").read_text())
            for p in info["pairs"]}
    prepared = [t["prepared_epochs"] for r in recs.values() for t in r["tiles"]]
    assert sum(p["misses"] for p in prepared) == N_EPOCHS
    assert sum(p["hits"] for p in prepared) == 2 * len(recs) - N_EPOCHS
    # kept: what the next epoch's pairs start from (the reference and the last epoch)
    kept = {f.name for f in (out / PREPARED).glob("*.npz")}
    assert kept == set(recs["E0-E3"]["tiles"][0]["prepared_epochs"]["used"])
    assert len(kept) == 2
    # the pair on the same frame without the store: the same field
    f = recs["E2-E3"]["frame"]
    run(scene / "epochs/E2.laz", scene / "epochs/E3.laz", tmp_path / "p",
        frame=Frame(tuple(f["origin"]), f["voxel"]), gpkg=False, log=lambda m: None)
    a = read_points(out / "pairs/E2-E3/displacements.laz")
    b = read_points(tmp_path / "p/displacements.laz")
    assert set(a.dims) == set(b.dims)
    for k in a.dims:
        np.testing.assert_array_equal(a.dims[k], b.dims[k], err_msg=k)


def test_pairs_are_read_back_through_a_cache_that_follows_the_file(done, tmp_path):
    from dvf_geo.workflow.series import PAIR_CACHE, read_pair

    out, _ = done
    folder = tmp_path / "E0-E3"
    shutil.copytree(out / "pairs/E0-E3", folder)
    (folder / PAIR_CACHE).unlink(missing_ok=True)
    first = read_pair(folder)                        # from the file, and cached
    assert (folder / PAIR_CACHE).is_file()
    again = read_pair(folder)                        # from the cache: the same arrays
    for a, b in zip(dataclasses.astuple(first), dataclasses.astuple(again)):
        np.testing.assert_array_equal(a, b)
    (folder / PAIR_CACHE).write_bytes(b"damaged")    # read past and replaced
    np.testing.assert_array_equal(read_pair(folder).d, first.d)
    # a pair computed again: the cache of the old file is not used
    cloud = read_points(folder / "displacements.laz")
    cloud.dims["DisplacementX"] = cloud.dims["DisplacementX"] + 1.0
    write_points(folder / "displacements.laz", cloud)
    moved = read_pair(folder).vector[:, 0]
    ok = np.isfinite(first.vector[:, 0])
    np.testing.assert_allclose(moved[ok], first.vector[ok, 0] + 1.0, atol=1e-3)


def test_pairs_on_dask_give_the_same_field(done, scene, tmp_path):
    out, _ = done
    copy = tmp_path / "s"
    shutil.copytree(out, copy)
    for name in ("E0-E3", "E2-E3"):
        shutil.rmtree(copy / "pairs" / name)
    info = series(read_manifest(scene / "epochs.csv"), copy, overwrite=True, workers=2,
                  log=lambda m: None)
    assert info["execution"]["executor"] == "dask" and info["pairs_computed"] == 2
    for name in ("E0-E3", "E2-E3"):
        _, a, _ = read_dvf(out / "pairs" / name / "displacements.laz")
        _, b, _ = read_dvf(copy / "pairs" / name / "displacements.laz")
        assert np.array_equal(np.isnan(a), np.isnan(b)) and np.allclose(a, b, equal_nan=True)
    assert np.array_equal(read_points(out / "series.laz").dims["E3DisplacementX"],
                          read_points(copy / "series.laz").dims["E3DisplacementX"],
                          equal_nan=True)


def test_two_pairs_at_once_give_what_one_after_another_gives(done, scene, tmp_path):
    """An appended epoch's two pairs run at once (the second in the helper process, each
    in one process) where a helper can run; one after another without it: the same
    pairs, the same series."""
    out, info = done
    assert info["execution"]["pairs_in_parallel"] == (2 if beside.helper() else 1)
    copy = tmp_path / "s"
    shutil.copytree(out, copy)
    for name in ("E0-E3", "E2-E3"):
        shutil.rmtree(copy / "pairs" / name)
    with beside.allowed(False):
        again = series(read_manifest(scene / "epochs.csv"), copy, overwrite=True,
                       log=lambda m: None)
    assert again["pairs_computed"] == 2 and again["execution"]["pairs_in_parallel"] == 1
    for name in ("pairs/E0-E3/displacements.laz", "pairs/E2-E3/displacements.laz",
                 "series.laz"):
        a, b = read_points(out / name), read_points(copy / name)
        assert set(a.dims) == set(b.dims)
        for k in a.dims:
            np.testing.assert_array_equal(a.dims[k], b.dims[k], err_msg=f"{name} {k}")
    assert not list((copy / PREPARED).glob(".*lock"))


def test_the_report_drawn_beside_is_the_one_drawn_here(done, scene, tmp_path):
    """The helper process draws the report while the LAZ is written; without it (an
    embedding application, or disabled) this process draws the same page."""
    out, info = done
    tight = str(int(1.5 * info["memory_estimate_bytes"]))   # no room for the helper's copy
    pages = []
    for on, memory in ((True, "auto"), (False, "auto"), (True, tight)):
        copy = tmp_path / f"helper-{on}-{memory}"
        shutil.copytree(out, copy)
        with beside.allowed(on):
            info = series(read_manifest(scene / "epochs.csv"), copy, overwrite=True,
                          log=lambda m: None, memory=memory)
        assert info["pairs_computed"] == 0 and info["gpkg"]["trajectories"] > 0
        if memory == tight:
            assert beside.helper_pid() is None          # drawn here
        page = (copy / "report.html").read_text()
        pages.append(re.sub(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", "", page))
    assert pages[0] == pages[1] == pages[2] and pages[0].count("<img") >= 2


def test_dated_stations_are_compared_per_epoch(done, scene, tmp_path):
    out, _ = done
    copy = tmp_path / "s"
    shutil.copytree(out, copy)
    with pytest.raises(InputError, match="datetime column"):
        series(read_manifest(scene / "epochs.csv"), copy, overwrite=True,
               stations=_undated(scene, tmp_path))
    info = series(read_manifest(scene / "epochs.csv"), copy, overwrite=True,
                  stations=scene / "stations.csv", log=lambda m: None)
    assert info["pairs_computed"] == 0 and (copy / "compare" / "compare.json").is_file()
    assert "Stations" in (copy / "report.html").read_text()
    report = compare(out / "series.laz", scene / "stations.csv", tmp_path / "c",
                     log=lambda m: None)
    rows = report["rows"]
    assert {r["epoch"] for r in rows} == set(range(1, N_EPOCHS))
    assert (tmp_path / "c" / "stations.png").is_file() and set(report["by_epoch"]) == {
        f"E{k}" for k in range(1, N_EPOCHS)}
    assert sum(r["status"] == "ok" for r in rows) > 0.5 * len(rows)


def _undated(scene, tmp_path):
    lines = (scene / "stations.csv").read_text().splitlines()
    head = lines[0].split(",")
    k = head.index("datetime")
    keep = [",".join(v for j, v in enumerate(r.split(",")) if j != k) for r in lines[:2]]
    (tmp_path / "undated.csv").write_text("\n".join(keep) + "\n")
    return tmp_path / "undated.csv"


def test_cli_series_and_bad_input(scene, tmp_path):
    runner = CliRunner()
    files = [str(scene / f"epochs/E{k}.laz") for k in range(3)]
    r = runner.invoke(main, ["series", *files, "--out", str(tmp_path / "x"),
                             "--dates", "2026-01-01,2026-01-01,2026-02-01"])
    assert r.exit_code == 1 and "duplicate date-time" in r.output and "\n" == r.output[-1]
    r = runner.invoke(main, ["series", *files, "--out", str(tmp_path / "x"),
                             "--dates", "2026-03-01,2026-01-01,2026-02-01"])
    assert r.exit_code == 1 and "not in date order" in r.output
    r = runner.invoke(main, ["series", files[0], str(tmp_path / "none.laz"), "--out",
                             str(tmp_path / "x")])
    assert r.exit_code == 1 and "none.laz" in r.output
    r = runner.invoke(main, ["series", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2
    r = runner.invoke(main, ["series", *files, "--out", str(tmp_path / "x"), "--memory",
                             "300MB"])
    assert r.exit_code == 1 and "needs about" in r.output and "--memory" in r.output
    assert not (tmp_path / "x").exists()
    manifest = tmp_path / "m.csv"
    manifest.write_text(f"file,datetime\n{files[0]},2026-01-01\n{tmp_path}/gone.laz,2026-02-01\n")
    with pytest.raises(InputError, match="gone.laz"):
        read_manifest(manifest)
    manifest.write_text(f"file,datetime\n{files[0]},2026-01-01\n{files[1]},yesterday\n")
    with pytest.raises(InputError, match="row 3.*ISO 8601"):
        read_manifest(manifest)
    manifest.write_text(f"file,when\n{files[0]},2026-01-01\n")
    with pytest.raises(InputError, match="lacks datetime"):
        read_manifest(manifest)
    other = read_points(files[1])
    from pyproj import CRS

    other.crs = CRS.from_epsg(32632)
    write_points(tmp_path / "utm.laz", other)
    with pytest.raises(InputError, match="different CRS"):
        series_from_args([files[0], str(tmp_path / "utm.laz")], None)
    manifest.write_text(f"file,datetime,images,cameras\n{files[0]},2026-01-01,{tmp_path},\n"
                        f"{files[1]},2026-02-01,,\n")
    with pytest.raises(InputError, match="both images and cameras"):
        read_manifest(manifest)


def test_an_epoch_without_images_runs_its_pairs_in_3d(tmp_path):
    from dvf_geo.config import RunConfig
    from dvf_geo.workflow.series import _pair_config
    from dvf_geo.workflow.series_inputs import Epoch

    with_images = Epoch(tmp_path / "a.laz", None, tmp_path, tmp_path)
    without = Epoch(tmp_path / "b.laz", None)
    logged = []
    cfg, images = _pair_config(with_images, without, RunConfig(mode="fusion"), logged.append)
    assert cfg.mode == "3d" and not images and "b.laz" in logged[0]
    cfg, images = _pair_config(with_images, with_images, RunConfig(), logged.append)
    assert images and cfg.mode is None and len(logged) == 1


def test_a_reused_pair_still_says_that_it_runs_in_3d(tmp_path):
    """A finished pair that is read back logs what its configuration says (an epoch
    without images), as a computed one does; one not finished logs nothing."""
    from dvf_geo.config import RunConfig
    from dvf_geo.workflow.series import _pair_config, _pair_key, reused_pair
    from dvf_geo.workflow.series_inputs import Epoch

    for name in ("a.laz", "b.laz"):
        (tmp_path / name).write_bytes(b"points")
    epochs = (Epoch(tmp_path / "a.laz", None, tmp_path, tmp_path), Epoch(tmp_path / "b.laz", None))
    cfg, frame = RunConfig(mode="fusion"), Frame((0.0, 0.0, 0.0), 0.1)
    out = tmp_path / "s"
    folder = out / "pairs" / "E0-E1"
    folder.mkdir(parents=True)
    key = _pair_key(*epochs, _pair_config(*epochs, cfg, lambda m: None)[0], frame)
    (folder / "pair.json").write_text(json.dumps({"key": key}))
    logged = []
    assert reused_pair(epochs, 0, 1, out, cfg, frame, logged.append) is None
    assert logged == []                                     # not finished: run_pair says it
    (folder / "run.json").write_text(json.dumps(
        {"timings_s": {"total": 1.0}, "mean_resolution_m": 0.05, "mode": "3d"}))
    rec = reused_pair(epochs, 0, 1, out, cfg, frame, logged.append)
    assert rec["status"] == "reused" and rec["mode"] == "3d"
    assert len(logged) == 1 and "b.laz" in logged[0] and "3d" in logged[0]
