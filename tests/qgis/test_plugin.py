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
    for qml in ("displacements.qml", "arrows.qml", "normal_distances.qml",
                "series_epochs.qml", "series_trajectories.qml"):
        assert (PLUGIN_DIR / "styles" / qml).is_file()


def test_class_factory_and_gui(plugin):
    assert plugin.stub_iface.toolbar == [plugin.action]
    assert plugin.stub_iface.menus[0][1] is plugin.action


def test_provider_registered(plugin):
    provider = QgsApplication.processingRegistry().providerById("dvfgeo")
    assert provider is not None and provider.name() == "dvf-geo"
    ids = {a.id() for a in provider.algorithms()}
    assert ids == {"dvfgeo:estimate", "dvfgeo:compare", "dvfgeo:pdalpipeline", "dvfgeo:simulate",
                   "dvfgeo:series"}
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


def when_shown(kind, act):
    """Call ``act`` with the first visible widget of ``kind`` once one is shown (looked for
    every 100 ms): a modal dialog returns to the test only when it closes."""
    from qgis.PyQt.QtCore import QTimer
    from qgis.PyQt.QtWidgets import QApplication

    def look():
        shown = [w for w in QApplication.allWidgets() if isinstance(w, kind) and w.isVisible()]
        if shown:
            act(shown[0])
        else:                                  # not shown yet: look again
            QTimer.singleShot(100, look)

    QTimer.singleShot(100, look)


def test_action_opens_estimate_dialog(plugin):
    """The toolbar button opens Processing's real dialog of the Estimate algorithm."""
    from processing.gui.AlgorithmDialog import AlgorithmDialog

    seen = {}

    def inspect_and_close(dialog):
        seen["algorithm"] = dialog.algorithm().id()
        seen["title"] = dialog.windowTitle()
        seen["parent"] = dialog.parent()
        dialog.reject()

    when_shown(AlgorithmDialog, inspect_and_close)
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
            "assert DvfGeoProvider().id() == 'dvfgeo' and len(ALGORITHMS) == 5; "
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


# --- the time series algorithm ---

SERIES_DATES = "2026-01-01,2026-02-01,2026-03-01"
# three epochs: the tiny simulated scene's two, and the second shifted by a few centimetres
MAKE_EPOCHS = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[2])
from conftest import TINY
from dvf_geo.io import read_points, write_points
from dvf_geo.simulate import Preset, simulate
out = Path(sys.argv[1])
simulate(out, Preset(**TINY), seed=5, images=False)
cloud = read_points(out / "target.laz")
cloud.xyz = cloud.xyz + [0.03, -0.02, 0.01]
write_points(out / "third.laz", cloud)
"""


@pytest.fixture(scope="session")
def epochs(tmp_path_factory):
    """Three epoch files (built by the engine's Python, which QGIS's has not)."""
    import subprocess
    out = tmp_path_factory.mktemp("series") / "epochs"
    subprocess.run([str(REPO / ".venv" / "bin" / "python"), "-c", MAKE_EPOCHS, str(out),
                    str(REPO / "tests")], check=True, capture_output=True, timeout=300)
    files = [str(out / name) for name in ("source.laz", "target.laz", "third.laz")]
    manifest = out / "epochs.csv"
    manifest.write_text("file,datetime\n" + "".join(
        f"{Path(f).name},{d}\n" for f, d in zip(files, SERIES_DATES.split(","))))
    return files, str(manifest)


def test_series_parameters(plugin):
    alg = QgsApplication.processingRegistry().algorithmById("dvfgeo:series")
    assert alg is not None and alg.displayName() == "Displacement time series"
    names = {p.name() for p in alg.parameterDefinitions()}
    assert {"MANIFEST", "FILES", "DATES", "STATIONS", "MODE", "MAX_DISPLACEMENT",
            "REGISTRATION_ERROR", "CONFIG", "WORKERS", "LOAD_LAYERS", "OVERWRITE",
            "OUTPUT"} <= names
    assert {o.name() for o in alg.outputDefinitions()} >= {"OUTPUT", "EPOCHS", "TRAJECTORIES",
                                                           "REPORT"}
    # the estimate options are the same definitions in both algorithms
    estimate = QgsApplication.processingRegistry().algorithmById("dvfgeo:estimate")
    for name in ("MODE", "MAX_DISPLACEMENT", "REGISTRATION_ERROR", "CONFIG", "WORKERS"):
        assert alg.parameterDefinition(name).toVariantMap() == \
            estimate.parameterDefinition(name).toVariantMap(), name


def test_series_epoch_arguments(plugin, epochs):
    from dvf_geo_qgis.algorithms import SeriesAlgorithm
    files, manifest = epochs
    alg, context = SeriesAlgorithm(), QgsProcessingContext()
    alg.initAlgorithm()
    assert alg.epoch_args({"MANIFEST": manifest}, context) == ["--manifest", manifest]
    assert alg.epoch_args({"FILES": files, "DATES": SERIES_DATES}, context) == \
        files + ["--dates", SERIES_DATES]
    assert alg.epoch_args({"FILES": files}, context) == files
    params = {"MODE": 2, "MAX_DISPLACEMENT": 3.0, "REGISTRATION_ERROR": 0.005, "WORKERS": 2}
    assert alg.estimation_args(params, context) == [
        "--mode", "3d", "--max-displacement", "3.0", "--registration-error", "0.005",
        "--workers", "2"]


@pytest.mark.parametrize("params, message", [
    ("both", "not both"), ("neither", "Give the epochs"), ("manifest+dates", "dates go with")])
def test_series_needs_manifest_or_files(plugin, epochs, tmp_path, params, message):
    files, manifest = epochs
    given = {"both": {"MANIFEST": manifest, "FILES": files},
             "neither": {},
             "manifest+dates": {"MANIFEST": manifest, "DATES": SERIES_DATES}}[params]
    with pytest.raises(QgsProcessingException, match=message):
        processing.run("dvfgeo:series", dict(given, OUTPUT=str(tmp_path / "o")))
    assert not (tmp_path / "o" / "series.gpkg").exists()


def test_series_end_to_end(plugin, epochs, tmp_path):
    """A 3-epoch series run as the dialog runs it (the outputs loaded into the project), with a
    default point style in the Processing options: that style replaces a layer's temporal
    properties, so the epochs layer is time-enabled only if the plugin sets them again."""
    from processing.core.ProcessingConfig import ProcessingConfig
    from qgis.core import QgsVectorLayerTemporalProperties
    files, _ = epochs
    plain = QgsVectorLayer("Point?crs=EPSG:32632", "plain", "memory")
    plain_qml = tmp_path / "plain_point.qml"
    plain.saveNamedStyle(str(plain_qml))
    old_style = ProcessingConfig.getSetting(ProcessingConfig.VECTOR_POINT_STYLE)
    ProcessingConfig.setSettingValue(ProcessingConfig.VECTOR_POINT_STYLE, str(plain_qml))
    out = tmp_path / "series"
    # dated stations: the scene's, at the second and third epochs (cumulative since E0)
    rows = (Path(files[0]).parent / "stations.csv").read_text().splitlines()
    dates = SERIES_DATES.split(",")[1:]
    stations = tmp_path / "stations.csv"
    stations.write_text("\n".join([rows[0] + ",datetime"] + [f"{r},{d}" for r in rows[1:]
                                                              for d in dates]) + "\n")
    context = QgsProcessingContext()
    context.setProject(QgsProject.instance())
    feedback = Recorder()
    try:
        result = processing.runAndLoadResults("dvfgeo:series", {
            "FILES": files, "DATES": SERIES_DATES, "MODE": 2, "OUTPUT": str(out),
            "STATIONS": str(stations)}, context=context, feedback=feedback)
    finally:
        ProcessingConfig.setSettingValue(ProcessingConfig.VECTOR_POINT_STYLE, old_style or "")
    for name in ("series.gpkg", "series.laz", "report.html", "series.json",
                 "compare/compare.json", "compare/stations.png"):
        assert (out / name).is_file(), name
    assert result["REPORT"] == str(out / "report.html")
    assert feedback.progress_values and max(feedback.progress_values) == pytest.approx(100.0)
    project = QgsProject.instance()
    layer = project.mapLayer(result["EPOCHS"])
    lines = project.mapLayer(result["TRAJECTORIES"])
    try:
        assert layer is not None and layer.isValid()
        assert "layername=epochs" in layer.source()
        assert layer.featureCount() > 0
        props = layer.temporalProperties()
        assert props.isActive()
        assert props.mode() == QgsVectorLayerTemporalProperties.ModeFeatureDateTimeInstantFromField
        assert props.startField() == "epoch_time"
        assert lines is not None and lines.isValid() and lines.featureCount() > 0
        assert "layername=trajectories" in lines.source()
    finally:
        project.removeMapLayers([i for i in (result["EPOCHS"], result["TRAJECTORIES"]) if i])


def test_series_style_is_time_enabled(plugin, epochs, tmp_path):
    """series_epochs.qml alone makes a layer time-enabled and colours it by magnitude."""
    from dvf_geo_qgis.algorithms import style_path
    layer = QgsVectorLayer("Point?crs=EPSG:32632&field=epoch_time:datetime&field=magnitude:double"
                           "&field=significant:integer", "e", "memory")
    message, ok = layer.loadNamedStyle(style_path("series_epochs.qml"))
    assert ok, message
    props = layer.temporalProperties()
    assert props.isActive() and props.startField() == "epoch_time"
    assert layer.renderer().type() == "graduatedSymbol"
    assert layer.renderer().classAttribute() == "magnitude"


def test_series_dialog_takes_files(plugin, epochs):
    """In the real dialog, the files parameter's "Add File(s)…" takes arbitrary LAZ files
    (no point cloud layers needed: Debian's QGIS 3.22 cannot make them)."""
    from processing.gui.AlgorithmDialog import AlgorithmDialog
    from qgis.PyQt.QtWidgets import (
        QApplication,
        QDialogButtonBox,
        QFileDialog,
        QLineEdit,
        QPushButton,
        QToolButton,
        QWidget,
    )
    files, _ = epochs
    alg = QgsApplication.processingRegistry().createAlgorithmById("dvfgeo:series")
    dialog = AlgorithmDialog(alg, False, plugin.stub_iface.mainWindow())
    dialog.show()
    try:
        dialog.mainWidget().wrappers["FILES"].wrappedWidget().findChild(QToolButton).click()
        QApplication.processEvents()
        panel = next(w for w in dialog.findChildren(QWidget)
                     if w.metaObject().className() == "QgsProcessingMultipleInputPanelWidget")
        buttons = {b.text(): b for b in panel.findChildren(QPushButton)}

        def pick_files(chooser):
            chooser.setDirectory(str(Path(files[0]).parent))
            chooser.findChild(QLineEdit, "fileNameEdit").setText(
                " ".join(f'"{Path(f).name}"' for f in files))
            chooser.findChild(QDialogButtonBox).button(QDialogButtonBox.Open).click()

        when_shown(QFileDialog, pick_files)
        next(b for t, b in buttons.items() if t.startswith("Add File")).click()  # modal
        buttons["OK"].click()
        QApplication.processEvents()
        params = dialog.createProcessingParameters()
        assert list(params["FILES"]) == files
        assert alg.checkParameterValues(params, QgsProcessingContext()) == (True, "")
    finally:
        dialog.reject()
