# SPDX-License-Identifier: GPL-3.0-or-later
"""Find and run the ``dvfgeo`` command line as a subprocess, reporting to Processing feedback.

QGIS's Python never imports the engine: everything goes through the executable, with
``--progress json`` (one JSON object per line on standard error).
"""

import json
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

from qgis.core import QgsProcessingException

SETTING_EXECUTABLE = "DVFGEO_EXECUTABLE"
ENV_EXECUTABLE = "DVFGEO_EXECUTABLE"
ERROR_PREFIX = "dvfgeo: error:"


def _configured_executable():
    """The provider setting (Processing options), or ``None``."""
    try:
        from processing.core.ProcessingConfig import ProcessingConfig
        value = ProcessingConfig.getSetting(SETTING_EXECUTABLE)
    except Exception:  # noqa: BLE001 - Processing not initialised (e.g. outside QGIS)
        value = None
    return str(value).strip() if value else None


def repo_executable():
    """``<repo>/.venv/bin/dvfgeo`` when the plugin folder sits in the repository."""
    here = Path(__file__).resolve().parent  # <repo>/qgis_plugin/dvf_geo_qgis
    repo = here.parent.parent
    names = ("Scripts/dvfgeo.exe", "bin/dvfgeo") if sys.platform == "win32" else ("bin/dvfgeo",)
    for name in names:
        candidate = repo / ".venv" / name
        if candidate.is_file():
            return str(candidate)
    return None


def find_dvfgeo():
    """The ``dvfgeo`` executable: setting, else ``$DVFGEO_EXECUTABLE``, else PATH, else the repo's venv."""
    for candidate in (_configured_executable(), os.environ.get(ENV_EXECUTABLE)):
        if candidate:
            if os.path.isfile(candidate) and os.access(candidate, os.X_OK):
                return candidate
            found = shutil.which(candidate)
            if found:
                return found
            raise QgsProcessingException(
                f"The configured dvfgeo executable does not exist: {candidate} "
                "(Settings > Options > Processing > Providers > dvf-geo)")
    found = shutil.which("dvfgeo") or repo_executable()
    if not found:
        raise QgsProcessingException(
            "dvfgeo executable not found: install dvf-geo (scripts/install.sh) and set its path "
            "in Settings > Options > Processing > Providers > dvf-geo, or put it on PATH")
    return found


def _clean_env():
    """QGIS's environment without the variables that would break another Python."""
    env = dict(os.environ)
    for key in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "PYTHONEXECUTABLE"):
        env.pop(key, None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _pump(stream, tag, q):
    try:
        for line in iter(stream.readline, ""):
            q.put((tag, line.rstrip("\r\n")))
    finally:
        q.put((tag, None))


def run_dvfgeo(args, feedback=None, progress_range=(0.0, 100.0), poll_s=0.1):
    """Run ``dvfgeo ARGS --progress json``; return the JSON object it printed on stdout (or {}).

    Progress events go to ``feedback.setProgress`` (scaled into ``progress_range``), log
    events and other lines to ``feedback.pushInfo``. When ``feedback.isCanceled()`` becomes
    true the process is terminated and a ``QgsProcessingException`` is raised; a non-zero
    exit raises one with the CLI's one-line error.
    """
    exe = find_dvfgeo()
    cmd = [exe] + [str(a) for a in args] + ["--progress", "json"]
    lo, hi = progress_range
    if feedback is not None:
        feedback.pushCommandInfo(" ".join(_quote(c) for c in cmd))
    kwargs = {}
    if sys.platform == "win32":
        kwargs["creationflags"] = getattr(subprocess, "CREATE_NO_WINDOW", 0)
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                stdin=subprocess.DEVNULL, text=True, encoding="utf-8",
                                errors="replace", bufsize=1, env=_clean_env(), **kwargs)
    except OSError as e:
        raise QgsProcessingException(f"Cannot start {exe}: {e}")

    q = queue.Queue()
    threads = [threading.Thread(target=_pump, args=(proc.stdout, "out", q), daemon=True),
               threading.Thread(target=_pump, args=(proc.stderr, "err", q), daemon=True)]
    for t in threads:
        t.start()

    stdout_lines, stderr_tail, error_line = [], [], None
    open_streams, canceled = 2, False
    while open_streams:
        if feedback is not None and feedback.isCanceled():
            canceled = True
            _terminate(proc)
            break
        try:
            tag, line = q.get(timeout=poll_s)
        except queue.Empty:
            continue
        if line is None:
            open_streams -= 1
            continue
        if tag == "out":
            stdout_lines.append(line)
            continue
        event = _parse_event(line)
        if event is not None:
            if event.get("event") == "progress" and feedback is not None:
                fraction = float(event.get("fraction", 0.0))
                feedback.setProgress(lo + (hi - lo) * fraction)
                stage = event.get("stage")
                if stage:
                    feedback.setProgressText(str(stage))
            elif event.get("event") == "log" and feedback is not None:
                feedback.pushInfo(str(event.get("message", "")))
            continue
        if not line.strip():
            continue
        stderr_tail = (stderr_tail + [line])[-20:]
        if line.startswith(ERROR_PREFIX):
            error_line = line
        elif feedback is not None:
            feedback.pushInfo(line)

    if canceled:
        raise QgsProcessingException("dvfgeo was canceled")
    rc = proc.wait()
    for t in threads:
        t.join(timeout=2)
    if rc != 0:
        message = error_line or (stderr_tail[-1] if stderr_tail else f"dvfgeo exited with code {rc}")
        if feedback is not None and stderr_tail and error_line is None:
            feedback.reportError("\n".join(stderr_tail))
        raise QgsProcessingException(message)
    return _parse_result(stdout_lines, feedback)


def _parse_event(line):
    if not line.startswith("{"):
        return None
    try:
        obj = json.loads(line)
    except ValueError:
        return None
    return obj if isinstance(obj, dict) and "event" in obj else None


def _parse_result(lines, feedback):
    text = "\n".join(lines).strip()
    if feedback is not None and text:
        feedback.pushInfo(text)
    for candidate in (text, lines[-1] if lines else ""):
        try:
            obj = json.loads(candidate)
            if isinstance(obj, dict):
                return obj
        except ValueError:
            pass
    return {}


def _terminate(proc, grace_s=5.0):
    if proc.poll() is not None:
        return
    proc.terminate()
    deadline = time.monotonic() + grace_s
    while proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _quote(s):
    return f'"{s}"' if (" " in s or not s) else s
