"""Acquisition and files of a simulated scene: scans, images, truth, check points.

Shared by the presets and the random family; every random draw goes through the ``rng``
passed in, in a fixed order, so the same seed gives the same files.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, fields
from pathlib import Path

import cv2
import numpy as np
from pyproj import CRS

from ..camera import Camera, CameraModel, ImagePose, write_colmap_model
from ..dimensions import dvf_dimensions
from ..io import PointCloud, write_points
from ..resolution import mean_resolution
from .scene import NO_TRUTH, REGIONS, Scene
from .sensors import Caster, Scan, angular_grid, camera_rays, render, scan
from .series import Timeline, iso
from .texture import Lighting, Texture

CRS_EPSG = 2056
#: The regions with a true motion that a method should find (still boulders excluded).
MOVING_REGIONS = ["slide", "rigid_block", "boulder", "geometry_poor", "texture_poor"]


@dataclass(frozen=True)
class Window:
    """A scanner set-up's angular window (rad) and step (rad) on its angular grid."""

    az: tuple[float, float]
    el: tuple[float, float]
    step: float


def random_origin(rng: np.random.Generator) -> np.ndarray:
    """A random LV95 origin of the local frame (east, north, height)."""
    return np.array([2_600_000.0 + rng.uniform(5_000, 90_000),
                     1_100_000.0 + rng.uniform(20_000, 150_000),
                     float(rng.uniform(600.0, 2200.0))])


def scan_window(scene: Scene, caster: Caster, station: np.ndarray, points: int) -> Window:
    """The window spanning the slope's corners from ``station``, with the step that gives
    about ``points`` hits (from a coarse probe)."""
    corners = np.array([[x, y, scene.height(x, y)] for x in (0, scene.width)
                        for y in (0, scene.length)]) - station
    az = np.arctan2(corners[:, 0], corners[:, 1])
    el = np.arctan2(corners[:, 2], np.hypot(corners[:, 0], corners[:, 1]))
    az_span = (az.min() - 0.02, az.max() + 0.02)
    el_span = (el.min() - 0.03, el.max() + 0.03)
    coarse = 0.004
    probe = caster.cast(np.broadcast_to(station, (1, 3)),
                        angular_grid(az_span, el_span, coarse, (0, 0)))
    return Window(az_span, el_span, coarse * np.sqrt(len(probe.t) / points))


def scan_epoch(caster: Caster, stations: list[np.ndarray], windows: list[Window], rng,
               texture: Texture, lighting: Lighting) -> Scan:
    """Scan an epoch from each set-up (own grid phase) and concatenate the points."""
    parts = []
    for station, w in zip(stations, windows):
        dirs = angular_grid(w.az, w.el, w.step, tuple(rng.uniform(0, 1, 2)))
        parts.append(scan(caster, station, dirs, rng, texture, lighting))
    if len(parts) == 1:
        return parts[0]
    return Scan(*(np.concatenate([getattr(s, f.name) for s in parts]) for f in fields(Scan)))


def epoch_setups(rng: np.random.Generator, first: list[np.ndarray], n_epochs: int
                 ) -> tuple[dict[int, list[np.ndarray]], dict[int, Lighting]]:
    """Each epoch's scanner set-ups (epoch 1: ``first``; each later one moved by about
    0.2 m, sd) and lighting, keyed by epoch 1..N."""
    stations = {1: first}
    for e in range(2, n_epochs + 1):
        stations[e] = [s + rng.normal(0.0, 0.2, 3) for s in first]
    return stations, {e: Lighting.random(rng) for e in stations}


def acquire(out: Path, scene: Scene, stations: dict[int, list[np.ndarray]],
            lights: dict[int, Lighting], rng: np.random.Generator, origin: np.ndarray,
            points: int, image_size: tuple[int, int], pose_error_px: float, report,
            images: bool, head: dict, clock, texel: float | None = None,
            timeline: Timeline | None = None) -> dict:
    """Scan every epoch, write the clouds, truth, images and check points into ``out``.

    ``stations`` holds each epoch's set-ups keyed 1..N (the k-th set-ups of all epochs
    share one window, fitted from epoch 1 for ``points / len(set-ups)`` points); the images
    are taken from the first set-up. ``texel`` None: from the scan step. ``head`` starts the
    scene description (its ``timings_s`` holds the seconds so far); the whole description
    is written to ``scene.json`` and returned. ``timeline`` None: two epochs (source,
    target); else the N epochs of a series (:mod:`.series`), whose files are written too.
    """
    timings = dict(head.pop("timings_s"))
    n = len(stations)
    names = timeline.names() if timeline else ["source", "target"]
    clouds = [f"epochs/{x}.laz" if timeline else f"{x}.laz" for x in names]
    truths = ({k: f"truth/{names[k]}.laz" for k in range(1, n)} if timeline
              else {1: "truth.laz"})
    fractions = timeline.fractions if timeline else Timeline.two_epochs(len(scene.surfaces))
    caster = _caster_cache(scene, fractions)
    n_setups = len(stations[1])
    windows = [scan_window(scene, caster(1), s, points // n_setups) for s in stations[1]]
    step = windows[0].step
    timings["setup"] = clock() - sum(timings.values())

    if texel is None:
        texel = float(np.clip(step * 0.5 * 130.0, 0.02, 0.1))
    texture = Texture.generate(rng, texel=texel)
    crs = CRS.from_epsg(CRS_EPSG)
    counts, timings["scan"], timings["write_clouds"] = [], 0.0, 0.0
    for e in range(1, n + 1):
        report(f"scan epoch {e}", 0.1 + 0.4 * (e - 1) / n)
        t = clock()
        epoch_scan = scan_epoch(caster(e), stations[e], windows, rng, texture, lights[e])
        timings["scan"] += clock() - t
        t = clock()
        (out / clouds[e - 1]).parent.mkdir(parents=True, exist_ok=True)
        _write_epoch_cloud(out / clouds[e - 1], epoch_scan, origin, crs)
        timings["write_clouds"] += clock() - t
        counts.append(len(epoch_scan.xyz))
        if e == 1:
            src = epoch_scan
    no_truth = np.isin(src.region, NO_TRUTH)
    src.displacement[no_truth] = np.nan
    shares = {k: fractions[k][src.surface] for k in truths}

    report("write clouds", 0.45)
    t = clock()
    for k, path in truths.items():
        (out / path).parent.mkdir(parents=True, exist_ok=True)
        _write_truth(out / path, src, shares[k][:, None] * src.displacement, no_truth, origin,
                     crs)
    timings["write_clouds"] += clock() - t

    first = {e: s[0] for e, s in stations.items()}
    n_images = _write_images(out, image_size, caster, first, lights, texture, rng, origin,
                             windows[0], pose_error_px, report, names) if images else 0
    timings["images"] = clock() - sum(timings.values())
    dates = [iso(t) for t in timeline.dates[1:]] if timeline else None
    rows = _write_stations(out / "stations.csv", src, origin, rng, list(shares.values()), dates)
    resolution = mean_resolution(src.xyz)
    series = ({"n_epochs": n, "epochs": timeline.write(out, images),
               "time_profiles": timeline.profiles} if timeline else {})
    timings["total"] = clock()
    info = {
        **head, "crs": f"EPSG:{CRS_EPSG}", "origin": origin.tolist(), "scan_step_mrad": step * 1e3,
        "stations": {f"epoch{e}": (s[0] + origin).tolist() for e, s in stations.items()},
        **({"setups": {f"epoch{e}": [(x + origin).tolist() for x in s]
                       for e, s in stations.items()},
            "scan_steps_mrad": [w.step * 1e3 for w in windows]}
           if n_setups > 1 else {}),
        "lighting": {f"epoch{e}": lg.to_dict() for e, lg in lights.items()},
        "points": {"source": counts[0], "target": counts[-1],
                   **({"epochs": counts} if timeline else {})},
        "images_per_epoch": n_images, "image_size": list(image_size),
        "pose_error_px": pose_error_px, "mean_resolution_m": resolution,
        "regions": {str(k): v for k, v in REGIONS.items()},
        "region_counts": {name: int(np.sum(src.region == code))
                          for code, name in REGIONS.items()},
        "moving_regions": MOVING_REGIONS, "scene": _jsonable(scene.info), "check_points": rows,
        **series, "timings_s": {k: round(v, 3) for k, v in timings.items()},
    }
    (out / "scene.json").write_text(json.dumps(info, indent=2))
    report("done", 1.0)
    return info


def _caster_cache(scene: Scene, fractions: np.ndarray):
    """``caster(e)``: the :class:`Caster` of epoch e (1..N), the last two kept."""
    cache: dict[int, Caster] = {}

    def caster(e: int) -> Caster:
        if e not in cache:
            if len(cache) == 2:
                cache.pop(next(iter(cache)))
            cache[e] = Caster(scene, fractions=fractions[e - 1])
        return cache[e]

    return caster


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


def _cloud(s: Scan, origin: np.ndarray, crs: CRS) -> PointCloud:
    return PointCloud(xyz=s.xyz + origin, rgb=s.rgb, intensity=s.intensity, crs=crs,
                      scale=np.full(3, 1e-4), offset=np.floor(origin / 1000) * 1000)


def _write_epoch_cloud(path: Path, s: Scan, origin: np.ndarray, crs: CRS) -> None:
    write_points(path, _cloud(s, origin, crs))


def _write_truth(path: Path, src: Scan, displacement: np.ndarray, no_truth: np.ndarray,
                 origin: np.ndarray, crs: CRS) -> None:
    """The source points with their true ``displacement`` as a DVF plus ``Region``."""
    extra = dvf_dimensions(displacement, np.where(no_truth, 0, 1).astype(np.uint8))
    extra["Region"] = src.region.astype(np.uint8)
    write_points(path, _cloud(src, origin, crs), extra, {"Region": "simulated region code"})


def _write_images(out: Path, image_size: tuple[int, int], caster, stations, lights, texture,
                  rng, origin, window: Window, pose_error_px, report, names: list[str]) -> int:
    """Render the built-in camera's images of every epoch (``caster(e)``, ``stations[e]``,
    ``lights[e]`` for e = 1..N) into ``images/{name}`` and write COLMAP models into
    ``cameras/{name}``."""
    w, h = image_size
    az_span, el_span, step = window.az, window.el, window.step
    f = 3.2 / step                      # pixels finer than the scan's angular step
    camera = Camera(1, "OPENCV", w, h, np.array([f, f, (w - 1) / 2, (h - 1) / 2,
                                                 -0.03, 0.01, 2e-4, -1e-4]))
    hfov, vfov = 2 * np.arctan(w / 2 / f), 2 * np.arctan(h / 2 / f)
    yaws, pitches = _tiles(az_span, hfov, 0.3), _tiles(el_span, vfov, 0.3)
    rays = camera_rays(camera)
    n = 0
    for e, name in enumerate(names, 1):
        folder = out / "images" / name
        folder.mkdir(parents=True)
        images = {}
        centre = stations[e] + np.array([0.0, 0.0, 0.12])
        for i, (pitch, yaw) in enumerate((a, b) for a in pitches for b in yaws):
            report(f"images epoch {e}",
                   0.5 + 0.5 * (e - 1 + i / (len(yaws) * len(pitches))) / len(names))
            R = _look(yaw + rng.normal(0, 0.01), pitch + rng.normal(0, 0.01))
            true_pose = ImagePose.from_center(i + 1, R, centre, 1, f"{name}_{i:03d}.png")
            img = render(caster(e), camera, true_pose, rays, texture, lights[e], rng)
            cv2.imwrite(str(folder / true_pose.name), img[:, :, ::-1],
                        [cv2.IMWRITE_PNG_COMPRESSION, 1])
            # The written pose is off by a few pixels, like a real calibration.
            err = _small_rotation(rng, pose_error_px / f)
            images[i + 1] = ImagePose.from_center(i + 1, err @ R, centre + origin, 1,
                                                   true_pose.name)
        write_colmap_model(out / "cameras" / name, CameraModel({1: camera}, images))
        n = len(images)
    return n


def _write_stations(path: Path, src: Scan, origin: np.ndarray, rng,
                    shares: list[np.ndarray], dates: list[str] | None = None) -> list[dict]:
    """Pick check points on each region and write them with noisy measured vectors.

    ``shares``: per later epoch, each source point's share of its displacement (one row
    per check point and later epoch); ``dates``: their date-times (a ``datetime`` column).
    """
    plan = [("slide", 1, 4), ("rigid_block", 2, 1), ("boulder", 3, 2), ("geometry_poor", 4, 1),
            ("texture_poor", 5, 1), ("stable", 0, 2), ("still_boulder", 6, 1)]
    rows = []
    n = 0
    for name, code, k in plan:
        idx = np.flatnonzero(src.region == code)
        if code != 0:  # check points where the motion is clearly measurable
            mag = np.linalg.norm(src.displacement[idx], axis=1)
            idx = idx[mag >= 0.5 * mag.max()] if len(idx) else idx
        if len(idx) == 0:
            continue
        for j in rng.choice(idx, min(k, len(idx)), replace=False):
            n += 1
            x, y, z = src.true_xyz[j] + origin
            for e, share in enumerate(shares):
                sh, sv = 0.005, 0.010
                d = share[j] * src.displacement[j] + rng.normal(0, [sh, sh, sv])
                rows.append({"name": f"{name[:2].upper()}{n:02d}", "x": round(x, 4),
                             "y": round(y, 4), "z": round(z, 4), "dx": round(d[0], 4),
                             "dy": round(d[1], 4), "dz": round(d[2], 4), "region": name,
                             "sigma_h": sh, "sigma_v": sv,
                             **({"datetime": dates[e]} if dates else {})})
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
