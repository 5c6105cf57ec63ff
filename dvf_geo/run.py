"""``dvfgeo run``: estimate a displacement field and write the run's products."""

from __future__ import annotations

import os
import shutil

import numpy as np

from . import __version__
from .baselines import c2c_displacements, m3c2_displacements, piecewise_icp_displacements
from .config import RunConfig
from .engine import Imagery
from .epochs import load_epochs
from .errors import InputError
from .gis import write_gpkg
from .output import write_dvf
from .pipeline import run_tiles
from .progress import silent
from .resolution import mean_resolution, spatial_coverage
from .runinfo import Timer, prepare_out_dir, versions, write_json

PRODUCTS = ("displacements.laz", "displacements.gpkg", "run.json")
#: Most points in displacements.gpkg's point layer (more are thinned on a voxel grid).
GPKG_MAX_POINTS = 200_000
#: displacements.gpkg's names of the extra dimensions.
_GPKG_COLUMNS = {"DVFPatch": "patch", "DVFMADD": "madd", "DVFResidual": "residual",
                 "DVFInliers": "inliers", "DVFImage": "image_anchored", "DVFTile": "tile"}
METHODS = ("dvf", "c2c", "m3c2", "piecewise-icp")
_EXTRA_DESCRIPTIONS = {"DVFPatch": "patch id at the chosen level", "DVFMADD": "MADD (m)",
                       "DVFResidual": "ICP RMS residual (m)",
                       "DVFInliers": "share of patch fitting target",
                       "DVFImage": "1: motion anchored by image matches",
                       "DVFTile": "tile index"}
_IMAGE_OPTIONS = ("source_images", "source_cameras", "target_images", "target_cameras")


def _imagery(images: dict, cfg: RunConfig, src, tgt, log) -> tuple[Imagery | None, str, dict]:
    """Load and check both epochs' images; the mode in force and what run.json records."""
    from .camera import image_fov_points_count
    from .matchers import make_matcher
    from .views import load_image_set

    given = {k: v for k, v in images.items() if v is not None}
    if given and len(given) < 4:
        missing = ", ".join("--" + k.replace("_", "-") for k in _IMAGE_OPTIONS if k not in given)
        raise InputError(f"images need both epochs' images and cameras; missing {missing}")
    mode = cfg.mode or ("fusion" if given else "3d")
    if mode == "3d" or not given:
        if mode != "3d":
            raise InputError(f"mode {mode} needs --source-images, --source-cameras, "
                             "--target-images and --target-cameras")
        return None, mode, {}
    record: dict = {}
    sets = {}
    for epoch, cloud in (("source", src), ("target", tgt)):
        iset = load_image_set(given[f"{epoch}_images"], given[f"{epoch}_cameras"])
        sample = cloud.xyz[:: max(1, len(cloud) // 20_000)]
        counts = image_fov_points_count(sample, iset.model)
        blind = [iset.model.images[i].name for i, c in counts.items() if c == 0]
        if blind:
            log(f"{given[f'{epoch}_cameras']}: {len(blind)} image(s) see no point of the "
                f"{epoch} cloud and are ignored ({', '.join(blind[:3])}"
                f"{', ...' if len(blind) > 3 else ''})")
        record[epoch] = iset.to_dict() | {"images_seeing_no_point": blind}
        if len(blind) == len(counts):
            if mode == "2d":
                raise InputError(f"no camera sees any point of the {epoch} cloud",
                                 given[f"{epoch}_cameras"])
            reason = f"no camera of the {epoch} epoch sees any point of its cloud"
            log(f"{given[f'{epoch}_cameras']}: {reason}; falling back to 3d mode")
            return None, "3d", record | {"fallback": reason}
        sets[epoch] = iset
    ic = cfg.images
    matcher = make_matcher(ic.matcher, weights=ic.weights, max_keypoints=ic.max_keypoints,
                           threads=ic.threads)
    return Imagery(sets["source"], sets["target"], matcher), mode, record


def _baseline(method: str, src: np.ndarray, tgt: np.ndarray, cfg: RunConfig) -> np.ndarray:
    if method == "c2c":
        return c2c_displacements(src, tgt, cfg.max_displacement)
    if method == "m3c2":
        return m3c2_displacements(src, tgt, cfg.m3c2, cfg.max_displacement)[0]
    if method == "piecewise-icp":
        return piecewise_icp_displacements(src, tgt, cfg.piecewise_icp)
    raise ValueError(f"unknown method {method!r}")


def run(source: str | os.PathLike, target: str | os.PathLike, out: str | os.PathLike,
        cfg: RunConfig | None = None, method: str = "dvf", overwrite: bool = False,
        progress=silent, log=print, source_images=None, source_cameras=None,
        target_images=None, target_cameras=None) -> dict:
    """Estimate the displacement field from ``source`` to ``target`` into ``out``.

    Parameters
    ----------
    source, target
        The two epochs (LAS/LAZ/COPC/PLY).
    out
        Output folder (``displacements.laz``, ``displacements.gpkg``, ``run.json``).
    cfg
        Run configuration (defaults: :class:`RunConfig`).
    method
        ``dvf`` (the fusion method's engine) or a baseline in :data:`METHODS`.
    overwrite
        Replace existing products (and drop stored tile results).
    progress
        Callback ``progress(stage, fraction)``.
    log
        Callback for warnings (one line each).
    source_images, source_cameras, target_images, target_cameras
        Folders of each epoch's images and COLMAP text model (modes fusion and 2d).

    Returns
    -------
    dict
        The content of ``run.json``.
    """
    cfg = cfg or RunConfig()
    prepare_out_dir(out, PRODUCTS, overwrite, create=False)
    timer = Timer()
    progress("read", 0.0)
    with timer.stage("read"):
        src, tgt = load_epochs(source, target, cfg.max_displacement)
        imagery, mode, image_record = None, None, {}
        if method == "dvf":
            imagery, mode, image_record = _imagery(
                dict(zip(_IMAGE_OPTIONS, (source_images, source_cameras, target_images,
                                          target_cameras))), cfg, src, tgt, log)
    out = prepare_out_dir(out, PRODUCTS, overwrite)
    work = out / ".tiles"
    if overwrite:
        shutil.rmtree(work, ignore_errors=True)
    tiles: list[dict] = []
    extra: dict[str, np.ndarray] = {}
    if method == "dvf":
        fields, tiles = run_tiles(src, tgt, cfg, work, timer,
                                  lambda s, f: progress(s, 0.05 + 0.85 * f), log, imagery, mode)
        d, level = fields["displacement"], fields["level"]
        extra = {"DVFPatch": fields["patch"].astype(np.int32),
                 "DVFMADD": fields["madd"].astype(np.float32),
                 "DVFResidual": fields["residual"].astype(np.float32),
                 "DVFInliers": fields["inliers"].astype(np.float32),
                 "DVFImage": fields["image"].astype(np.uint8),
                 "DVFTile": fields["tile"].astype(np.int32)}
    else:
        progress(method, 0.2)
        with timer.stage(method):
            d = _baseline(method, src.xyz, tgt.xyz, cfg)
        level = np.where(np.isfinite(d).all(axis=1), 1, 0).astype(np.uint8)
    progress("write", 0.92)
    with timer.stage("write"):
        write_dvf(out / "displacements.laz", src, d, level, extra, _EXTRA_DESCRIPTIONS)
        gpkg = write_gpkg(out / "displacements.gpkg", src, d, level,
                          {_GPKG_COLUMNS.get(k, k): v for k, v in extra.items()}, GPKG_MAX_POINTS)
    res = mean_resolution(src.xyz, 200_000)
    valid = level > 0
    info = {
        "dvf_geo": __version__, "method": method, "mode": mode, "images": image_record,
        "inputs": {"source": str(source), "target": str(target)},
        "config": cfg.to_dict(), "versions": versions(), "timings_s": timer.to_dict(),
        "counts": {"source_points": len(src), "target_points": len(tgt),
                   "estimated_points": int(valid.sum()),
                   "per_level": {str(k): int((level == k).sum()) for k in (1, 2, 3)}},
        "mean_resolution_m": res,
        "coverage": spatial_coverage(src.xyz, valid, res),
        "tiles": tiles,
        "gpkg": {k: gpkg[k] for k in ("points", "estimated_points", "voxel_size_m", "arrows",
                                      "arrow_spacing_m", "styles")},
    }
    write_json(out / "run.json", info)
    progress("done", 1.0)
    return info
