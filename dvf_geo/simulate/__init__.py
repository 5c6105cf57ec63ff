"""Simulated two-epoch TLS scenes of a moving slope, with dense ground truth.

``simulate(out_dir, preset, seed)`` writes::

    source.laz, target.laz        the two epochs (EPSG:2056, RGB, intensity)
    truth.laz                     the source points with the true displacement as a DVF
                                  (DisplacementX/Y/Z, DisplacementMagnitude, DVFLevel)
                                  plus ``Region`` (codes in scene.json)
    stations.csv                  GNSS/total-station style checks (contracts.md format)
    images/{source,target}/*.png  the built-in camera's images of each epoch
    cameras/{source,target}/      COLMAP text models (cameras.txt, images.txt)
    scene.json                    preset, seed, regions, motions, counts, timings
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from pyproj import CRS

from ..camera import Camera, CameraModel, ImagePose, write_colmap_model
from ..dimensions import dvf_dimensions
from ..errors import InputError, OutputExistsError
from ..io import PointCloud, write_points
from ..resolution import mean_resolution
from .scene import OUTLIER, REGIONS, build_scene
from .sensors import Caster, angular_grid, camera_rays, render, scan
from .texture import Lighting, Texture

__all__ = ["PRESETS", "Preset", "simulate", "REGIONS"]

CRS_EPSG = 2056


@dataclass(frozen=True)
class Preset:
    """Size of a simulated scene.

    Parameters
    ----------
    points
        Target number of source points.
    width, length
        Plan extent of the slope (m).
    distance
        Scanner distance in front of the slope toe (m).
    image_size
        (width, height) of the camera images in pixels.
    n_boulders
        Number of moving boulders.
    max_slide
        Largest displacement of the slide body (m).
    """

    points: int
    width: float
    length: float
    distance: float
    image_size: tuple[int, int]
    n_boulders: int
    max_slide: float


PRESETS = {
    "small": Preset(150_000, 160.0, 120.0, 95.0, (1280, 960), 10, 2.5),
    "medium": Preset(500_000, 220.0, 160.0, 130.0, (1920, 1440), 16, 3.0),
    "large": Preset(2_200_000, 360.0, 240.0, 210.0, (2560, 1920), 30, 4.0),
}


def _look(yaw: float, pitch: float) -> np.ndarray:
    """World-to-camera rotation of a camera looking at azimuth ``yaw``, elevation ``pitch``."""
    f = np.array([np.sin(yaw) * np.cos(pitch), np.cos(yaw) * np.cos(pitch), np.sin(pitch)])
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    return np.vstack([right, down, f])


def _small_rotation(rng: np.random.Generator, angle: float) -> np.ndarray:
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _tiles(span: tuple[float, float], fov: float, overlap: float) -> np.ndarray:
    width = span[1] - span[0]
    if width <= fov:
        return np.array([(span[0] + span[1]) / 2])
    n = int(np.ceil((width - fov) / (fov * (1 - overlap)))) + 1
    return np.linspace(span[0] + fov / 2, span[1] - fov / 2, n)


def _write_epoch_cloud(path: Path, s, origin: np.ndarray, crs: CRS) -> PointCloud:
    cloud = PointCloud(xyz=s.xyz + origin, rgb=s.rgb, intensity=s.intensity, crs=crs,
                       scale=np.full(3, 1e-4), offset=np.floor(origin / 1000) * 1000)
    write_points(path, cloud)
    return cloud


def simulate(out_dir: str | os.PathLike, preset: str | Preset = "small", seed: int = 0,
             pose_error_px: float = 2.0, overwrite: bool = False,
             progress=None, images: bool = True) -> dict:
    """Generate a two-epoch scene with images and ground truth into ``out_dir``.

    Parameters
    ----------
    out_dir
        Output folder; it must not exist unless ``overwrite``. The scene is built in a
        temporary sibling folder and renamed when complete.
    preset
        A name in :data:`PRESETS`, or a :class:`Preset`.
    seed
        Random seed: the same seed gives the same scene.
    pose_error_px
        Size of the error of each image's written pose, in pixels.
    overwrite
        Replace an existing ``out_dir``.
    progress
        Optional callable ``progress(stage: str, fraction: float)``.
    images
        Render the camera images and write their COLMAP models (False: point clouds,
        truth and stations only, for scale tests).

    Returns
    -------
    dict
        The scene description also written to ``scene.json``.
    """
    if isinstance(preset, Preset):
        params, name = preset, "custom"
    elif preset in PRESETS:
        params, name = PRESETS[preset], preset
    else:
        raise InputError(f"unknown preset {preset!r} (choose {', '.join(PRESETS)})")
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise OutputExistsError("output exists (use --overwrite to replace it)", out)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        info = _generate(tmp, params, name, seed, pose_error_px, progress, images)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return info


def _generate(out: Path, p: Preset, preset_name: str, seed: int, pose_error_px: float,
              progress, images: bool = True) -> dict:
    report = progress or (lambda stage, fraction: None)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    rng = np.random.default_rng(seed)
    spacing = np.sqrt(p.width * p.length * 1.2 / p.points)
    grid = float(np.clip(0.7 * spacing, 0.08, 0.5))
    grid = max(grid, float(np.sqrt(p.width * p.length / 4e6)))
    report("terrain", 0.0)
    scene = build_scene(p.width, p.length, grid, rng, p.max_slide, p.n_boulders)
    timings["scene"] = time.perf_counter() - t0
    origin = np.array([2_600_000.0 + rng.uniform(5_000, 90_000),
                       1_100_000.0 + rng.uniform(20_000, 150_000),
                       float(rng.uniform(600.0, 2200.0))])
    crs = CRS.from_epsg(CRS_EPSG)
    toe = float(scene.height(p.width / 2, 0.0))
    station1 = np.array([p.width / 2 + rng.uniform(-5, 5), -p.distance, toe + 12.0])
    stations = {1: station1, 2: station1 + rng.normal(0.0, 0.2, 3)}
    lights = {1: Lighting.random(rng), 2: Lighting.random(rng)}
    casters = {e: Caster(scene, e) for e in (1, 2)}

    # Angular window from the slope corners, step from a coarse pass so counts match.
    corners = np.array([[x, y, scene.height(x, y)] for x in (0, p.width)
                        for y in (0, p.length)]) - station1
    az = np.arctan2(corners[:, 0], corners[:, 1])
    el = np.arctan2(corners[:, 2], np.hypot(corners[:, 0], corners[:, 1]))
    az_span = (az.min() - 0.02, az.max() + 0.02)
    el_span = (el.min() - 0.03, el.max() + 0.03)
    coarse = 0.004
    probe = casters[1].cast(np.broadcast_to(station1, (1, 3)),
                            angular_grid(az_span, el_span, coarse, (0, 0)))
    step = coarse * np.sqrt(len(probe.t) / p.points)
    timings["setup"] = time.perf_counter() - t0 - timings["scene"]

    texture = Texture.generate(rng, texel=float(np.clip(step * 0.5 * 130.0, 0.02, 0.1)))
    scans = {}
    for e in (1, 2):
        report(f"scan epoch {e}", 0.1 + 0.2 * (e - 1))
        dirs = angular_grid(az_span, el_span, step, tuple(rng.uniform(0, 1, 2)))
        scans[e] = scan(casters[e], stations[e], dirs, rng, texture, lights[e])
    timings["scan"] = time.perf_counter() - t0 - sum(timings.values())

    report("write clouds", 0.45)
    for e, name in ((1, "source"), (2, "target")):
        _write_epoch_cloud(out / f"{name}.laz", scans[e], origin, crs)
    src = scans[1]
    truth_cloud = PointCloud(xyz=src.xyz + origin, rgb=src.rgb, intensity=src.intensity,
                             crs=crs, scale=np.full(3, 1e-4), offset=np.floor(origin / 1000) * 1000)
    level = np.where(src.region == OUTLIER, 0, 1).astype(np.uint8)
    extra = dvf_dimensions(src.displacement, level)
    extra["Region"] = src.region.astype(np.uint8)
    write_points(out / "truth.laz", truth_cloud, extra,
                 {"Region": "simulated region code"})
    timings["write_clouds"] = time.perf_counter() - t0 - sum(timings.values())

    n_images = _write_images(out, p, casters, stations, lights, texture, rng, origin,
                             az_span, el_span, step, pose_error_px, report) if images else 0
    timings["images"] = time.perf_counter() - t0 - sum(timings.values())
    stations_rows = _write_stations(out / "stations.csv", src, origin, rng)

    resolution = mean_resolution(src.xyz)
    counts = {name: int(np.sum(src.region == code)) for code, name in REGIONS.items()}
    timings["total"] = time.perf_counter() - t0
    info = {
        "generator": "dvf-geo simulate", "preset": preset_name, "seed": seed,
        "preset_parameters": asdict(p), "crs": f"EPSG:{CRS_EPSG}",
        "origin": origin.tolist(), "mesh_grid_m": grid, "scan_step_mrad": step * 1e3,
        "stations": {f"epoch{e}": (s + origin).tolist() for e, s in stations.items()},
        "lighting": {f"epoch{e}": lg.to_dict() for e, lg in lights.items()},
        "points": {"source": len(scans[1].xyz), "target": len(scans[2].xyz)},
        "images_per_epoch": n_images, "image_size": list(p.image_size),
        "pose_error_px": pose_error_px, "mean_resolution_m": resolution,
        "regions": {str(k): v for k, v in REGIONS.items()}, "region_counts": counts,
        "moving_regions": ["slide", "rigid_block", "boulder", "geometry_poor", "texture_poor"],
        "scene": _jsonable(scene.info), "check_points": stations_rows,
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
    }
    (out / "scene.json").write_text(json.dumps(info, indent=2))
    report("done", 1.0)
    return info


def _write_images(out: Path, p: Preset, casters, stations, lights, texture, rng, origin,
                  az_span, el_span, step, pose_error_px, report) -> int:
    """Render the built-in camera's images of both epochs and write COLMAP models."""
    w, h = p.image_size
    f = 3.2 / step                      # pixels finer than the scan's angular step
    camera = Camera(1, "OPENCV", w, h, np.array([f, f, (w - 1) / 2, (h - 1) / 2,
                                                 -0.03, 0.01, 2e-4, -1e-4]))
    hfov, vfov = 2 * np.arctan(w / 2 / f), 2 * np.arctan(h / 2 / f)
    yaws, pitches = _tiles(az_span, hfov, 0.3), _tiles(el_span, vfov, 0.3)
    rays = camera_rays(camera)
    n = 0
    for e, name in ((1, "source"), (2, "target")):
        folder = out / "images" / name
        folder.mkdir(parents=True)
        images = {}
        centre = stations[e] + np.array([0.0, 0.0, 0.12])
        for i, (pitch, yaw) in enumerate((a, b) for a in pitches for b in yaws):
            report(f"images epoch {e}", 0.5 + 0.25 * (e - 1) + 0.25 * i / (len(yaws) * len(pitches)))
            R = _look(yaw + rng.normal(0, 0.01), pitch + rng.normal(0, 0.01))
            true_pose = ImagePose.from_center(i + 1, R, centre, 1, f"{name}_{i:03d}.png")
            img = render(casters[e], camera, true_pose, rays, texture, lights[e], rng)
            cv2.imwrite(str(folder / true_pose.name), img[:, :, ::-1],
                        [cv2.IMWRITE_PNG_COMPRESSION, 1])
            # The written pose is off by a few pixels, like a real calibration.
            err = _small_rotation(rng, pose_error_px / f)
            images[i + 1] = ImagePose.from_center(i + 1, err @ R, centre + origin, 1,
                                                   true_pose.name)
        write_colmap_model(out / "cameras" / name, CameraModel({1: camera}, images))
        n = len(images)
    return n


def _write_stations(path: Path, src, origin: np.ndarray, rng) -> list[dict]:
    """Pick check points on each region and write them with noisy measured vectors."""
    plan = [("slide", 1, 4), ("rigid_block", 2, 1), ("boulder", 3, 2), ("geometry_poor", 4, 1),
            ("texture_poor", 5, 1), ("stable", 0, 2)]
    rows = []
    for name, code, k in plan:
        idx = np.flatnonzero(src.region == code)
        if code != 0:  # check points where the motion is clearly measurable
            mag = np.linalg.norm(src.displacement[idx], axis=1)
            idx = idx[mag >= 0.5 * mag.max()] if len(idx) else idx
        if len(idx) == 0:
            continue
        for j in rng.choice(idx, min(k, len(idx)), replace=False):
            sh, sv = 0.005, 0.010
            d = src.displacement[j] + rng.normal(0, [sh, sh, sv])
            x, y, z = src.true_xyz[j] + origin
            rows.append({"name": f"{name[:2].upper()}{len(rows) + 1:02d}", "x": round(x, 4),
                         "y": round(y, 4), "z": round(z, 4), "dx": round(d[0], 4),
                         "dy": round(d[1], 4), "dz": round(d[2], 4), "region": name,
                         "sigma_h": sh, "sigma_v": sv})
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return rows


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj
