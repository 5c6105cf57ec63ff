"""``dvfgeo report``: a self-contained HTML page and PNG figures of a run folder."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dvf_geo.cli import main
from dvf_geo.errors import InputError, OutputExistsError
from dvf_geo.products.report import FIGURES, angles, thin_xy, write_report

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def c2c_run(tiny_scene, tmp_path_factory) -> tuple[Path, Path]:
    """A c2c run of the tiny scene and its comparison with the scene's stations."""
    from dvf_geo.products.compare import compare
    from dvf_geo.workflow.run import run

    base = tmp_path_factory.mktemp("report")
    run(tiny_scene / "source.laz", tiny_scene / "target.laz", base / "run", method="c2c",
        log=lambda m: None)
    compare(base / "run" / "displacements.laz", tiny_scene / "stations.csv", base / "cmp",
            log=lambda m: None)
    return base / "run", base / "cmp"


def _copy_run(c2c_run, tmp_path) -> Path:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    for name in ("displacements.laz", "run.json"):
        shutil.copy(c2c_run[0] / name, run_dir / name)
    return run_dir


def _self_contained(text: str) -> None:
    assert 'src="http' not in text and "<link" not in text and "<script" not in text
    imgs = re.findall(r"<img[^>]*>", text)
    assert imgs and all('src="data:image/png;base64,' in i for i in imgs)


def test_report_of_a_run(c2c_run, tmp_path):
    run_dir = _copy_run(c2c_run, tmp_path)
    info = json.loads((run_dir / "run.json").read_text())
    path = write_report(run_dir)
    assert path == run_dir / "report.html" and path.is_file()
    text = path.read_text(encoding="utf-8")
    _self_contained(text)
    assert text.count("<img") == len(FIGURES)
    assert "c2c" in text and f"{100 * info['coverage']:.2f} %" in text
    for stage in info["timings_s"]:
        assert f"<td>{stage}</td>" in text
    assert "EPSG:2056" in text and "<details>" in text and "Stations" not in text
    for name in FIGURES:
        png = run_dir / "report" / f"{name}.png"
        assert png.read_bytes()[:8] == PNG
    assert not (run_dir / "report" / "stations.png").exists()
    assert not [p for p in run_dir.iterdir() if p.name.startswith(".")]    # no temporaries
    with pytest.raises(OutputExistsError, match="overwrite"):     # --overwrite: test_cli
        write_report(run_dir)


def test_report_with_stations(c2c_run, tmp_path):
    run_dir, cmp_dir = c2c_run
    out = tmp_path / "page.html"
    path = write_report(run_dir, cmp_dir, out=out)
    text = path.read_text(encoding="utf-8")
    _self_contained(text)
    assert (tmp_path / "page" / "stations.png").read_bytes()[:8] == PNG
    assert text.count("<img") == len(FIGURES) + 1 and "<h2>Stations</h2>" in text
    rows = json.loads((cmp_dir / "compare.json").read_text())["rows"]
    assert all(f"<td>{r['name']}</td>" in text for r in rows)
    assert "mean_dev_s" in text and "median" in text


def test_dvf_extras_and_escaping(c2c_run, tmp_path):
    """Image-anchored points, tiles and images of a dvf run; text from run.json is escaped."""
    from dvf_geo.products.laz import read_dvf, write_dvf

    run_dir = _copy_run(c2c_run, tmp_path)
    cloud, d, level = read_dvf(run_dir / "displacements.laz")
    image = (np.arange(len(d)) % 3 == 0).astype(np.uint8)
    write_dvf(run_dir / "displacements.laz", cloud, d, level, {"DVFImage": image})
    info = json.loads((run_dir / "run.json").read_text())
    info["inputs"]["source"] = "<script>alert(1)</script>"
    info["tiles"] = [{"index": 0, "status": "done"}, {"index": 1, "status": "skipped"}]
    info["images"] = {"source": {"folder": "img/s", "images": 4, "cameras": 1,
                                 "images_seeing_no_point": []}}
    (run_dir / "run.json").write_text(json.dumps(info))
    text = write_report(run_dir).read_text(encoding="utf-8")
    assert "<script>" not in text and "&lt;script&gt;" in text
    assert "and image-anchored points" in text and "<td>skipped</td>" in text
    assert "<td>img/s</td>" in text


def test_bad_input(c2c_run, tmp_path):
    run_dir = _copy_run(c2c_run, tmp_path)
    (run_dir / "run.json").write_text("{not json")
    with pytest.raises(InputError, match="cannot read run.json"):
        write_report(run_dir)
    (run_dir / "run.json").unlink()
    with pytest.raises(InputError, match="missing run.json"):
        write_report(run_dir)
    (run_dir / "displacements.laz").unlink()
    with pytest.raises(InputError, match="missing displacements.laz"):
        write_report(run_dir)
    with pytest.raises(InputError, match="missing compare.json"):
        write_report(c2c_run[0], tmp_path, out=tmp_path / "x.html")
    with pytest.raises(InputError, match="not found"):
        write_report(tmp_path / "nothing")
    assert not list(run_dir.glob("report*")) and not (tmp_path / "x.html").exists()


def test_cli(c2c_run, tmp_path):
    run_dir = _copy_run(c2c_run, tmp_path)
    runner = CliRunner()
    res = runner.invoke(main, ["report", str(run_dir), "--compare", str(c2c_run[1]), "-q"])
    assert res.exit_code == 0, res.output
    assert (run_dir / "report" / "stations.png").is_file()
    res = runner.invoke(main, ["report", str(run_dir)])
    assert res.exit_code != 0 and "--overwrite" in res.output
    assert len(res.output.strip().splitlines()) == 1
    res = runner.invoke(main, ["report", str(run_dir), "--overwrite", "-q"])
    assert res.exit_code == 0 and not (run_dir / "report" / "stations.png").exists()
    res = runner.invoke(main, ["report", str(tmp_path / "run"), "--compare", str(tmp_path),
                               "--overwrite"])
    assert res.exit_code != 0 and "compare.json" in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_report_against_truth_has_scores_and_calibration_plot(tiny_scene, tmp_path):
    from dvf_geo.workflow.run import run

    run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "m", method="m3c2",
        log=lambda m: None)
    res = CliRunner().invoke(main, ["report", str(tmp_path / "m"), "--truth", str(tiny_scene),
                                    "-q"])
    assert res.exit_code == 0, res.output
    text = (tmp_path / "m" / "report.html").read_text(encoding="utf-8")
    _self_contained(text)
    assert "Accuracy against the truth" in text and "<td>slide</td>" in text
    assert text.count("<img") == len(FIGURES) + 1 and 'alt="calibration"' in text
    assert (tmp_path / "m" / "report" / "calibration.png").read_bytes()[:8] == PNG
    res = CliRunner().invoke(main, ["report", str(tmp_path / "m"), "--truth", str(tmp_path),
                                    "--overwrite"])
    assert res.exit_code != 0 and "not a simulated scene" in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_thinning_and_angles():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 100, (50_000, 2)) + [2.6e6, 1.2e6]
    keep = thin_xy(xy - xy.min(axis=0), rng.normal(size=len(xy)), 5_000)
    assert 0 < len(keep) <= 5_000 and np.all(np.diff(keep) > 0)
    az, el = angles(np.array([[0, 1, 0], [1, 0, 0], [0, -1, 1], [0, 0, -1.0]]))
    np.testing.assert_allclose(az[:3], [0, 90, 180])
    assert np.isnan(az[3])
    np.testing.assert_allclose(el, [0, 0, 45, -90])
