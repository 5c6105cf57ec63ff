"""Output folder faults: a full disk, an unwritable or removed folder (issue 22)."""

from __future__ import annotations

import errno
import shutil

import numpy as np
import pytest

from dvf_geo.errors import OutputError
from dvf_geo.workflow import tasks
from dvf_geo.workflow.run import run


def _run(scene, out, **kw):
    return run(scene / "source.laz", scene / "target.laz", out, log=lambda m: None, **kw)


def _one_line(info, out):
    text = str(info.value)
    assert text.startswith(f"{out}: ") and "\n" not in text
    assert not (out / "displacements.laz").exists() and not (out / "run.json").exists()


def test_too_little_free_space_stops_before_any_tile(tiny_scene, tmp_path, monkeypatch):
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage._replace(free=10_000))
    out = tmp_path / "run"
    with pytest.raises(OutputError, match="GB free, the products and tile results need") as e:
        _run(tiny_scene, out)
    _one_line(e, out)
    assert not list(out.glob(".tiles/tile_*"))


def test_a_disk_that_fills_during_the_run(tiny_scene, tmp_path, monkeypatch):
    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez", full)
    out = tmp_path / "run"
    with pytest.raises(OutputError, match="No space left on device") as e:
        _run(tiny_scene, out)
    _one_line(e, out)
    assert "source.laz" not in str(e.value)           # the output is named, not an input


def test_an_output_folder_removed_during_the_run(tiny_scene, tmp_path, monkeypatch):
    out = tmp_path / "run"
    real = tasks.run_task

    def remove_then_run(task, progress=None):
        shutil.rmtree(out)
        return real(task, progress)

    monkeypatch.setattr("dvf_geo.workflow.cluster.run_task", remove_then_run)
    with pytest.raises(OutputError, match="the output folder was removed") as e:
        _run(tiny_scene, out)
    assert str(e.value).startswith(f"{out}: ")


def test_an_unwritable_output_folder(tiny_scene, tmp_path):
    out = tmp_path / "file" / "run"
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(OutputError, match="cannot write to the output folder") as e:
        _run(tiny_scene, out)
    assert str(e.value).startswith(f"{out}: ") and "\n" not in str(e.value)


def test_a_second_run_into_the_same_folder_is_refused(tiny_scene, tmp_path):
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "dvf_geo.cli", "run", "--source", str(tiny_scene / "source.laz"),
           "--target", str(tiny_scene / "target.laz"), "--out", str(out), "-q"]
    first = subprocess.Popen(cmd)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / ".dvfgeo.lock").exists():
        time.sleep(0.05)
    time.sleep(0.5)
    second = subprocess.run(cmd, capture_output=True, text=True)
    assert first.wait() == 0
    assert second.returncode != 0
    assert "another dvfgeo run" in second.stderr and len(second.stderr.splitlines()) == 1
    assert (out / "run.json").exists()          # the first run's products are whole


def test_a_failed_overwrite_leaves_the_previous_products(tiny_scene, tmp_path, monkeypatch):
    out = tmp_path / "run"
    _run(tiny_scene, out, method="c2c")
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("dvf_geo.workflow.run.merge", full)
    with pytest.raises(OutputError, match="No space left on device"):
        _run(tiny_scene, out, overwrite=True)
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert before.keys() <= after.keys()
    assert all(after[k] == v for k, v in before.items() if k != ".dvfgeo.lock")
    assert not list(out.glob(".staging-*"))
    monkeypatch.undo()
    info = _run(tiny_scene, out, overwrite=True)           # and a good overwrite replaces them
    assert info["method"] == "dvf" and (out / "run.json").read_bytes() != before["run.json"]


def test_a_missing_file_in_an_existing_folder_is_not_a_removed_folder(tmp_path):
    """Only a file whose folder is gone means the output folder was removed; a missing file
    in a folder that exists is another fault (reported as it is, not hidden)."""
    from dvf_geo.errors import output_fault

    (tmp_path / ".tiles").mkdir()
    missing = FileNotFoundError(errno.ENOENT, "No such file", str(tmp_path / ".tiles" / "t0"))
    assert output_fault(missing, tmp_path) is None
    gone = FileNotFoundError(errno.ENOENT, "No such file", str(tmp_path / "x" / "t0"))
    assert "the output folder was removed" in str(output_fault(gone, tmp_path))
