"""The ``dvfgeo`` command line (click); subcommands share option definitions."""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import warnings
from functools import wraps

import click

from . import __version__
from .errors import DvfGeoError

# ---------------------------------------------------------------- shared options


def overwrite_option(f):
    """``--overwrite``: replace existing outputs."""
    return click.option("--overwrite", is_flag=True, help="Replace existing outputs.")(f)


def progress_options(f):
    """``--quiet`` and ``--progress``; passes a ``progress`` reporter to the command."""
    @click.option("--quiet", "-q", is_flag=True, help="Print nothing but errors and results.")
    @click.option("--progress", "progress_mode", type=click.Choice(["bar", "json", "none"]),
                  default=None, help="Progress display on stderr (json: one JSON object per "
                  "line, for scripts and the QGIS plugin). Default: bar on a terminal.")
    @wraps(f)
    def wrapper(*args, quiet: bool, progress_mode: str | None, **kwargs):
        from .progress import Progress

        mode = progress_mode or ("none" if quiet or not sys.stderr.isatty() else "bar")
        return f(*args, progress=Progress(mode), quiet=quiet, **kwargs)
    return wrapper


def dvf_option(f):
    """``--dvf``: a displacement file written by ``dvfgeo run``."""
    return click.option("--dvf", required=True, type=click.Path(dir_okay=False),
                        help="Displacement file (displacements.laz).")(f)


def max_displacement_option(f):
    """``--max-displacement``: the largest displacement looked for."""
    return click.option("--max-displacement", type=click.FloatRange(min=0, min_open=True),
                        default=None, help="Largest expected displacement (m; default 10 or "
                        "the configuration file's).")(f)


class _Metres(click.ParamType):
    """A finite length in metres, >= 0."""

    name = "METRES"

    def convert(self, value, param, ctx):
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(x) or x < 0:
            self.fail(f"{value!r} is not a finite number >= 0", param, ctx)
        return x


def registration_error_option(f):
    """``--registration-error``: the co-registration error of the epochs (1σ per axis)."""
    return click.option("--registration-error", type=_Metres(), default=None,
                        help="Co-registration error of the two epochs (m, 1σ per axis; "
                        "default 0), added to every vector's and normal distance's "
                        "uncertainty.")(f)


class _Workers(click.ParamType):
    """A number of workers (>= 1) or ``auto`` (one per core)."""

    name = "N|auto"

    def convert(self, value, param, ctx):
        if isinstance(value, int):
            return value
        if str(value).lower() == "auto":
            return os.cpu_count() or 1
        try:
            n = int(value)
        except ValueError:
            self.fail(f"{value!r} is not a whole number or 'auto'", param, ctx)
        if n < 1:
            self.fail("needs at least 1 worker", param, ctx)
        return n


def execution_options(f):
    """``--workers``, ``--scheduler``, ``--memory``, ``--worker-memory``: where the tiles run."""
    @click.option("--workers", type=_Workers(), default=None,
                  help="Run the tile pairs (series: the epoch pairs) on a local Dask "
                  "cluster of N worker processes ('auto': one per core). Default: in this "
                  "process.")
    @click.option("--scheduler", metavar="ADDRESS",
                  help="Run the tile pairs (series: the epoch pairs) on an existing Dask "
                  "cluster (e.g. tcp://host:8786); its workers need dvf-geo, the inputs and "
                  "OUT on shared storage.")
    @click.option("--memory", default="auto", show_default=True, metavar="SIZE",
                  help="Memory budget of the run, all processes together (e.g. 8GB; auto: "
                  "75 % of the machine's). Each tile's need is estimated first: fewer "
                  "workers run where the budget holds fewer, and a tile that needs more "
                  "stops the run before any work.")
    @click.option("--worker-memory", default="auto", show_default=True, metavar="SIZE",
                  help="Memory limit of each local worker (e.g. 4GB; auto: the budget / "
                  "workers).")
    @wraps(f)
    def wrapper(*args, workers, scheduler, **kwargs):
        if workers is not None and scheduler is not None:
            raise click.UsageError("give --workers or --scheduler, not both")
        return f(*args, workers=workers, scheduler=scheduler, **kwargs)
    return wrapper


# ---------------------------------------------------------------- the group


def _interrupt(signum, frame):
    raise KeyboardInterrupt


class _Group(click.Group):
    """Turns dvf-geo errors into one line on stderr and a non-zero exit."""

    def invoke(self, ctx):
        debug = bool(os.environ.get("DVFGEO_DEBUG"))
        # SIGTERM (the QGIS plugin's Cancel, a batch system) unwinds like Ctrl-C, so local
        # Dask workers are shut down and temporary files removed
        signal.signal(signal.SIGTERM, _interrupt)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("default")
                warnings.formatwarning = lambda m, c, *a, **k: f"dvfgeo: warning: {m}\n"
                return super().invoke(ctx)
        except DvfGeoError as exc:
            if debug:
                raise
            click.echo(f"dvfgeo: error: {exc}", err=True)
            sys.exit(exc.exit_code)
        except (click.exceptions.Exit, click.ClickException, click.Abort):
            raise
        except KeyboardInterrupt:
            click.echo("dvfgeo: interrupted", err=True)
            sys.exit(130)
        except Exception as exc:  # an internal error: still one line unless debugging
            if debug:
                raise
            text = " ".join(str(exc).split())
            click.echo(f"dvfgeo: internal error: {type(exc).__name__}: {text} "
                       "(set DVFGEO_DEBUG=1 for the traceback)", err=True)
            sys.exit(3)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="dvfgeo")
def main() -> None:
    """dvf-geo: dense 3D displacement fields from two epochs of TLS scans and images."""


@main.command()
@click.argument("out", type=click.Path(file_okay=False))
@click.option("--preset", type=click.Choice(["small", "medium", "large", "random"]),
              default="small", show_default=True,
              help="Scene size (source points: 150k, 500k, 2.2M), or random: a different "
                   "scene for every seed (docs/simulator.md).")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option("--pose-error-px", type=click.FloatRange(min=0), default=2.0, show_default=True,
              help="Error of the written camera poses, in pixels.")
@click.option("--no-images", is_flag=True, help="Point clouds, truth and stations only.")
@click.option("--n-epochs", type=int, default=2, show_default=True,
              help="Number of epochs; 3 or more: a series whose motions evolve in time "
                   "(epochs/, truth/, epochs.csv; docs/simulator.md).")
@overwrite_option
@progress_options
def simulate(out, preset, seed, pose_error_px, no_images, n_epochs, overwrite, progress, quiet):
    """Generate a simulated TLS scene (two or more epochs) with images and ground truth in OUT."""
    from .simulate import simulate as _simulate

    info = _simulate(out, preset, seed, pose_error_px, overwrite, progress, not no_images,
                     n_epochs)
    if not quiet:
        click.echo(f"{out}: {info['points']['source']} source and {info['points']['target']} "
                   f"target points, {info['images_per_epoch']} images per epoch, "
                   f"mean resolution {info['mean_resolution_m']:.3f} m, "
                   f"{info['timings_s']['total']:.1f} s")


@main.command()
@dvf_option
@click.option("--truth", required=True, type=click.Path(file_okay=False),
              help="Folder of a simulated scene (dvfgeo simulate).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False),
              help="Also write the scores to this JSON file.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False),
              help="Also draw the calibration curve of the uncertainties (PNG).")
def evaluate(dvf, truth, json_path, plot_path):
    """Score a displacement field against a simulated scene's ground truth."""
    from .atomic import write_json
    from .errors import InputError
    from .products.evaluate import evaluate as _evaluate, format_table, plot_calibration

    report = _evaluate(dvf, truth)
    click.echo(format_table(report))
    if json_path:
        write_json(json_path, report)
    if plot_path:
        if "calibration_curve" not in report:
            raise InputError("has no uncertainty dimensions to draw a calibration curve of", dvf)
        plot_calibration(report, plot_path)


@main.command()
@click.option("--dvf", "dvf", required=True, multiple=True, type=click.Path(dir_okay=False),
              help="Displacement file (displacements.laz); repeat for a time series (one "
              "combined table with a run column).")
@click.option("--stations", required=True, type=click.Path(dir_okay=False),
              help="Stations CSV: name,x,y,z,dx,dy,dz (+ any columns, kept).")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--radius", type=click.FloatRange(min=0, min_open=True), default=15.0,
              show_default=True, help="Radius (m) of the mean of the estimates per station.")
@click.option("--columns", multiple=True, metavar="FIELD=HEADER,...",
              help="Header names of the contract's fields in the file, e.g. name=ID,x=E,y=N.")
@click.option("--stations-crs", metavar="CRS",
              help="CRS of the stations (e.g. EPSG:2056); reprojected to the field's CRS.")
@click.option("--station-radius", multiple=True, metavar="NAME=METRES",
              help="Radius of one station (repeatable), e.g. T5=2.5.")
@overwrite_option
@progress_options
def compare(dvf, stations, out, radius, columns, stations_crs, station_radius, overwrite,
            progress, quiet):
    """Compare displacement fields with GNSS / total-station check points."""
    from .products.compare import (
        compare as _compare,
        format_table,
        parse_columns,
        parse_station_radius,
    )

    report = _compare(list(dvf), stations, out, radius, parse_columns(columns), stations_crs,
                      parse_station_radius(station_radius), overwrite, progress.log, progress)
    if not quiet:
        click.echo(format_table(report))


@main.command()
@click.option("--source", required=True, type=click.Path(dir_okay=False),
              help="Epoch 1 point cloud (LAS/LAZ/COPC/PLY).")
@click.option("--target", required=True, type=click.Path(dir_okay=False),
              help="Epoch 2 point cloud.")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--mode", type=click.Choice(["fusion", "3d", "2d"]), default=None,
              help="Coarse matches from 3D point descriptors, image matches lifted to 3D, or "
              "both (default: fusion when images are given, else 3d).")
@click.option("--source-images", type=click.Path(file_okay=False),
              help="Folder of epoch 1's camera images.")
@click.option("--source-cameras", type=click.Path(file_okay=False),
              help="COLMAP text model (cameras.txt, images.txt) of epoch 1's images.")
@click.option("--target-images", type=click.Path(file_okay=False),
              help="Folder of epoch 2's camera images.")
@click.option("--target-cameras", type=click.Path(file_okay=False),
              help="COLMAP text model of epoch 2's images.")
@click.option("--method", type=click.Choice(["dvf", "c2c", "m3c2", "piecewise-icp"]),
              default="dvf", show_default=True,
              help="dvf: the fusion method's engine; baselines: c2c (nearest target point), "
              "m3c2 (py4dgeo, distance along the normal as a vector), piecewise-icp (one ICP "
              "per uniform tile).")
@click.option("--config", "config_path", type=click.Path(dir_okay=False),
              help="TOML configuration file (see dvf_geo.config).")
@execution_options
@click.option("--copc", is_flag=True, help="Also write displacements.copc.laz, a COPC copy "
              "of the field (streamed from displacements.laz).")
@click.option("--check", type=click.Choice(["backward"]), default=None,
              help="An independent self-check: also estimate target to source and mark the "
              "vectors whose round trip closes within their 95 % region (DVFConsistent; "
              "about twice the run time).")
@max_displacement_option
@registration_error_option
@overwrite_option
@progress_options
def run(source, target, out, mode, source_images, source_cameras, target_images,
        target_cameras, method, config_path, workers, scheduler, memory, worker_memory, copc,
        check,
        max_displacement, registration_error, overwrite, progress, quiet):
    """Estimate the displacement field from SOURCE to TARGET.

    Tile pairs are independent: an interrupted run started again with the same inputs and
    OUT resumes without recomputing finished tiles.
    """
    from .config import load_config
    from .workflow.run import run as _run

    cfg = load_config(config_path, max_displacement=max_displacement, mode=mode,
                      registration_error=registration_error, check=check)
    info = _run(source, target, out, cfg, method, overwrite, progress, progress.log,
                source_images, source_cameras, target_images, target_cameras, workers,
                scheduler, worker_memory, copc, memory)
    if not quiet:
        click.echo(json.dumps({k: info[k] for k in ("method", "mode", "counts", "coverage")}
                              | {"total_s": info["timings_s"]["total"]}))


@main.command()
@click.argument("epochs", nargs=-1, type=click.Path(dir_okay=False))
@click.option("--manifest", type=click.Path(dir_okay=False),
              help="epochs.csv: file,datetime[,images,cameras], one row per epoch (instead "
              "of EPOCHS).")
@click.option("--dates", metavar="D0,D1,...",
              help="ISO 8601 date-times of EPOCHS (default: one day apart; velocities per "
              "epoch step).")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--mode", type=click.Choice(["fusion", "3d", "2d"]), default=None,
              help="As in run (default: fusion for pairs whose epochs both have images).")
@click.option("--config", "config_path", type=click.Path(dir_okay=False),
              help="TOML configuration file (see dvf_geo.config), used by every pair.")
@click.option("--stations", type=click.Path(dir_okay=False),
              help="Dated stations CSV (name,x,y,z,dx,dy,dz,datetime; dx.. cumulative since "
              "E0): compared per epoch into OUT/compare and drawn in the report.")
@execution_options
@max_displacement_option
@registration_error_option
@overwrite_option
@progress_options
def series(epochs, manifest, dates, out, mode, config_path, stations, workers, scheduler,
           memory, worker_memory, max_displacement, registration_error, overwrite, progress,
           quiet):
    """Estimate the displacement history of EPOCHS (in date order; E0 the reference).

    Runs E0 to every later epoch and each epoch to the next (OUT/pairs/, each resumable:
    finished pairs are not recomputed), then adjusts every point's cumulative
    displacement, velocity and acceleration and tests the closure of direct against
    chained estimates (series.laz, series.gpkg, report.html, series.json).
    """
    from .config import load_config
    from .workflow.series import series as _series
    from .workflow.series_inputs import read_manifest, series_from_args

    if bool(manifest) == bool(epochs):
        raise click.UsageError("give the epochs' files or --manifest, not both or neither")
    if manifest and dates:
        raise click.UsageError("--dates goes with EPOCHS; a manifest has its own date-times")
    spec = read_manifest(manifest) if manifest else series_from_args(list(epochs), dates)
    cfg = load_config(config_path, max_displacement=max_displacement, mode=mode,
                      registration_error=registration_error)
    info = _series(spec, out, cfg, overwrite, progress, progress.log, workers, scheduler,
                   worker_memory, memory, stations)
    if not quiet:
        click.echo(json.dumps({"epochs": len(info["epochs"]),
                               "pairs_computed": info["pairs_computed"],
                               "closure": info["counts"]["closure"],
                               "total_s": info["timings_s"]["total"]}))


@main.command()
@click.argument("source", type=click.Path(dir_okay=False))
@click.argument("out", type=click.Path(dir_okay=False))
@overwrite_option
@progress_options
def prepare(source, out, overwrite, progress, quiet):
    """Convert a LAS/LAZ/PLY file to COPC (OUT.copc.laz) for bounded reads per tile.

    LAS/LAZ files are streamed (memory: about 2M points at a time, whatever the file's size);
    PLY files are read whole. Every dimension is kept, extra-bytes dimensions included.
    """
    from .io.copc import prepare_copc

    info = prepare_copc(source, out, overwrite, progress)
    if not quiet:
        click.echo(json.dumps(info))


@main.command()
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("--compare", "compare_dir", type=click.Path(file_okay=False),
              help="Folder of a dvfgeo compare result (compare.json): adds the stations "
              "figure and table.")
@click.option("--truth", "truth_dir", type=click.Path(file_okay=False),
              help="Folder of a dvfgeo simulate scene: adds the scores against its truth "
              "and the calibration plot.")
@click.option("--out", type=click.Path(dir_okay=False),
              help="HTML file (default RUN_DIR/report.html; figures in RUN_DIR/report/).")
@overwrite_option
@progress_options
def report(run_dir, compare_dir, truth_dir, out, overwrite, progress, quiet):
    """Write a self-contained HTML report (and PNG figures) of a run folder."""
    from .products.report import write_report

    path = write_report(run_dir, compare_dir, out, overwrite, progress, truth_dir)
    if not quiet:
        click.echo(str(path))


@main.group()
def pdal() -> None:
    """PDAL pipelines (pdal_pipelines/*.json), with or without PDAL installed."""


@pdal.command("run")
@click.argument("pipeline", type=click.Path(dir_okay=False))
@click.option("--set", "sets", multiple=True, metavar="STAGE.OPTION=VALUE",
              help="Override an option, PDAL's way (repeatable), e.g. "
              "readers.las.filename=in.laz or stage.TAG.option=value.")
@overwrite_option
@progress_options
def pdal_run(pipeline, sets, overwrite, progress, quiet):
    """Run a PDAL pipeline JSON (PDAL's Python bindings if installed, else built in)."""
    from .pdal import run_pipeline

    info = run_pipeline(pipeline, sets, overwrite, log=progress.log)
    if not quiet:
        click.echo(json.dumps(info))


if __name__ == "__main__":  # pragma: no cover
    main()
