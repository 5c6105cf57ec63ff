# SPDX-License-Identifier: GPL-3.0-or-later
"""Processing algorithms of the dvf-geo provider: each one runs the ``dvfgeo`` CLI."""

import json
import os
from pathlib import Path

from qgis.core import (
    Qgis,
    QgsProcessing,
    QgsProcessingAlgorithm,
    QgsProcessingContext,
    QgsProcessingException,
    QgsProcessingLayerPostProcessorInterface,
    QgsProcessingOutputFile,
    QgsProcessingOutputFolder,
    QgsProcessingOutputHtml,
    QgsProcessingOutputString,
    QgsProcessingOutputVectorLayer,
    QgsProcessingParameterBoolean,
    QgsProcessingParameterCrs,
    QgsProcessingParameterEnum,
    QgsProcessingParameterFile,
    QgsProcessingParameterFolderDestination,
    QgsProcessingParameterMultipleLayers,
    QgsProcessingParameterNumber,
    QgsProcessingParameterPointCloudLayer,
    QgsProcessingParameterString,
    QgsVectorLayer,
    QgsVectorLayerTemporalProperties,
)
from qgis.PyQt.QtCore import QCoreApplication
from qgis.PyQt.QtGui import QIcon

from .runner import run_dvfgeo

PLUGIN_DIR = Path(__file__).resolve().parent


def _enum(new_path, old_owner, old_name):
    """An enum value from its QGIS >= 3.36 scoped location, else the old one (3.22)."""
    obj = Qgis
    try:
        for part in new_path.split("."):
            obj = getattr(obj, part)
        return obj
    except AttributeError:
        return getattr(old_owner, old_name)


FILE_BEHAVIOR = _enum("ProcessingFileParameterBehavior.File", QgsProcessingParameterFile, "File")
FOLDER_BEHAVIOR = _enum("ProcessingFileParameterBehavior.Folder", QgsProcessingParameterFile, "Folder")
NUMBER_DOUBLE = _enum("ProcessingNumberParameterType.Double", QgsProcessingParameterNumber, "Double")
NUMBER_INTEGER = _enum("ProcessingNumberParameterType.Integer", QgsProcessingParameterNumber, "Integer")
TYPE_FILE = _enum("ProcessingSourceType.File", QgsProcessing, "TypeFile")
INSTANT_FROM_FIELD = _enum("VectorTemporalMode.FeatureDateTimeInstantFromField",
                           QgsVectorLayerTemporalProperties, "ModeFeatureDateTimeInstantFromField")


def style_path(name):
    """A .qml style shipped with the plugin (or, in the repository, in qgis_plugin/styles)."""
    for folder in (PLUGIN_DIR / "styles", PLUGIN_DIR.parent / "styles"):
        if (folder / name).is_file():
            return str(folder / name)
    return None


def load_vector(context, feedback, path, layer_name, display_name, style=None, output_name=None,
                post_processor=None):
    """Load a GeoPackage layer (with a .qml style) into the project when the algorithm ends;
    ``post_processor`` (a QgsProcessingLayerPostProcessorInterface) runs on it once loaded."""
    layer = QgsVectorLayer(f"{path}|layername={layer_name}", display_name, "ogr")
    if not layer.isValid():
        feedback.reportError(f"Could not open layer {layer_name} of {path}")
        return None
    qml = style_path(style) if style else None
    if qml:
        message, ok = layer.loadNamedStyle(qml)
        if not ok:
            feedback.pushInfo(f"Style {qml} not applied: {message}")
    context.temporaryLayerStore().addMapLayer(layer)
    details = QgsProcessingContext.LayerDetails(display_name, context.project(), output_name or "")
    if post_processor is not None:
        details.setPostProcessor(post_processor)
    context.addLayerToLoadOnCompletion(layer.id(), details)
    return layer


def set_time_instants(layer, field):
    """Make a vector layer time-enabled: each feature an instant, its date-time in ``field``."""
    props = layer.temporalProperties()
    props.setIsActive(True)
    props.setMode(INSTANT_FROM_FIELD)
    props.setStartField(field)


#: Processing holds a layer's post-processor by a C++ pointer only: the Python objects live here.
_POST_PROCESSORS = set()


class TimeInstantsPostProcessor(QgsProcessingLayerPostProcessorInterface):
    """Sets a layer's temporal properties again once Processing has loaded it into the
    project, after any default style of the Processing options was applied over ours (such
    a style replaces the temporal properties the layer object was given)."""

    def __init__(self, field):
        super().__init__()
        self.field = field

    @classmethod
    def create(cls, field):
        processor = cls(field)
        _POST_PROCESSORS.add(processor)
        return processor

    def postProcessLayer(self, layer, context, feedback):
        if isinstance(layer, QgsVectorLayer) and layer.fields().indexOf(self.field) >= 0:
            set_time_instants(layer, self.field)


def load_point_cloud(context, feedback, path, display_name):
    """Try to load a LAZ file as a point cloud layer; log (not fail) when QGIS cannot read it."""
    try:
        from qgis.core import QgsPointCloudLayer
    except ImportError:
        feedback.pushInfo("This QGIS has no point cloud layers; not loading " + path)
        return None
    try:
        layer = QgsPointCloudLayer(path, display_name, "pdal")
    except Exception as e:  # noqa: BLE001 - depends on the QGIS build
        feedback.pushInfo(f"Could not load {path} as a point cloud layer: {e}")
        return None
    if not layer.isValid():
        feedback.pushInfo(f"This QGIS build cannot read {os.path.basename(path)} as a point cloud "
                          "(no PDAL point cloud provider); the GeoPackage layers carry the result")
        return None
    context.temporaryLayerStore().addMapLayer(layer)
    context.addLayerToLoadOnCompletion(
        layer.id(), QgsProcessingContext.LayerDetails(display_name, context.project(), ""))
    return layer


class DvfGeoAlgorithm(QgsProcessingAlgorithm):
    """Shared bits of the dvf-geo algorithms."""

    MODE, MAX_DISPLACEMENT, REGISTRATION_ERROR = "MODE", "MAX_DISPLACEMENT", "REGISTRATION_ERROR"
    CONFIG, WORKERS = "CONFIG", "WORKERS"
    LOAD, OVERWRITE, OUTPUT = "LOAD_LAYERS", "OVERWRITE", "OUTPUT"
    MODES = ("auto", "fusion", "3d", "2d")

    def tr(self, text):
        return QCoreApplication.translate("dvfgeo", text)

    def createInstance(self):
        return type(self)()

    def icon(self):
        return QIcon(str(PLUGIN_DIR / "icon.svg"))

    def groupId(self):
        return ""

    def group(self):
        return ""

    def _optional_path(self, parameters, name, context):
        value = self.parameterAsString(parameters, name, context)
        return value.strip() if value and value.strip() else None

    def add_estimation_parameters(self):
        """Mode, maximum displacement, registration error, configuration file and workers:
        the options every estimate takes (dvfgeo run and dvfgeo series)."""
        self.addParameter(QgsProcessingParameterEnum(
            self.MODE, self.tr("Mode"), options=list(self.MODES), defaultValue=0))
        self.addParameter(QgsProcessingParameterNumber(
            self.MAX_DISPLACEMENT, self.tr("Maximum displacement (m)"), type=NUMBER_DOUBLE,
            optional=True, minValue=0.0))
        self.addParameter(QgsProcessingParameterNumber(
            self.REGISTRATION_ERROR, self.tr("Co-registration error of the epochs (m, 1 sigma)"),
            type=NUMBER_DOUBLE, optional=True, minValue=0.0))
        self.addParameter(QgsProcessingParameterFile(
            self.CONFIG, self.tr("Configuration file (TOML)"), behavior=FILE_BEHAVIOR,
            fileFilter=self.tr("TOML (*.toml);;All files (*.*)"), optional=True))
        self.addParameter(QgsProcessingParameterNumber(
            self.WORKERS, self.tr("Parallel workers (0: none)"), type=NUMBER_INTEGER,
            defaultValue=0, minValue=0))

    def estimation_args(self, parameters, context):
        """The command-line options of :meth:`add_estimation_parameters`' parameters."""
        args = []
        mode = self.MODES[self.parameterAsEnum(parameters, self.MODE, context)]
        if mode != "auto":
            args += ["--mode", mode]
        config = self._optional_path(parameters, self.CONFIG, context)
        if config:
            args += ["--config", config]
        if parameters.get(self.MAX_DISPLACEMENT) not in (None, ""):
            value = self.parameterAsDouble(parameters, self.MAX_DISPLACEMENT, context)
            if value > 0:
                args += ["--max-displacement", repr(value)]
        if parameters.get(self.REGISTRATION_ERROR) not in (None, ""):
            value = self.parameterAsDouble(parameters, self.REGISTRATION_ERROR, context)
            args += ["--registration-error", repr(value)]
        workers = self.parameterAsInt(parameters, self.WORKERS, context)
        if workers > 0:
            args += ["--workers", str(workers)]
        return args

    def add_output_parameters(self, load_label="Load the results into the project"):
        """Load the results, replace existing outputs, and the output folder."""
        self.addParameter(QgsProcessingParameterBoolean(
            self.LOAD, self.tr(load_label), defaultValue=True))
        self.addParameter(QgsProcessingParameterBoolean(
            self.OVERWRITE, self.tr("Replace existing outputs"), defaultValue=False))
        self.addParameter(QgsProcessingParameterFolderDestination(
            self.OUTPUT, self.tr("Output folder")))


POINT_CLOUD_SUFFIXES = (".las", ".laz", ".ply")


def cloud_file(file_value, layer, label):
    """The point cloud file of an epoch: the file given, else the file behind the layer."""
    if file_value:
        return file_value
    if layer is None:
        raise QgsProcessingException(f"{label}: give a point cloud file or a point cloud layer")
    source = layer.source().split("|")[0]
    if not (os.path.isfile(source) and source.lower().endswith(POINT_CLOUD_SUFFIXES)):
        raise QgsProcessingException(
            f"{label}: the layer '{layer.name()}' is not backed by a LAS, LAZ, COPC or PLY file "
            f"({source})")
    return source


ESTIMATION_HELP = (
    "Maximum displacement: the largest displacement expected, in metres (empty: 10 m or "
    "the configuration file's).\n"
    "Co-registration error: the error of the epochs' registration (m, 1 sigma per axis; "
    "empty: 0), added to every vector's uncertainty.\n"
    "Configuration file: an optional TOML file (see dvf_geo.config).\n"
    "Parallel workers: 0 runs the tiles one after the other; N runs them on a local "
    "Dask cluster of N worker processes (large epochs, best as COPC files).")


class EstimateAlgorithm(DvfGeoAlgorithm):
    SOURCE, TARGET = "SOURCE", "TARGET"
    SOURCE_LAYER, TARGET_LAYER = "SOURCE_LAYER", "TARGET_LAYER"
    SOURCE_IMAGES, SOURCE_CAMERAS = "SOURCE_IMAGES", "SOURCE_CAMERAS"
    TARGET_IMAGES, TARGET_CAMERAS = "TARGET_IMAGES", "TARGET_CAMERAS"
    REPORT = "REPORT"

    def name(self):
        return "estimate"

    def displayName(self):
        return self.tr("Estimate displacement field")

    def shortHelpString(self):
        return self.tr(
            "Estimates the dense 3D displacement field from the epoch 1 (source) point cloud to "
            "the epoch 2 (target) one with dvf-geo (runs the dvfgeo command line).\n\n"
            "Point clouds: LAS, LAZ, COPC or PLY files in a projected CRS, or point cloud "
            "layers backed by such files (QGIS builds with PDAL).\n"
            "Images (optional): for each epoch a folder of camera images and a folder with the "
            "COLMAP text model (cameras.txt, images.txt) of those images.\n"
            "Mode: auto (fusion when images are given, else 3d), fusion (point descriptors and "
            "image matches), 3d (point descriptors only) or 2d (image matches lifted to 3D).\n"
            + ESTIMATION_HELP + "\n\n"
            "The output folder receives displacements.laz, displacements.gpkg (layers "
            "'displacements', 'arrows' and 'normal_distances'), run.json and, unless "
            "disabled, report.html. The GeoPackage layers are loaded with their styles; the "
            "LAZ is loaded as a point cloud layer when this QGIS build can read it.")

    def initAlgorithm(self, config=None):
        pc_filter = self.tr("Point clouds (*.las *.laz *.copc.laz *.ply);;All files (*.*)")
        for file_name, layer_name, epoch in ((self.SOURCE, self.SOURCE_LAYER, "Epoch 1 (source)"),
                                             (self.TARGET, self.TARGET_LAYER, "Epoch 2 (target)")):
            self.addParameter(QgsProcessingParameterFile(
                file_name, self.tr(f"{epoch} point cloud file"), behavior=FILE_BEHAVIOR,
                fileFilter=pc_filter, optional=True))
            self.addParameter(QgsProcessingParameterPointCloudLayer(
                layer_name, self.tr(f"{epoch} point cloud layer (if no file is given)"),
                optional=True))
        for name, label in ((self.SOURCE_IMAGES, "Epoch 1 image folder"),
                            (self.SOURCE_CAMERAS, "Epoch 1 camera model folder (COLMAP text)"),
                            (self.TARGET_IMAGES, "Epoch 2 image folder"),
                            (self.TARGET_CAMERAS, "Epoch 2 camera model folder (COLMAP text)")):
            self.addParameter(QgsProcessingParameterFile(
                name, self.tr(label), behavior=FOLDER_BEHAVIOR, optional=True))
        self.add_estimation_parameters()
        self.addParameter(QgsProcessingParameterBoolean(
            self.REPORT, self.tr("Write the HTML report"), defaultValue=True))
        self.add_output_parameters()
        self.addOutput(QgsProcessingOutputFile("DISPLACEMENTS_LAZ", self.tr("Displacements (LAZ)")))
        self.addOutput(QgsProcessingOutputFile("DISPLACEMENTS_GPKG", self.tr("Displacements (GeoPackage)")))
        self.addOutput(QgsProcessingOutputFile("RUN_JSON", self.tr("Run information (run.json)")))
        self.addOutput(QgsProcessingOutputHtml("REPORT_HTML", self.tr("Report")))

    def processAlgorithm(self, parameters, context, feedback):
        out = self.parameterAsString(parameters, self.OUTPUT, context)
        clouds = [cloud_file(self._optional_path(parameters, f, context),
                             self.parameterAsPointCloudLayer(parameters, lay, context), label)
                  for f, lay, label in ((self.SOURCE, self.SOURCE_LAYER, "Epoch 1"),
                                        (self.TARGET, self.TARGET_LAYER, "Epoch 2"))]
        args = ["run", "--source", clouds[0], "--target", clouds[1], "--out", out]
        args += self.estimation_args(parameters, context)
        for name, flag in ((self.SOURCE_IMAGES, "--source-images"),
                           (self.SOURCE_CAMERAS, "--source-cameras"),
                           (self.TARGET_IMAGES, "--target-images"),
                           (self.TARGET_CAMERAS, "--target-cameras")):
            value = self._optional_path(parameters, name, context)
            if value:
                args += [flag, value]
        overwrite = self.parameterAsBoolean(parameters, self.OVERWRITE, context)
        if overwrite:
            args.append("--overwrite")
        write_report = self.parameterAsBoolean(parameters, self.REPORT, context)

        run_dvfgeo(args, feedback, (0.0, 90.0 if write_report else 100.0))
        outdir = Path(out)
        results = {self.OUTPUT: out,
                   "DISPLACEMENTS_LAZ": str(outdir / "displacements.laz"),
                   "DISPLACEMENTS_GPKG": str(outdir / "displacements.gpkg"),
                   "RUN_JSON": str(outdir / "run.json"),
                   "REPORT_HTML": None}
        if write_report and not feedback.isCanceled():
            feedback.pushInfo(self.tr("Writing the report"))
            report_args = ["report", out] + (["--overwrite"] if overwrite else [])
            run_dvfgeo(report_args, feedback, (90.0, 100.0))
            results["REPORT_HTML"] = str(outdir / "report.html")
        if self.parameterAsBoolean(parameters, self.LOAD, context):
            gpkg = results["DISPLACEMENTS_GPKG"]
            load_vector(context, feedback, gpkg, "displacements", "dvf-geo displacements",
                        "displacements.qml")
            load_vector(context, feedback, gpkg, "arrows", "dvf-geo arrows", "arrows.qml")
            load_vector(context, feedback, gpkg, "normal_distances", "dvf-geo normal distances",
                        "normal_distances.qml")
            load_point_cloud(context, feedback, results["DISPLACEMENTS_LAZ"],
                             "dvf-geo displacements (LAZ)")
        return results


class CompareAlgorithm(DvfGeoAlgorithm):
    DVF, STATIONS, RADIUS, COLUMNS, STATIONS_CRS = "DVF", "STATIONS", "RADIUS", "COLUMNS", "STATIONS_CRS"

    def name(self):
        return "compare"

    def displayName(self):
        return self.tr("Compare with stations")

    def shortHelpString(self):
        return self.tr(
            "Compares a displacement field (displacements.laz of an Estimate run) with GNSS or "
            "total-station check points (runs dvfgeo compare).\n\n"
            "Stations: a CSV file with the columns name,x,y,z,dx,dy,dz (other columns are kept); "
            "other header names can be mapped with 'Column names', e.g. name=ID,x=E,y=N.\n"
            "Radius: the estimates within this distance (m) of a station are averaged.\n"
            "Stations CRS: when the stations are in another CRS than the field, they are "
            "reprojected.\n\n"
            "The output folder receives stations.csv, stations.gpkg (layer 'stations', loaded "
            "into the project) and compare.json.")

    def initAlgorithm(self, config=None):
        self.addParameter(QgsProcessingParameterFile(
            self.DVF, self.tr("Displacement field (displacements.laz)"), behavior=FILE_BEHAVIOR,
            fileFilter=self.tr("LAZ/LAS (*.laz *.las);;All files (*.*)")))
        self.addParameter(QgsProcessingParameterFile(
            self.STATIONS, self.tr("Stations (CSV)"), behavior=FILE_BEHAVIOR,
            fileFilter=self.tr("CSV (*.csv *.txt);;All files (*.*)")))
        self.addParameter(QgsProcessingParameterNumber(
            self.RADIUS, self.tr("Radius (m)"), type=NUMBER_DOUBLE, defaultValue=15.0,
            minValue=0.001))
        self.addParameter(QgsProcessingParameterString(
            self.COLUMNS, self.tr("Column names (FIELD=HEADER,...)"), optional=True))
        self.addParameter(QgsProcessingParameterCrs(
            self.STATIONS_CRS, self.tr("Stations CRS (if not the field's)"), optional=True))
        self.add_output_parameters("Load the stations layer into the project")
        self.addOutput(QgsProcessingOutputFile("STATIONS_CSV", self.tr("Stations table (CSV)")))
        self.addOutput(QgsProcessingOutputFile("STATIONS_GPKG", self.tr("Stations (GeoPackage)")))
        self.addOutput(QgsProcessingOutputFile("COMPARE_JSON", self.tr("Summary (compare.json)")))

    def processAlgorithm(self, parameters, context, feedback):
        out = self.parameterAsString(parameters, self.OUTPUT, context)
        args = ["compare", "--dvf", self.parameterAsFile(parameters, self.DVF, context),
                "--stations", self.parameterAsFile(parameters, self.STATIONS, context),
                "--out", out,
                "--radius", repr(self.parameterAsDouble(parameters, self.RADIUS, context))]
        columns = self._optional_path(parameters, self.COLUMNS, context)
        if columns:
            args += ["--columns", columns]
        crs = self.parameterAsCrs(parameters, self.STATIONS_CRS, context)
        if crs is not None and crs.isValid():
            args += ["--stations-crs", crs.authid() or crs.toWkt()]
        if self.parameterAsBoolean(parameters, self.OVERWRITE, context):
            args.append("--overwrite")
        run_dvfgeo(args, feedback)
        outdir = Path(out)
        results = {self.OUTPUT: out, "STATIONS_CSV": str(outdir / "stations.csv"),
                   "STATIONS_GPKG": str(outdir / "stations.gpkg"),
                   "COMPARE_JSON": str(outdir / "compare.json")}
        if self.parameterAsBoolean(parameters, self.LOAD, context):
            load_vector(context, feedback, results["STATIONS_GPKG"], "stations", "dvf-geo stations")
        return results


class PdalPipelineAlgorithm(DvfGeoAlgorithm):
    PIPELINE, SETS, OVERWRITE = "PIPELINE", "SETS", "OVERWRITE"

    def name(self):
        return "pdalpipeline"

    def displayName(self):
        return self.tr("Run a PDAL pipeline")

    def shortHelpString(self):
        return self.tr(
            "Runs a PDAL pipeline JSON file (e.g. one of pdal_pipelines/*.json) with dvfgeo pdal "
            "run: with PDAL's Python bindings when installed, else with dvf-geo's built-in "
            "readers and writers.\n\n"
            "Overrides: options to replace, PDAL's way, one per line, e.g. "
            "readers.las.filename=in.laz or stage.TAG.option=value.")

    def initAlgorithm(self, config=None):
        self.addParameter(QgsProcessingParameterFile(
            self.PIPELINE, self.tr("Pipeline (JSON)"), behavior=FILE_BEHAVIOR,
            fileFilter=self.tr("PDAL pipeline (*.json);;All files (*.*)")))
        self.addParameter(QgsProcessingParameterString(
            self.SETS, self.tr("Overrides (STAGE.OPTION=VALUE, one per line)"), multiLine=True,
            optional=True))
        self.addParameter(QgsProcessingParameterBoolean(
            self.OVERWRITE, self.tr("Replace existing outputs"), defaultValue=False))
        self.addOutput(QgsProcessingOutputString("RESULT", self.tr("Result (JSON)")))

    def processAlgorithm(self, parameters, context, feedback):
        args = ["pdal", "run", self.parameterAsFile(parameters, self.PIPELINE, context)]
        sets = self.parameterAsString(parameters, self.SETS, context) or ""
        for item in sets.splitlines():
            if item.strip():
                args += ["--set", item.strip()]
        if self.parameterAsBoolean(parameters, self.OVERWRITE, context):
            args.append("--overwrite")
        return {"RESULT": json.dumps(run_dvfgeo(args, feedback))}


class SimulateAlgorithm(DvfGeoAlgorithm):
    PRESET, SEED, POSE_ERROR, OVERWRITE, OUTPUT = "PRESET", "SEED", "POSE_ERROR_PX", "OVERWRITE", "OUTPUT"
    PRESETS = ("small", "medium", "large", "random")

    def name(self):
        return "simulate"

    def displayName(self):
        return self.tr("Simulate a demo scene")

    def shortHelpString(self):
        return self.tr(
            "Generates a simulated two-epoch TLS scene (a landslide) with camera images and "
            "ground truth, to try the other algorithms (runs dvfgeo simulate).\n\n"
            "Preset: scene size (source points: small 150k, medium 500k, large 2.2M), or "
            "random: every seed draws a different slope (resolution, scanner, terrain, slide, "
            "blocks, boulders, vegetation; 80k-400k points).\n"
            "Seed: random seed. Pose error: error of the written camera poses, in pixels.\n\n"
            "The output folder receives source.laz, target.laz, truth.laz, stations.csv, "
            "scene.json and the images/ and cameras/ folders of both epochs.")

    def initAlgorithm(self, config=None):
        self.addParameter(QgsProcessingParameterEnum(
            self.PRESET, self.tr("Preset"), options=list(self.PRESETS), defaultValue=0))
        self.addParameter(QgsProcessingParameterNumber(
            self.SEED, self.tr("Random seed"), type=NUMBER_INTEGER, defaultValue=0))
        self.addParameter(QgsProcessingParameterNumber(
            self.POSE_ERROR, self.tr("Camera pose error (pixels)"), type=NUMBER_DOUBLE,
            defaultValue=2.0, minValue=0.0))
        self.addParameter(QgsProcessingParameterBoolean(
            self.OVERWRITE, self.tr("Replace existing outputs"), defaultValue=False))
        self.addParameter(QgsProcessingParameterFolderDestination(
            self.OUTPUT, self.tr("Output folder")))
        for key, label in (("SOURCE", "Epoch 1 point cloud"), ("TARGET", "Epoch 2 point cloud"),
                           ("TRUTH", "Ground truth"), ("STATIONS_CSV", "Stations (CSV)")):
            self.addOutput(QgsProcessingOutputFile(key, self.tr(label)))
        for key, label in (("SOURCE_IMAGES", "Epoch 1 images"), ("SOURCE_CAMERAS", "Epoch 1 cameras"),
                           ("TARGET_IMAGES", "Epoch 2 images"), ("TARGET_CAMERAS", "Epoch 2 cameras")):
            self.addOutput(QgsProcessingOutputFolder(key, self.tr(label)))

    def processAlgorithm(self, parameters, context, feedback):
        out = self.parameterAsString(parameters, self.OUTPUT, context)
        args = ["simulate", out,
                "--preset", self.PRESETS[self.parameterAsEnum(parameters, self.PRESET, context)],
                "--seed", str(self.parameterAsInt(parameters, self.SEED, context)),
                "--pose-error-px", repr(self.parameterAsDouble(parameters, self.POSE_ERROR, context))]
        if self.parameterAsBoolean(parameters, self.OVERWRITE, context):
            args.append("--overwrite")
        run_dvfgeo(args, feedback)
        o = Path(out)
        return {self.OUTPUT: out, "SOURCE": str(o / "source.laz"), "TARGET": str(o / "target.laz"),
                "TRUTH": str(o / "truth.laz"), "STATIONS_CSV": str(o / "stations.csv"),
                "SOURCE_IMAGES": str(o / "images" / "source"),
                "SOURCE_CAMERAS": str(o / "cameras" / "source"),
                "TARGET_IMAGES": str(o / "images" / "target"),
                "TARGET_CAMERAS": str(o / "cameras" / "target")}


class SeriesAlgorithm(DvfGeoAlgorithm):
    MANIFEST, FILES, DATES, STATIONS = "MANIFEST", "FILES", "DATES", "STATIONS"
    EPOCHS, TRAJECTORIES, REPORT = "EPOCHS", "TRAJECTORIES", "REPORT"

    def name(self):
        return "series"

    def displayName(self):
        return self.tr("Displacement time series")

    def shortHelpString(self):
        return self.tr(
            "Estimates the displacement history of three or more epochs (runs dvfgeo series): "
            "the reference epoch E0 to every later epoch and each epoch to the next, adjusted "
            "per point into cumulative displacements, velocities and a closure test.\n\n"
            "Epochs: either a manifest (epochs.csv with the header file,datetime and optionally "
            "images,cameras folders; one row per epoch, ISO 8601 date-times, paths relative to "
            "the manifest's folder) or the point cloud files (LAS, LAZ, COPC or PLY), in date "
            "order, with optional dates (comma-separated ISO 8601 date-times, one per file; "
            "empty: one day apart, velocities per epoch step). Give one of the two.\n"
            "Stations (optional): a CSV of GNSS / total-station check points with a datetime "
            "column, one row per station and epoch, dx,dy,dz cumulative since E0; compared per "
            "epoch into the output's compare/ folder and drawn in the report.\n"
            "Mode: auto (fusion for the pairs whose epochs both have images, else 3d), fusion, "
            "3d or 2d.\n"
            + ESTIMATION_HELP + "\n\n"
            "The output folder receives series.laz, series.gpkg, report.html and series.json "
            "(finished pairs in pairs/ are not recomputed when the same series runs again). "
            "The GeoPackage's 'epochs' layer (one point per thinned point and epoch) is loaded "
            "time-enabled on its epoch_time field: play it with the Temporal Controller. The "
            "'trajectories' layer holds each point's path through the epochs.")

    def initAlgorithm(self, config=None):
        self.addParameter(QgsProcessingParameterFile(
            self.MANIFEST, self.tr("Manifest (epochs.csv: file,datetime[,images,cameras])"),
            behavior=FILE_BEHAVIOR, fileFilter=self.tr("CSV (*.csv *.txt);;All files (*.*)"),
            optional=True))
        self.addParameter(QgsProcessingParameterMultipleLayers(
            self.FILES, self.tr("Point cloud files, in date order (if no manifest is given)"),
            layerType=TYPE_FILE, optional=True))
        self.addParameter(QgsProcessingParameterString(
            self.DATES, self.tr("Dates of the files (D0,D1,..., ISO 8601; empty: one day apart)"),
            optional=True))
        self.addParameter(QgsProcessingParameterFile(
            self.STATIONS, self.tr("Dated stations CSV (name,x,y,z,dx,dy,dz,datetime)"),
            behavior=FILE_BEHAVIOR, fileFilter=self.tr("CSV (*.csv *.txt);;All files (*.*)"),
            optional=True))
        self.add_estimation_parameters()
        self.add_output_parameters()
        self.addOutput(QgsProcessingOutputVectorLayer(self.EPOCHS, self.tr("Epochs (time-enabled)")))
        self.addOutput(QgsProcessingOutputVectorLayer(self.TRAJECTORIES, self.tr("Trajectories")))
        self.addOutput(QgsProcessingOutputHtml(self.REPORT, self.tr("Report")))

    def epoch_args(self, parameters, context):
        """``--manifest FILE`` or the files (and ``--dates``); exactly one of the two."""
        manifest = self._optional_path(parameters, self.MANIFEST, context)
        files = [f for f in (self.parameterAsFileList(parameters, self.FILES, context) or [])
                 if f and f.strip()]
        dates = self._optional_path(parameters, self.DATES, context)
        if manifest and files:
            raise QgsProcessingException(
                "Give the epochs as a manifest or as point cloud files, not both")
        if not manifest and not files:
            raise QgsProcessingException(
                "Give the epochs: a manifest (epochs.csv) or the point cloud files")
        if manifest:
            if dates:
                raise QgsProcessingException(
                    "The dates go with the point cloud files; a manifest has its own date-times")
            return ["--manifest", manifest]
        return files + (["--dates", dates] if dates else [])

    def checkParameterValues(self, parameters, context):
        try:
            self.epoch_args(parameters, context)
        except QgsProcessingException as e:
            return False, str(e)
        return super().checkParameterValues(parameters, context)

    def processAlgorithm(self, parameters, context, feedback):
        out = self.parameterAsString(parameters, self.OUTPUT, context)
        args = (["series"] + self.epoch_args(parameters, context) + ["--out", out]
                + self.estimation_args(parameters, context))
        stations = self._optional_path(parameters, self.STATIONS, context)
        if stations:
            args += ["--stations", stations]
        if self.parameterAsBoolean(parameters, self.OVERWRITE, context):
            args.append("--overwrite")
        run_dvfgeo(args, feedback)
        outdir = Path(out)
        gpkg = str(outdir / "series.gpkg")
        results = {self.OUTPUT: out, self.EPOCHS: None, self.TRAJECTORIES: None,
                   self.REPORT: str(outdir / "report.html")}
        if self.parameterAsBoolean(parameters, self.LOAD, context):
            epochs = load_vector(context, feedback, gpkg, "epochs", "dvf-geo series epochs",
                                 "series_epochs.qml", self.EPOCHS,
                                 TimeInstantsPostProcessor.create("epoch_time"))
            if epochs is not None:
                set_time_instants(epochs, "epoch_time")
                results[self.EPOCHS] = epochs.id()
            lines = load_vector(context, feedback, gpkg, "trajectories",
                                "dvf-geo series trajectories", "series_trajectories.qml",
                                self.TRAJECTORIES)
            if lines is not None:
                results[self.TRAJECTORIES] = lines.id()
        else:
            results[self.EPOCHS] = f"{gpkg}|layername=epochs"
            results[self.TRAJECTORIES] = f"{gpkg}|layername=trajectories"
        return results


ALGORITHMS = (EstimateAlgorithm, CompareAlgorithm, PdalPipelineAlgorithm, SimulateAlgorithm,
              SeriesAlgorithm)
