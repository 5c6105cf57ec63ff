"""Simulated two-epoch (or N-epoch) TLS scenes of a moving slope, with dense ground truth.

``simulate(out_dir, preset, seed)`` writes::

    source.laz, target.laz        the two epochs (EPSG:2056, RGB, intensity)
    truth.laz                     the source points with the true displacement as a DVF
                                  (DisplacementX/Y/Z, DisplacementMagnitude, DVFLevel)
                                  plus ``Region`` (codes in scene.json)
    stations.csv                  GNSS/total-station style checks (contracts.md format)
    images/{source,target}/*.png  the built-in camera's images of each epoch
    cameras/{source,target}/      COLMAP text models (cameras.txt, images.txt)
    scene.json                    preset, seed, regions, motions, counts, timings

With ``n_epochs`` N >= 3 also ``epochs/E{k}.laz``, ``truth/E{k}.laz`` (E0's points with the
cumulative displacement to epoch k), ``epochs.csv`` and per-epoch ``images/E{k}``,
``cameras/E{k}``; source/target/truth.laz are copies of the first and last epoch's
(:mod:`.series`, docs/simulator.md).
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputExistsError
from .acquire import acquire, epoch_setups, random_origin
from .random_scene import generate_random
from .scene import REGIONS, build_scene
from .series import Timeline

__all__ = ["PRESETS", "RANDOM", "REGIONS", "Preset", "simulate"]

#: The name of the random scene family.
RANDOM = "random"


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


def simulate(out_dir: str | os.PathLike, preset: str | Preset = "small", seed: int = 0,
             pose_error_px: float = 2.0, overwrite: bool = False,
             progress=None, images: bool = True, n_epochs: int = 2) -> dict:
    """Generate a two-epoch (or ``n_epochs``) scene with images and ground truth into
    ``out_dir``.

    Parameters
    ----------
    out_dir
        Output folder; it must not exist unless ``overwrite``. The scene is built in a
        temporary sibling folder and renamed when complete.
    preset
        A name in :data:`PRESETS`, a :class:`Preset`, or ``"random"``: the random scene
        family, a different scene for every seed (docs/simulator.md).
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
    n_epochs
        Number of epochs (at least 2); 3 or more: a series whose motions evolve in time
        (:mod:`.series`).

    Returns
    -------
    dict
        The scene description also written to ``scene.json``.
    """
    if isinstance(preset, Preset):
        params, name = preset, "custom"
    elif preset in PRESETS:
        params, name = PRESETS[preset], preset
    elif preset == RANDOM:
        params, name = None, RANDOM
    else:
        raise InputError(f"unknown preset {preset!r} (choose {', '.join(PRESETS)}, {RANDOM})")
    if isinstance(n_epochs, bool) or not isinstance(n_epochs, (int, np.integer)) or n_epochs < 2:
        raise InputError(f"n_epochs must be an integer of at least 2, not {n_epochs!r}")
    n_epochs = int(n_epochs)
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise OutputExistsError("output exists (use --overwrite to replace it)", out)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        info = (generate_random(tmp, seed, pose_error_px, progress, images, n_epochs)
                if params is None else
                _generate(tmp, params, name, seed, pose_error_px, progress, images, n_epochs))
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return info


def _generate(out: Path, p: Preset, preset_name: str, seed: int, pose_error_px: float,
              progress, images: bool = True, n_epochs: int = 2) -> dict:
    report = progress or (lambda stage, fraction: None)
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    spacing = np.sqrt(p.width * p.length * 1.2 / p.points)
    grid = float(np.clip(0.7 * spacing, 0.08, 0.5))
    grid = max(grid, float(np.sqrt(p.width * p.length / 4e6)))
    report("terrain", 0.0)
    scene = build_scene(p.width, p.length, grid, rng, p.max_slide, p.n_boulders)
    head = {"generator": "dvf-geo simulate", "preset": preset_name, "seed": seed,
            "preset_parameters": asdict(p), "mesh_grid_m": grid,
            "timings_s": {"scene": time.perf_counter() - t0}}
    origin = random_origin(rng)
    toe = float(scene.height(p.width / 2, 0.0))
    station1 = np.array([p.width / 2 + rng.uniform(-5, 5), -p.distance, toe + 12.0])
    stations, lights = epoch_setups(rng, [station1], n_epochs)
    timeline = Timeline.draw(scene, n_epochs, rng) if n_epochs > 2 else None
    return acquire(out, scene, stations, lights, rng, origin, p.points, p.image_size,
                   pose_error_px, report, images, head, lambda: time.perf_counter() - t0,
                   timeline=timeline)
