"""``dvfgeo compare``: station deviations, radius statistics, batch mode and bad input."""

from __future__ import annotations

import csv
import json

import numpy as np
import pyogrio
import pytest
import shapely
from click.testing import CliRunner
from pyproj import CRS, Transformer

from dvf_geo.cli import main
from dvf_geo.errors import InputError, OutputExistsError
from dvf_geo.io import PointCloud
from dvf_geo.products.compare import (
    PRODUCTS,
    compare,
    format_table,
    parse_columns,
    parse_station_radius,
    read_stations,
)
from dvf_geo.products.laz import write_dvf

LV95 = np.array([2_600_000.0, 1_200_000.0, 500.0])
HEADER = "name,x,y,z,dx,dy,dz"


def _field(path, offsets, d, level=None, crs=2056):
    """Write a displacement file of points at LV95 + offsets."""
    offsets = np.asarray(offsets, dtype=np.float64)
    level = np.ones(len(offsets), np.uint8) if level is None else np.asarray(level, np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_dvf(path, PointCloud(LV95 + offsets, crs=None if crs is None else CRS(crs)),
              np.broadcast_to(np.asarray(d, np.float64), offsets.shape), level)
    return path


def _stations(path, rows, header=HEADER):
    path.write_text(header + "\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))
    return path


def _grid(step=1.0, n=21):
    """A flat n x n grid of points, step metres apart, centred on LV95."""
    g = (np.arange(n) - n // 2) * step
    x, y = np.meshgrid(g, g)
    return np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])


def _row(table, name, run=None):
    return next(r for r in table["rows"] if r["name"] == name and run in (None, r["run"]))


def test_truth_field_matches_the_simulated_stations(tiny_scene, tmp_path):
    report = compare(tiny_scene / "truth.laz", tiny_scene / "stations.csv", tmp_path / "c")
    rows = report["rows"]
    assert len(rows) >= 8 and all(r["status"] == "ok" for r in rows)
    for r in rows:               # measured vectors are truth + N(0, sigma): within 4 sigma
        assert r["nn_distance"] < 0.05
        assert r["nn_dev_x"] < 4 * r["sigma_h"] and r["nn_dev_y"] < 4 * r["sigma_h"]
        assert r["nn_dev_z"] < 4 * r["sigma_v"]
        assert r["nn_dev_s"] <= r["nn_dev_vec"] + 1e-12        # triangle inequality
        assert r["n_radius"] > 0 and r["radius"] == 15.0
    assert report["summary"]["nn"]["dev_vec"]["median"] < 0.02
    # outputs: CSV with the extra columns kept, GeoPackage in the cloud's CRS, JSON
    with open(tmp_path / "c" / "stations.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [t["name"] for t in table] == [r["name"] for r in rows]
    assert {"region", "sigma_h", "sigma_v", "run", "status", "mad_ds"} <= set(table[0])
    assert {t["run"] for t in table} == {tiny_scene.name}
    meta = pyogrio.read_info(tmp_path / "c" / "stations.gpkg", layer="stations")
    assert meta["geometry_type"] == "Point Z" and meta["crs"] == "EPSG:2056"
    gdf = pyogrio.read_dataframe(tmp_path / "c" / "stations.gpkg", layer="stations")
    xyz = shapely.get_coordinates(gdf.geometry, include_z=True)
    np.testing.assert_array_equal(xyz, [[r["x"], r["y"], r["z"]] for r in rows])
    assert list(gdf["region"])[:1] == [rows[0]["region"]]
    saved = json.loads((tmp_path / "c" / "compare.json").read_text())
    assert saved["summary"]["stations"] == len(rows) and "definitions" in saved
    text = format_table(report)
    assert rows[0]["name"] in text and "median" in text and "max" in text


def test_constant_field_gives_exactly_zero_deviation(tmp_path):
    d = [0.125, -0.25, 0.5]           # dyadic: means of equal values are exact
    dvf = _field(tmp_path / "r" / "displacements.laz", _grid(), d)
    st = _stations(tmp_path / "s.csv", [("A", *(LV95 + [0.3, -0.2, 0.1]), *d),
                                        ("B", *(LV95 + [5.0, 5.0, 0.0]), *d)])
    report = compare(dvf, st, tmp_path / "c", radius=3.0)
    for r in report["rows"]:
        assert r["status"] == "ok" and r["n_radius"] > 10
        for p in ("nn", "mean"):
            assert [r[f"{p}_dev_{k}"] for k in ("x", "y", "z", "s", "vec")] == [0.0] * 5
        assert [r[f"mad_d{k}"] for k in "xyzs"] == [0.0] * 4
    # the nearest grid point of A is the centre (0, 0, 0)
    assert _row(report, "A")["nn_distance"] == pytest.approx(np.sqrt(0.14), abs=1e-6)


def test_radius_mean_and_mad_on_a_hand_made_cloud(tmp_path):
    offsets = [[0.5, 0, 0], [1, 0, 0], [0, 2, 0], [-3, 0, 0], [0, 0, 4], [6, 0, 0],
               [0, 100, 0], [0, 101, 0]]
    d = np.array([[9, 9, 9], [1, 0, 0], [0, 2, 0], [0, 0, 3], [1, 1, 1], [50, 50, 50],
                  [0, 0, 0], [0, 0, 0]], dtype=np.float64)
    level = [0, 1, 1, 2, 3, 1, 0, 0]   # the nearest point to O has no estimate
    dvf = _field(tmp_path / "f" / "displacements.laz", offsets, d, level)
    st = _stations(tmp_path / "s.csv", [("O", *LV95, 0.5, 0.5, 0.5),
                                        ("FAR", *(LV95 + [500, 0, 0]), 0, 0, 0),
                                        ("BARE", *(LV95 + [0, 100.4, 0]), 0, 0, 0),
                                        ("SMALL", *(LV95 + [1.2, 0, 0]), 1, 0, 0)])
    report = compare(dvf, st, tmp_path / "c", radius=5.0,
                     station_radius={"SMALL": 0.5})
    o = _row(report, "O")
    assert o["status"] == "no_estimate_nearest" and o["nn_distance"] == pytest.approx(0.5)
    assert o["nn_dx"] is None and o["nn_dev_s"] is None
    v = d[1:5]
    mags = np.linalg.norm(v, axis=1)                       # 1, 2, 3, sqrt(3)
    assert o["n_radius"] == 4 and o["radius"] == 5.0
    np.testing.assert_allclose([o["mean_dx"], o["mean_dy"], o["mean_dz"]], v.mean(axis=0),
                               atol=1e-6)
    assert o["mean_ds"] == pytest.approx(mags.mean(), abs=1e-6)   # mean of the magnitudes
    mad = np.mean(np.abs(v - v.mean(axis=0)), axis=0)            # mean absolute deviation
    np.testing.assert_allclose([o["mad_dx"], o["mad_dy"], o["mad_dz"]], mad, atol=1e-6)
    assert o["mad_ds"] == pytest.approx(np.mean(np.abs(mags - mags.mean())), abs=1e-6)
    assert o["mean_dev_x"] == pytest.approx(abs(0.5 - 0.5), abs=1e-6)
    assert o["mean_dev_s"] == pytest.approx(abs(mags.mean() - np.sqrt(0.75)), abs=1e-6)
    assert o["mean_dev_vec"] == pytest.approx(
        np.linalg.norm(v.mean(axis=0) - 0.5), abs=1e-6)
    far, bare, small = (_row(report, n) for n in ("FAR", "BARE", "SMALL"))
    assert far["status"] == "outside_cloud" and far["nn_distance"] is None
    assert far["n_radius"] == 0 and far["mean_dev_s"] is None
    assert bare["status"] == "no_estimate" and bare["n_radius"] == 0
    assert bare["nn_distance"] == pytest.approx(0.4)
    # the per-station radius: only the point 0.2 m away, the one at 0.7 m is outside
    assert small["radius"] == 0.5 and small["n_radius"] == 1 and small["status"] == "ok"
    assert small["nn_dev_vec"] == 0.0 and small["mad_ds"] == 0.0
    assert report["summary"]["status"] == {"ok": 1, "no_estimate_nearest": 1,
                                           "no_estimate": 1, "outside_cloud": 1}


def test_batch_mode_one_table_with_a_run_column(tmp_path):
    st = _stations(tmp_path / "s.csv", [("A", *LV95, 0.125, 0, 0), ("B", *(LV95 + 2), 0, 0, 0)])
    a = _field(tmp_path / "2020-2021" / "displacements.laz", _grid(), [0.125, 0, 0])
    b = _field(tmp_path / "2021-2022" / "displacements.laz", _grid(), [0.25, 0, 0])
    report = compare([a, b], st, tmp_path / "c")
    assert [(r["run"], r["name"]) for r in report["rows"]] == [
        ("2020-2021", "A"), ("2020-2021", "B"), ("2021-2022", "A"), ("2021-2022", "B")]
    assert _row(report, "A", "2021-2022")["nn_dev_x"] == pytest.approx(0.125)
    assert _row(report, "A", "2020-2021")["nn_dev_x"] == 0.0
    assert set(report["by_run"]) == {"2020-2021", "2021-2022"}
    assert report["by_run"]["2020-2021"]["nn"]["dev_x"]["max"] == pytest.approx(0.125)
    assert format_table(report).splitlines()[-4].startswith("2021-2022")
    gdf = pyogrio.read_dataframe(tmp_path / "c" / "stations.gpkg")
    assert list(gdf["run"]) == ["2020-2021", "2020-2021", "2021-2022", "2021-2022"]
    with pytest.raises(InputError, match="more than once"):
        compare([a, a], st, tmp_path / "c2")


def test_column_mapping_and_other_delimiters(tmp_path):
    dvf = _field(tmp_path / "r" / "displacements.laz", _grid(), [0.125, 0, 0])
    st = tmp_path / "s.csv"
    st.write_text("\ufeffID;E;N;H;DE;DN;DH;note\nP1;%.4f;%.4f;%.4f;0.125;0;0;on rock\n"
                  % tuple(LV95))
    with pytest.raises(InputError, match=r"missing column\(s\) name, x, y, z, dx, dy, dz"):
        read_stations(st)
    cols = parse_columns(["name=ID,x=E,y=N", "z=H,dx=DE,dy=DN,dz=DH"])
    report = compare(dvf, st, tmp_path / "c", columns=cols)
    assert report["rows"][0]["name"] == "P1" and report["rows"][0]["note"] == "on rock"
    assert report["rows"][0]["nn_dev_vec"] == 0.0
    with pytest.raises(InputError, match="unknown field"):
        parse_columns(["station=ID"])
    with pytest.raises(InputError, match="KEY=VALUE"):
        parse_columns(["name"])


def test_stations_saved_by_a_german_spreadsheet(tmp_path):
    dvf = _field(tmp_path / "r" / "displacements.laz", _grid(), [0.125, 0, 0])
    st = tmp_path / "s.csv"
    row = ";".join(f"{v:.4f}".replace(".", ",") for v in LV95)
    st.write_bytes(("name;x;y;z;dx;dy;dz;Bemerkung\r\n\r\n\"P1\";" + row
                    + ";0,125;0;0;Böschung\r\n").encode("cp1252"))
    r = compare(dvf, st, tmp_path / "c")["rows"][0]
    assert r["nn_dev_vec"] == 0.0 and r["Bemerkung"] == "Böschung"


def test_stations_in_another_crs_are_reprojected(tmp_path):
    d = [0.25, -0.5, 0.125]
    dvf = _field(tmp_path / "r" / "displacements.laz", _grid(2.0, 11), d)
    p, q = LV95 + [2.0, 4.0, 0.0], LV95 + [2.0, 4.0, 0.0] + d
    lv03 = Transformer.from_crs(2056, 21781, always_xy=True)
    p3, q3 = (np.array(lv03.transform(*v)) for v in (p, q))
    st = _stations(tmp_path / "s.csv", [("P", *np.round(p3, 6), *np.round(q3 - p3, 6))])
    report = compare(dvf, st, tmp_path / "c", stations_crs="EPSG:21781")
    r = report["rows"][0]
    assert r["nn_distance"] < 1e-3 and r["nn_dev_vec"] < 1e-3
    assert r["x"] == pytest.approx(p[0], abs=1e-3)
    # geographic stations: vectors are local east/north/up metres
    ll = Transformer.from_crs(2056, 4326, always_xy=True)
    lon, lat, h = ll.transform(*p)
    st = _stations(tmp_path / "g.csv", [("G", f"{lon:.10f}", f"{lat:.10f}", h, *d)])
    r = compare(dvf, st, tmp_path / "g", stations_crs="EPSG:4326")["rows"][0]
    assert r["nn_distance"] < 5e-3      # the datum shift's round trip is not exact to 1 mm
    assert r["nn_dev_vec"] < 0.01 * np.linalg.norm(d)     # grid vs true north: < 0.5 degree
    with pytest.raises(InputError, match="--stations-crs: invalid CRS"):
        compare(dvf, st, tmp_path / "x", stations_crs="EPSG:99999999")
    bare = _field(tmp_path / "nocrs" / "displacements.laz", _grid(), d, crs=None)
    with pytest.raises(InputError, match="has no CRS"):
        compare(bare, st, tmp_path / "x", stations_crs="EPSG:4326")
    assert not (tmp_path / "x").exists()


# ---------------------------------------------------------------- bad input

BAD = {
    "missing": ("name,x,y,z,dx\nA,1,2,3,4\n", r"missing column\(s\) dy, dz"),
    "text": (HEADER + "\nA,1,2,3,0,0,0\nB,1,2,abc,0,0,0\n",
             r"row 3 \(station 'B'\), column z: 'abc' is not a finite number"),
    "nan": (HEADER + "\nA,1,2,3,0,nan,0\n", r"row 2 \(station 'A'\), column dy"),
    "empty": ("", "empty stations file"),
    "blank": ("\n  \n", "empty stations file"),
    "header_only": (HEADER + "\n", r"no stations \(only a header\)"),
    "duplicate": (HEADER + "\nA,1,2,3,0,0,0\nB,1,2,3,0,0,0\nA,4,5,6,0,0,0\n",
                  r"duplicate station name\(s\): A \(rows 2, 4\)"),
    "ragged": (HEADER + "\nA,1,2,3,0,0\n", "row 2: 6 values, the header has 7"),
    "noname": (HEADER + "\n,1,2,3,0,0,0\n", "row 2: empty station name"),
    "sigma_negative": (HEADER + ",sx,sy,sz\nA,1,2,3,0,0,0,0.01,-0.01,0.01\n",
                       r"row 2 \(station 'A'\), column sy: '-0.01' is not a standard deviation"),
    "sigma_text": (HEADER + ",sx,sy,sz\nA,1,2,3,0,0,0,0.01,0.01,x\n",
                   r"row 2 \(station 'A'\), column sz: 'x' is not a finite number"),
    "sigma_partial": (HEADER + ",sx,sy\nA,1,2,3,0,0,0,0.01,0.01\n",
                      "the station sigmas need all of sx, sy, sz"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_stations_file(case, tmp_path):
    text, message = BAD[case]
    dvf = _field(tmp_path / "r" / "displacements.laz", _grid(), [0, 0, 0])
    st = tmp_path / f"{case}.csv"
    st.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        compare(dvf, st, tmp_path / "c")
    assert str(info.value).startswith(f"{st}: ") and "\n" not in str(info.value)
    assert not (tmp_path / "c").exists()                    # nothing half-written


def test_bad_dvf_options_and_existing_outputs(tiny_scene, tmp_path):
    st = _stations(tmp_path / "s.csv", [("A", *LV95, 0, 0, 0)])
    with pytest.raises(InputError, match="not a displacement file") as info:
        compare(tiny_scene / "source.laz", st, tmp_path / "c")
    assert str(info.value).startswith(str(tiny_scene / "source.laz"))
    with pytest.raises(InputError, match="file not found"):
        compare(tmp_path / "none.laz", st, tmp_path / "c")
    dvf = _field(tmp_path / "r" / "displacements.laz", _grid(), [0, 0, 0])
    with pytest.raises(InputError, match="--station-radius: no station named T5"):
        compare(dvf, st, tmp_path / "c", station_radius={"T5": 2.5})
    with pytest.raises(InputError, match="not a positive number"):
        parse_station_radius(["T5=-1"])
    assert parse_station_radius(["T5=2.5", "G1=4,G2=5"]) == {"T5": 2.5, "G1": 4.0, "G2": 5.0}
    assert not (tmp_path / "c").exists()
    compare(dvf, st, tmp_path / "c")
    written = [p for p in PRODUCTS if p != "stations.png"]       # the figure: series only
    before = {p: (tmp_path / "c" / p).stat().st_mtime_ns for p in written}
    with pytest.raises(OutputExistsError, match="--overwrite"):
        compare(dvf, st, tmp_path / "c")
    assert before == {p: (tmp_path / "c" / p).stat().st_mtime_ns for p in written}
    compare(dvf, st, tmp_path / "c", overwrite=True)
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == sorted(written)


def _invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_cli_compare_table_and_one_line_errors(tmp_path):
    dvf = _field(tmp_path / "r" / "displacements.laz", _grid(), [0.125, 0, 0])
    st = _stations(tmp_path / "s.csv", [("T5", *LV95, 0.125, 0, 0),
                                        ("T6", *(LV95 + 3), 0.125, 0, 0)])
    r = _invoke("compare", "--dvf", dvf, "--stations", st, "--out", tmp_path / "c",
                "--radius", 4, "--station-radius", "T5=2.5")
    assert r.exit_code == 0, r.output
    assert "T5" in r.output and "median" in r.output
    rows = json.loads((tmp_path / "c" / "compare.json").read_text())["rows"]
    assert [x["radius"] for x in rows] == [2.5, 4.0]
    bad = tmp_path / "bad.csv"
    bad.write_text("name,x,y,z\nA,1,2,3\n")
    r = _invoke("compare", "--dvf", dvf, "--stations", bad, "--out", tmp_path / "d")
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code != 0 and len(lines) == 1 and "Traceback" not in r.output
    assert lines[0].startswith(f"dvfgeo: error: {bad}: missing column(s) dx, dy, dz")
    assert not (tmp_path / "d").exists()
    r = _invoke("compare", "--dvf", dvf, "--stations", st, "--out", tmp_path / "c")
    assert r.exit_code != 0 and "use --overwrite" in r.output
    r = _invoke("compare", "--dvf", dvf, "--stations", st, "--out", tmp_path / "c",
                "--overwrite", "-q")
    assert r.exit_code == 0 and r.output == ""


def test_normalised_error_uses_both_covariances(tmp_path):
    """A field with a covariance of 1 cm per axis: a station 3 cm off along x agrees at 95 %
    only when its own sigma (here 2 cm per axis) is added."""
    from dvf_geo.dimensions import uncertainty_dimensions

    offsets = _grid()
    n = len(offsets)
    d = np.tile([0.10, 0.0, 0.0], (n, 1))
    unc = uncertainty_dimensions(d, np.tile([1e-4, 0, 0, 1e-4, 0, 1e-4], (n, 1)),
                                 np.tile([0.0, 0, 1], (n, 1)), d[:, 2], np.full(n, 1e-4))
    path = tmp_path / "r" / "displacements.laz"
    path.parent.mkdir()
    write_dvf(path, PointCloud(LV95 + offsets, crs=CRS(2056)), d, np.ones(n, np.uint8), unc)
    rows = [("A", *LV95, 0.13, 0.0, 0.0)]
    plain = compare(path, _stations(tmp_path / "a.csv", rows), tmp_path / "a")
    r = _row(plain, "A")
    assert r["nn_mahalanobis"] == pytest.approx(3.0, rel=1e-6) and r["nn_rank"] == 3
    assert r["nn_agree95"] == 0.0
    sig = compare(path, _stations(tmp_path / "b.csv", [(*rows[0], 0.02, 0.02, 0.02)],
                                  HEADER + ",sx,sy,sz"), tmp_path / "b")
    r = _row(sig, "A")
    assert r["nn_mahalanobis"] == pytest.approx(0.03 / np.sqrt(5e-4), rel=1e-6)
    assert r["nn_agree95"] == 1.0 and r["sx"] == 0.02
    assert sig["summary"]["agree95"] == {"tested": 1, "agree": 1}
