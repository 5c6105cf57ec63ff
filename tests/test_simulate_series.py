"""Multi-epoch simulated scenes: files, dates, time profiles of the motions, dense truth."""

from __future__ import annotations

import csv
import json
from datetime import datetime

import numpy as np
import pytest
from conftest import TINY
from scipy.spatial import cKDTree

from dvf_geo.errors import InputError
from dvf_geo.io import read_points
from dvf_geo.products.laz import read_dvf
from dvf_geo.simulate import Preset, simulate

N = 5
SEED = 3
PRESET = Preset(**{**TINY, "points": 8000})


@pytest.fixture(scope="module")
def series(tmp_path_factory):
    out = tmp_path_factory.mktemp("series") / "scene"
    simulate(out, PRESET, seed=SEED, images=False, n_epochs=N)
    return out


def _info(folder) -> dict:
    return json.loads((folder / "scene.json").read_text())


def _dates(folder) -> list[datetime]:
    rows = list(csv.DictReader(open(folder / "epochs.csv")))
    return [datetime.fromisoformat(r["datetime"].replace("Z", "+00:00")) for r in rows]


def _days(folder) -> np.ndarray:
    dates = _dates(folder)
    return np.array([(t - dates[0]).total_seconds() / 86400 for t in dates])


def _truths(folder, n: int = N) -> tuple[np.ndarray, np.ndarray]:
    """(N, P, 3) cumulative truth (E0: zero) and the Region of E0's points."""
    ds, region = [], None
    for k in range(1, n):
        cloud, d, _ = read_dvf(folder / "truth" / f"E{k}.laz")
        ds.append(d)
        region = cloud.dims["Region"]
    return np.stack([np.zeros_like(ds[0]), *ds]), region


def test_files_and_epochs_csv(series):
    for k in range(N):
        assert (series / "epochs" / f"E{k}.laz").is_file()
    for k in range(1, N):
        assert (series / "truth" / f"E{k}.laz").is_file()
    assert not (series / "truth" / "E0.laz").exists() and not (series / "images").exists()
    rows = list(csv.DictReader(open(series / "epochs.csv")))
    assert list(rows[0]) == ["file", "datetime", "images", "cameras"]
    assert [r["file"] for r in rows] == [f"epochs/E{k}.laz" for k in range(N)]
    assert all(r["datetime"].endswith("Z") and r["images"] == r["cameras"] == "" for r in rows)
    gaps = np.diff(_days(series))
    assert (gaps >= 20 - 1e-6).all() and (gaps <= 45 + 1e-6).all() and np.ptp(gaps) > 0
    # the two-epoch copies: first and last epoch, the last truth
    last = f"E{N - 1}"
    for copy, orig in (("source.laz", "epochs/E0.laz"), ("target.laz", f"epochs/{last}.laz"),
                       ("truth.laz", f"truth/{last}.laz")):
        assert not (series / copy).is_symlink()
        assert (series / copy).read_bytes() == (series / orig).read_bytes()
    info = _info(series)
    assert info["n_epochs"] == N and [e["index"] for e in info["epochs"]] == list(range(N))
    assert [e["datetime"] for e in info["epochs"]] == [r["datetime"] for r in rows]
    assert len(info["points"]["epochs"]) == N
    profiles = info["time_profiles"]
    assert profiles["stable"]["until"] == rows[1]["datetime"]
    kinds = {s["profile"] for s in profiles["surfaces"].values()}
    assert kinds == {"accelerating", "steps", "fall"}
    cloud = read_points(series / "epochs" / "E2.laz")
    assert cloud.crs.to_epsg() == 2056 and cloud.rgb is not None


def test_truth_is_on_e0_points_and_stable_at_first(series):
    e0 = read_points(series / "epochs" / "E0.laz")
    for k in range(1, N):
        cloud, d, level = read_dvf(series / "truth" / f"E{k}.laz")
        np.testing.assert_array_equal(cloud.xyz, e0.xyz)
        none = np.isin(cloud.dims["Region"], (254, 255))
        assert np.isnan(d[none]).all() and (level[none] == 0).all()
        assert np.isfinite(d[~none]).all()
    d, region = _truths(series)
    ok = ~np.isin(region, (254, 255))
    assert (d[1][ok] == 0).all()                       # stable period: nothing moves to E1
    assert np.abs(d[-1][region == 0]).max() < 5e-3     # stable ground stays put


def test_slide_accelerates(series):
    d, region = _truths(series)
    days = _days(series)
    slide = np.isin(region, (1, 4, 5))
    mag = np.linalg.norm(d[:, slide], axis=2)                 # (N, points)
    moving = mag[-1] > 0.2
    assert moving.sum() > 100
    assert (np.diff(mag[:, moving], axis=0) >= -1e-9).all()   # grows monotonically
    rate = np.diff(mag[:, moving], axis=0) / np.diff(days)[:, None]
    assert (np.diff(rate[1:], axis=0) > 0).all()              # faster every interval
    # quadratic in time after the stable period, the full slide at the last epoch
    share = np.clip((days - days[1]) / (days[-1] - days[1]), 0, 1) ** 2
    np.testing.assert_allclose(mag[:, moving], share[:, None] * mag[-1, moving], atol=1e-9)


def _by_nearest(xyz, centres):
    return np.argmin(np.linalg.norm(xyz[:, None, :2] - np.asarray(centres)[None, :, :2], axis=2),
                     axis=1)


def test_boulders_fall_in_one_interval_and_block_moves_in_steps(series):
    d, region = _truths(series)
    info = _info(series)
    xyz = read_points(series / "epochs" / "E0.laz").xyz - np.asarray(info["origin"])
    sel = np.flatnonzero(region == 3)
    owner = _by_nearest(xyz[sel], [b["centre"] for b in info["scene"]["boulders"]])
    seen = 0
    for b in range(len(info["scene"]["boulders"])):
        idx = sel[owner == b]
        if not len(idx):
            continue
        step = np.linalg.norm(np.diff(d[:, idx], axis=0), axis=2).max(axis=1)   # (N - 1,)
        assert (step > 0.1).sum() == 1 and (step[step <= 0.1] == 0).all()
        assert step[0] == 0                                 # not in the stable period
        seen += 1
    assert seen >= 2
    block = region == 2
    step = np.linalg.norm(np.diff(d[:, block], axis=0), axis=2).max(axis=1)
    assert step[0] == 0 and (step[1:] > 0.05).sum() >= 2 and (step[1:] == 0).sum() >= 1
    np.testing.assert_allclose(d[-1][block], read_dvf(series / "truth.laz")[1][block])


def test_stations_per_epoch(series):
    rows = list(csv.DictReader(open(series / "stations.csv")))
    assert {"name", "x", "y", "z", "dx", "dy", "dz", "datetime"} <= set(rows[0])
    dates = [r["datetime"] for r in csv.DictReader(open(series / "epochs.csv"))]
    names = {r["name"] for r in rows}
    assert len(rows) == (N - 1) * len(names) and len(names) >= 8
    d, _ = _truths(series)
    xyz = read_points(series / "epochs" / "E0.laz").xyz
    for name in names:
        mine = [r for r in rows if r["name"] == name]
        assert [r["datetime"] for r in mine] == dates[1:]
        assert len({(r["x"], r["y"], r["z"]) for r in mine}) == 1
        j = np.argmin(np.linalg.norm(xyz - np.array([float(mine[0][k]) for k in "xyz"]), axis=1))
        for k, r in enumerate(mine, 1):
            meas = np.array([float(r[c]) for c in ("dx", "dy", "dz")])
            assert np.linalg.norm(d[k][j] - meas) < 0.06   # cumulative truth + noise


def _to_plane(ref: np.ndarray, q: np.ndarray, k: int = 8) -> np.ndarray:
    """Distance of each point of ``q`` to the plane through its ``k`` nearest ``ref`` points."""
    nb = ref[cKDTree(ref).query(q, k)[1]]
    c = nb.mean(axis=1)
    normal = np.linalg.svd(nb - c[:, None], full_matrices=False)[2][:, -1]
    return np.abs(np.einsum("ij,ij->i", q - c, normal))


def test_epochs_lie_on_the_moved_surfaces(series):
    """E{k}'s points lie on E0's points moved by the truth to E{k}: 3D nearest neighbours at
    every epoch; at the last, on the parts that moved far, also point-to-plane distances,
    which the unmoved points do not match."""
    res = _info(series)["mean_resolution_m"]
    e0 = read_points(series / "epochs" / "E0.laz").xyz
    d, region = _truths(series)
    ok = np.isfinite(d[-1]).all(axis=1)
    for k in range(1, N):
        moved = e0[ok] + d[k][ok]
        ek = read_points(series / "epochs" / f"E{k}.laz").xyz
        assert np.median(cKDTree(moved).query(ek)[0]) < 0.75 * res
    for codes, ratio in (((1, 4, 5), 0.75), ((2, 3), 0.3)):
        far = np.isin(region, codes) & (np.linalg.norm(d[-1], axis=1) > 0.5)
        near = cKDTree(e0[far] + d[-1][far]).query(ek, distance_upper_bound=0.5 * res)[0]
        mine = ek[np.isfinite(near)]
        assert len(mine) > 50
        dist = np.median(_to_plane(moved, mine))
        assert dist < 0.25 * res and dist < ratio * np.median(_to_plane(e0, mine))


def test_two_epochs_unchanged(tmp_path):
    small = Preset(**{**TINY, "points": 4000})
    simulate(tmp_path / "a", small, seed=9, images=False)
    simulate(tmp_path / "b", small, seed=9, images=False, n_epochs=2)
    for name in ("source.laz", "target.laz", "truth.laz", "stations.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert not (tmp_path / "b" / "epochs.csv").exists() and not (tmp_path / "b" / "epochs").exists()
    assert "n_epochs" not in _info(tmp_path / "b")
    assert "datetime" not in open(tmp_path / "b" / "stations.csv").readline()


@pytest.mark.parametrize("n", [1, 0, 2.5])
def test_too_few_epochs_refused(tmp_path, n):
    with pytest.raises(InputError, match="n_epochs"):
        simulate(tmp_path / "x", PRESET, n_epochs=n)
    assert not (tmp_path / "x").exists()


def test_cli_n_epochs(tmp_path):
    from click.testing import CliRunner

    from dvf_geo.cli import main

    result = CliRunner().invoke(main, ["simulate", str(tmp_path / "x"), "--n-epochs", "1"])
    assert result.exit_code != 0 and "n_epochs" in result.output
    assert len(result.output.strip().splitlines()) == 1 and not (tmp_path / "x").exists()


def test_three_epochs_with_images(tmp_path):
    from dvf_geo.camera import read_colmap_model

    out = tmp_path / "s3"
    info = simulate(out, Preset(**{**TINY, "points": 4000, "image_size": (96, 72)}), seed=4,
                    n_epochs=3)
    rows = list(csv.DictReader(open(out / "epochs.csv")))
    for k, r in enumerate(rows):
        assert (r["images"], r["cameras"]) == (f"images/E{k}", f"cameras/E{k}")
        model = read_colmap_model(out / r["cameras"], out / r["images"])
        assert len(model.images) == info["images_per_epoch"] >= 2
    assert not (out / "images" / "source").exists()
    # three epochs: no stable period, the slide already moves by E1
    d, region = _truths(out, 3)
    assert np.linalg.norm(d[1][region == 1], axis=1).max() > 0.01
    assert info["time_profiles"]["stable"]["until"] is None


def test_random_family_series(tmp_path):
    out = tmp_path / "r"
    info = simulate(out, "random", seed=107, images=False, n_epochs=3)
    d, region = _truths(out, 3)
    ok = ~np.isin(region, (254, 255))
    assert np.isfinite(d[1:, ok]).all() and np.isnan(d[1:, ~ok]).all()
    surfaces = info["time_profiles"]["surfaces"]
    # members of a boulder group move together; still boulders ride on the slide
    for name, s in surfaces.items():
        if "." in name:
            assert s["fractions"] == surfaces[name.split(".")[0] + ".0"]["fractions"]
    still = [g for g in info["scene"]["boulders"] if g["still"]]
    assert still and all(surfaces[f"boulder-{info['scene']['boulders'].index(g)}.0"]["profile"]
                         == "accelerating" for g in still)
    assert (out / "truth.laz").read_bytes() == (out / "truth" / "E2.laz").read_bytes()
