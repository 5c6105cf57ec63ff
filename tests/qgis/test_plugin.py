# SPDX-License-Identifier: GPL-3.0-or-later
"""The QGIS plugin: package, provider, and each algorithm run end to end through the CLI.

Run with the system Python that has QGIS (scripts/test-qgis.sh); skipped elsewhere.
"""

import configparser
import os
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("qgis.core", reason="needs QGIS's Python (run scripts/test-qgis.sh)")

# --- headless QGIS through pytest-qgis (qgis_app, qgis_iface, qgis_processing) ---
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

REPO = Path(__file__).resolve().parents[2]
PLUGIN_PARENT = REPO / "qgis_plugin"
sys.path.insert(0, str(PLUGIN_PARENT))

from qgis.core import QgsApplication, QgsProcessingFeedback


@pytest.fixture(scope="session")
def plugin(qgis_app, qgis_processing, qgis_iface):
    """The plugin as QGIS loads it, on pytest-qgis's stubbed iface (a real main window);
    the iface records the toolbar and menu entries it is given."""
    import dvf_geo_qgis

    qgis_iface.toolbar, qgis_iface.menus = [], []
    qgis_iface.addToolBarIcon = qgis_iface.toolbar.append
    qgis_iface.removeToolBarIcon = qgis_iface.toolbar.remove
    qgis_iface.addPluginToMenu = lambda menu, action: qgis_iface.menus.append((menu, action))
    qgis_iface.removePluginMenu = lambda menu, action: qgis_iface.menus.remove((menu, action))
    from qgis.gui import QgsBrowserGuiModel        # Processing's dialogs need a real one
    browser = QgsBrowserGuiModel()
    qgis_iface.browserModel = lambda: browser
    plug = dvf_geo_qgis.classFactory(qgis_iface)
    plug.initGui()
    plug.stub_iface = qgis_iface
    yield plug
    plug.unload()


@pytest.fixture(scope="session")
def scene(plugin, tmp_path_factory):
    import processing
    out = tmp_path_factory.mktemp("scene") / "scene"
    result = processing.run("dvfgeo:simulate", {"PRESET": 0, "SEED": 1, "OUTPUT": str(out)})
    return result


@pytest.fixture(scope="session")
def estimate(plugin, scene, tmp_path_factory):
    import processing
    from qgis.core import QgsProcessingContext, QgsProject
    out = tmp_path_factory.mktemp("run") / "run"
    context = QgsProcessingContext()
    context.setProject(QgsProject.instance())
    feedback = Recorder()
    result = processing.run("dvfgeo:estimate", {
        "SOURCE": scene["SOURCE"], "TARGET": scene["TARGET"], "MODE": 2, "OUTPUT": str(out)},
        context=context, feedback=feedback)
    return result, context, feedback


class Recorder(QgsProcessingFeedback):
    """A feedback that keeps what it was told (for the tests)."""

    def __init__(self):
        super().__init__()
        self.progress_values, self.infos = [], []
        self.progressChanged.connect(self.progress_values.append)

    def pushInfo(self, info):
        self.infos.append(info)
        super().pushInfo(info)


# --- tests ---

import processing
from qgis.core import (
    QgsProcessingContext,
    QgsProcessingException,
    QgsProject,
    QgsVectorLayer,
)

PLUGIN_DIR = Path(__file__).resolve().parents[2] / "qgis_plugin" / "dvf_geo_qgis"
REQUIRED = ("name", "qgisMinimumVersion", "description", "about", "version", "author", "email",
            "repository", "tracker", "homepage", "category", "icon", "experimental",
            "hasProcessingProvider", "supportsQt6", "licence")


def test_metadata_complete():
    cfg = configparser.ConfigParser()
    cfg.read(PLUGIN_DIR / "metadata.txt", encoding="utf-8")
    general = cfg["general"]
    for key in REQUIRED:
        assert general.get(key, "").strip(), key
    assert general["qgisMinimumVersion"] == "3.22"
    assert general["hasProcessingProvider"] == "yes"
    assert (PLUGIN_DIR / general["icon"]).is_file()
    for qml in ("displacements.qml", "arrows.qml", "normal_distances.qml"):
        assert (PLUGIN_DIR / "styles" / qml).is_file()


def test_class_factory_and_gui(plugin):
    assert plugin.stub_iface.toolbar == [plugin.action]
    assert plugin.stub_iface.menus[0][1] is plugin.action


def test_provider_registered(plugin):
    provider = QgsApplication.processingRegistry().providerById("dvfgeo")
    assert provider is not None and provider.name() == "dvf-geo"
    ids = {a.id() for a in provider.algorithms()}
    assert ids == {"dvfgeo:estimate", "dvfgeo:compare", "dvfgeo:pdalpipeline", "dvfgeo:simulate"}
    for alg in provider.algorithms():
        assert len(alg.shortHelpString()) > 50, alg.id()


def test_simulate(scene):
    for key in ("SOURCE", "TARGET", "TRUTH", "STATIONS_CSV"):
        assert Path(scene[key]).is_file(), key
    assert Path(scene["SOURCE_CAMERAS"], "images.txt").is_file()


def test_estimate_3d(estimate):
    result, context, feedback = estimate
    out = Path(result["OUTPUT"])
    for name in ("displacements.laz", "displacements.gpkg", "run.json", "report.html"):
        assert (out / name).is_file(), name
    assert result["REPORT_HTML"] == str(out / "report.html")
    # progress was reported, increasing, up to 100
    assert feedback.progress_values and max(feedback.progress_values) == pytest.approx(100.0)
    assert feedback.progress_values == sorted(feedback.progress_values)
    # the GeoPackage layers are queued for loading, styled
    to_load = context.layersToLoadOnCompletion()
    names = {d.name for d in to_load.values()}
    assert {"dvf-geo displacements", "dvf-geo arrows", "dvf-geo normal distances"} <= names
    for layer_id, details in to_load.items():
        layer = context.temporaryLayerStore().mapLayer(layer_id) or context.getMapLayer(layer_id)
        assert layer is not None and layer.isValid(), details.name
        if isinstance(layer, QgsVectorLayer):
            assert layer.featureCount() > 0
    assert any("point cloud" in i or "LAZ" in i for i in feedback.infos) or \
        "dvf-geo displacements (LAZ)" in names


def test_compare(plugin, scene, estimate, tmp_path):
    result, _, _ = estimate
    out = tmp_path / "cmp"
    res = processing.run("dvfgeo:compare", {
        "DVF": result["DISPLACEMENTS_LAZ"], "STATIONS": scene["STATIONS_CSV"],
        "RADIUS": 15.0, "OUTPUT": str(out)})
    gpkg = Path(res["STATIONS_GPKG"])
    assert gpkg.is_file() and (out / "compare.json").is_file()
    layer = QgsVectorLayer(f"{gpkg}|layername=stations", "s", "ogr")
    assert layer.isValid() and layer.featureCount() > 0


def test_bad_input_raises_cli_message(plugin, scene, tmp_path):
    missing = tmp_path / "missing.laz"
    with pytest.raises(QgsProcessingException) as info:
        processing.run("dvfgeo:estimate", {
            "SOURCE": str(missing), "TARGET": scene["TARGET"], "MODE": 2,
            "REPORT": False, "OUTPUT": str(tmp_path / "out")})
    message = str(info.value)
    assert message.startswith("dvfgeo: error:") and "missing.laz" in message, message
    assert not (tmp_path / "out" / "displacements.gpkg").exists()


def test_corrupt_input_raises_cli_message(plugin, scene, tmp_path):
    bad = tmp_path / "bad.laz"
    bad.write_bytes(b"not a laz file")
    with pytest.raises(QgsProcessingException, match="^dvfgeo: error:"):
        processing.run("dvfgeo:estimate", {
            "SOURCE": str(bad), "TARGET": scene["TARGET"], "MODE": 2,
            "REPORT": False, "OUTPUT": str(tmp_path / "out")})


def test_runner_error_message(plugin, tmp_path):
    from dvf_geo_qgis.runner import run_dvfgeo
    with pytest.raises(QgsProcessingException) as info:
        run_dvfgeo(["run", "--source", str(tmp_path / "missing.laz"), "--target",
                    str(tmp_path / "missing.laz"), "--out", str(tmp_path / "o")])
    assert str(info.value).startswith("dvfgeo: error:"), str(info.value)


def test_cancel(plugin, scene, tmp_path):
    feedback = QgsProcessingFeedback()
    context = QgsProcessingContext()
    context.setProject(QgsProject.instance())
    timer = threading.Timer(3.0, feedback.cancel)
    start = time.monotonic()
    timer.start()
    try:
        with pytest.raises(QgsProcessingException) as info:
            processing.run("dvfgeo:estimate", {
                "SOURCE": scene["SOURCE"], "TARGET": scene["TARGET"], "MODE": 2,
                "OUTPUT": str(tmp_path / "canceled")}, context=context, feedback=feedback)
    finally:
        timer.cancel()
    elapsed = time.monotonic() - start
    assert "cancel" in str(info.value).lower()
    assert elapsed < 12, elapsed


def test_styles_applied(estimate):
    _, context, _ = estimate
    for layer_id, details in context.layersToLoadOnCompletion().items():
        flag = {"dvf-geo displacements": "significant", "dvf-geo arrows": "significant",
                "dvf-geo normal distances": "normal_significant"}.get(details.name)
        if flag:
            layer = context.temporaryLayerStore().mapLayer(layer_id)
            assert layer.renderer().type() == "graduatedSymbol", details.name
            assert layer.fields().indexOf(flag) >= 0, details.name
            # vectors that are not significant are greyed out by a data-defined colour
            renderer = layer.renderer()
            ranges = renderer.ranges()          # held: the symbols belong to these copies
            symbol = ranges[0].symbol()
            sl = symbol.symbolLayer(0)
            sub = sl.subSymbol()                # the arrow's fill
            if sub is not None:
                sl = sub.symbolLayer(0)
            prop = sl.dataDefinedProperties().property(sl.PropertyFillColor)
            assert prop.isActive() and flag in prop.expressionString(), details.name


def test_action_opens_estimate_dialog(plugin):
    """The toolbar button opens Processing's real dialog of the Estimate algorithm."""
    from qgis.PyQt.QtCore import QTimer
    from qgis.PyQt.QtWidgets import QApplication

    seen = {}

    from processing.gui.AlgorithmDialog import AlgorithmDialog

    def inspect_and_close():
        shown = [w for w in QApplication.allWidgets()
                 if isinstance(w, AlgorithmDialog) and w.isVisible()]
        if not shown:                          # not shown yet: look again
            QTimer.singleShot(100, inspect_and_close)
            return
        dialog = shown[0]
        seen["algorithm"] = dialog.algorithm().id()
        seen["title"] = dialog.windowTitle()
        seen["parent"] = dialog.parent()
        dialog.reject()

    QTimer.singleShot(100, inspect_and_close)
    plugin.action.trigger()                    # returns when the modal dialog closes
    assert seen["algorithm"] == "dvfgeo:estimate"
    assert "Estimate displacement field" in seen["title"]
    assert seen["parent"] is plugin.stub_iface.mainWindow()


def test_pdal_pipeline(plugin, estimate, tmp_path):
    result, _, _ = estimate
    pipeline = Path(__file__).resolve().parents[2] / "pdal_pipelines" / "export.json"
    out = tmp_path / "export.laz"
    processing.run("dvfgeo:pdalpipeline", {
        "PIPELINE": str(pipeline),
        "SETS": f"readers.las.filename={result['DISPLACEMENTS_LAZ']}\nwriters.las.filename={out}"})
    assert out.is_file() and out.stat().st_size > 0


def test_executable_setting(plugin, tmp_path):
    from dvf_geo_qgis import runner
    from processing.core.ProcessingConfig import ProcessingConfig
    found = runner.find_dvfgeo()  # PATH or the repository's .venv
    assert found
    ProcessingConfig.setSettingValue(runner.SETTING_EXECUTABLE, found)
    assert runner.find_dvfgeo() == found
    not_executable = tmp_path / "dvfgeo"
    not_executable.write_text("")
    ProcessingConfig.setSettingValue(runner.SETTING_EXECUTABLE, str(not_executable))
    try:
        with pytest.raises(QgsProcessingException, match="configured dvfgeo"):
            runner.find_dvfgeo()
    finally:
        ProcessingConfig.setSettingValue(runner.SETTING_EXECUTABLE, "")
    assert runner.find_dvfgeo()


def test_plugin_zip_installs(tmp_path):
    import subprocess
    import zipfile
    out = tmp_path / "dvf_geo_qgis.zip"
    subprocess.run(["bash", str(REPO / "scripts" / "build-plugin.sh"), str(out)], check=True,
                   capture_output=True)
    with zipfile.ZipFile(out) as z:
        names = z.namelist()
        assert {n.split("/")[0] for n in names} == {"dvf_geo_qgis"}
        assert not any("__pycache__" in n for n in names)
        z.extractall(tmp_path / "plugins")
    # the extracted plugin imports and builds its provider outside the repository
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import dvf_geo_qgis; "
            "p = dvf_geo_qgis.classFactory(None); "
            "from dvf_geo_qgis.provider import DvfGeoProvider; "
            "from dvf_geo_qgis.algorithms import ALGORITHMS, style_path; "
            "assert DvfGeoProvider().id() == 'dvfgeo' and len(ALGORITHMS) == 4; "
            "assert style_path('arrows.qml').startswith(sys.argv[1]); print('ok')")
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    res = subprocess.run([sys.executable, "-c", code, str(tmp_path / "plugins")], check=False,
                         env=env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr


def test_point_cloud_inputs_from_files_or_layers(plugin, scene, tmp_path):
    """An epoch is a file or a point cloud layer backed by one (Debian's QGIS 3.22 has no
    PDAL provider to make such a layer, so the layer side is checked on a stand-in)."""
    from dvf_geo_qgis.algorithms import cloud_file

    class Layer:
        def __init__(self, source):
            self._source = source

        def source(self):
            return self._source

        def name(self):
            return "epoch"

    assert cloud_file("a.laz", None, "Epoch 1") == "a.laz"
    assert cloud_file(None, Layer(scene["SOURCE"]), "Epoch 1") == scene["SOURCE"]
    with pytest.raises(QgsProcessingException, match="not backed by a LAS"):
        cloud_file(None, Layer(str(tmp_path / "ept.json")), "Epoch 1")
    with pytest.raises(QgsProcessingException, match="give a point cloud file or a point"):
        processing.run("dvfgeo:estimate", {"TARGET": scene["TARGET"], "MODE": 2,
                                           "REPORT": False, "OUTPUT": str(tmp_path / "o")})
