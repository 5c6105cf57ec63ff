"""The command line: subcommands, one-line errors with exit codes, no tracebacks."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from dvf_geo.cli import main
from dvf_geo.io import PointCloud, write_points


def _invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _one_line_error(result, *needles):
    assert result.exit_code not in (0, None), result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1, result.output
    assert lines[0].startswith("dvfgeo: error: ")
    assert "Traceback" not in result.output
    for n in needles:
        assert str(n) in lines[0]


def test_run_c2c_and_evaluate(tiny_scene, tmp_path):
    out = tmp_path / "run"
    r = _invoke("run", "--source", tiny_scene / "source.laz", "--target",
                tiny_scene / "target.laz", "--out", out, "--method", "c2c", "-q")
    assert r.exit_code == 0, r.output
    info = json.loads((out / "run.json").read_text())
    assert info["method"] == "c2c" and info["coverage"] > 0.99
    assert "versions" in info and "total" in info["timings_s"]
    r = _invoke("evaluate", "--dvf", out / "displacements.laz", "--truth", tiny_scene,
                "--json", tmp_path / "s.json")
    assert r.exit_code == 0 and "rigid_block" in r.output
    assert json.loads((tmp_path / "s.json").read_text())["overall"]["coverage"] > 0.99
    # a second run into the same folder is refused ...
    r = _invoke("run", "--source", tiny_scene / "source.laz", "--target",
                tiny_scene / "target.laz", "--out", out)
    _one_line_error(r, out, "--overwrite")
    # ... unless asked
    r = _invoke("run", "--source", tiny_scene / "source.laz", "--target",
                tiny_scene / "target.laz", "--out", out, "--overwrite", "-q")
    assert r.exit_code == 0


@pytest.mark.parametrize("case", ["missing", "truncated", "corrupt", "extension", "empty"])
def test_bad_point_cloud_input(tiny_scene, tmp_path, case):
    bad = tmp_path / ("bad.txt" if case == "extension" else "bad.laz")
    data = (tiny_scene / "source.laz").read_bytes()
    if case == "truncated":
        bad.write_bytes(data[: len(data) // 3])
    elif case == "corrupt":
        bad.write_bytes(data[:300] + b"\x00garbage" * 1000)
    elif case in ("extension", "empty"):
        bad.write_bytes(b"" if case == "empty" else b"1 2 3\n")
    out = tmp_path / "out"
    r = _invoke("run", "--source", bad, "--target", tiny_scene / "target.laz", "--out", out)
    _one_line_error(r, bad)
    assert not (out / "displacements.laz").exists() and not (out / "run.json").exists()


def _write_cloud(path, xyz, crs="EPSG:2056"):
    from pyproj import CRS

    return write_points(path, PointCloud(xyz=xyz, crs=CRS.from_user_input(crs) if crs else None))


def test_bad_epoch_pairs(tmp_path):
    rng = np.random.default_rng(0)
    base = rng.uniform(0, 50, (2000, 3)) + [2.6e6, 1.2e6, 500]
    a = _write_cloud(tmp_path / "a.laz", base)
    far = _write_cloud(tmp_path / "far.laz", base + [5000, 0, 0])
    other = _write_cloud(tmp_path / "other.laz", base, "EPSG:21781")
    few = _write_cloud(tmp_path / "few.laz", base[:3])
    for target, needle in ((far, "do not overlap"), (other, "different CRSs"),
                           (few, "too few points")):
        r = _invoke("run", "--source", a, "--target", target, "--out", tmp_path / "o")
        _one_line_error(r, needle, target)


def test_nan_coordinates_and_empty_cloud(tmp_path):
    rng = np.random.default_rng(1)
    base = rng.uniform(0, 50, (2000, 3)) + [2.6e6, 1.2e6, 500]
    a = _write_cloud(tmp_path / "a.laz", base)
    nan_ply = tmp_path / "nan.ply"
    from dvf_geo.io.ply import write_ply
    bad = base.copy()
    bad[5, 2] = np.nan
    write_ply(nan_ply, PointCloud(xyz=bad))
    r = _invoke("run", "--source", nan_ply, "--target", a, "--out", tmp_path / "o")
    _one_line_error(r, nan_ply, "NaN")
    empty = _write_cloud(tmp_path / "empty.laz", np.zeros((0, 3)))
    r = _invoke("run", "--source", a, "--target", empty, "--out", tmp_path / "o")
    _one_line_error(r, empty, "too few points")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("text, needle", [("[fine]\nicp = 'sideways'\n", "point_to_plane"),
                                         ("registration_error = -1\n", "registration_error"),
                                         ("check = 'forward'\n", "check must be backward")])
def test_bad_config_file(tiny_scene, tmp_path, text, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    r = _invoke("run", "--source", tiny_scene / "source.laz", "--target",
                tiny_scene / "target.laz", "--out", tmp_path / "o", "--config", cfg)
    _one_line_error(r, cfg, needle)


def test_bad_camera_model_via_evaluate_truth_dir(tmp_path):
    r = _invoke("evaluate", "--dvf", tmp_path / "none.laz", "--truth", tmp_path)
    _one_line_error(r, tmp_path)


def test_console_script_no_traceback(tmp_path):
    """The installed entry point exits non-zero with one line on stderr."""
    exe = os.path.join(os.path.dirname(sys.executable), "dvfgeo")
    if not os.path.exists(exe):
        pytest.skip("console script not installed")
    p = subprocess.run([exe, "run", "--source", str(tmp_path / "no.laz"), "--target",
                        str(tmp_path / "no2.laz"), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert p.returncode == 1
    assert p.stderr.strip().count("\n") == 0 and "file not found" in p.stderr
    assert "Traceback" not in p.stderr


def test_help_lists_commands():
    r = _invoke("--help")
    assert r.exit_code == 0
    for cmd in ("run", "simulate", "evaluate"):
        assert cmd in r.output


@pytest.mark.parametrize("value, needle", [("-0.1", ">= 0"), ("nan", ">= 0"),
                                           ("abc", "not a number"), ("inf", ">= 0")])
def test_bad_registration_error(tiny_scene, tmp_path, value, needle):
    r = _invoke("run", "--source", tiny_scene / "source.laz", "--target",
                tiny_scene / "target.laz", "--out", tmp_path / "o", "--registration-error",
                value)
    assert r.exit_code == 2 and "--registration-error" in r.output and needle in r.output
    assert "Traceback" not in r.output and not (tmp_path / "o").exists()



def test_simulate_random_preset(tmp_path):
    r = _invoke("simulate", tmp_path / "r", "--preset", "random", "--seed", "3", "--no-images",
                "-q")
    assert r.exit_code == 0, r.output
    info = json.loads((tmp_path / "r" / "scene.json").read_text())
    assert info["preset"] == "random" and info["seed"] == 3
    assert 70_000 < info["points"]["source"] < 440_000
    assert "random_parameters" in info and "still_boulder" not in info["moving_regions"]
