"""The random scene family (``dvfgeo simulate --preset random --seed N``).

Every seed draws a scene's parameters (:func:`~.random_params.draw_parameters`, ranges in
:data:`~.random_params.RANGES`), builds it from them and scans it like the presets
(:func:`~.acquire.acquire`). The drawn parameters go to ``scene.json`` under
``random_parameters``, the built motions under ``scene``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .acquire import acquire, epoch_setups, random_origin
from .random_params import draw_parameters
from .rocks import boulder_mesh, shrubs
from .scene import (
    BLOCK,
    BOULDER,
    GEOMETRY_POOR,
    SLIDE,
    STILL_BOULDER,
    TEXTURE_POOR,
    Scene,
    Surface,
    _downslope,
    _ellipse_r,
    _noise_grid,
    _rot_axis,
    _rot_z,
    _smoothstep,
    downslope_field,
    flat_patch,
    rotation_deg,
    slab_grid,
    slab_mesh,
    terrain_surface,
)
from .series import Timeline

IMAGE_SIZE = (1280, 960)


def mesh_grid(p: dict) -> float:
    """Terrain mesh spacing (m) for drawn parameters: finer than the points, 4M nodes at most."""
    grid = float(np.clip(0.7 * p["resolution_m"], 0.03, 0.5))
    return max(grid, float(np.sqrt(p["width_m"] * p["length_m"] / 4e6)))


def _terrain(p: dict, grid: float, rng) -> tuple:
    """Terrain heights, the smooth surface the slide follows, and the plan grids."""
    W, L, t = p["width_m"], p["length_m"], p["terrain"]
    xs = np.arange(0.0, W + grid / 2, grid)
    ys = np.arange(0.0, L + grid / 2, grid)
    X, Y = np.meshgrid(xs, ys)
    ny, nx = X.shape
    trend = Y * np.tan(np.deg2rad(p["slope_deg"])) + t["concavity"] * L * (Y / L) ** 2
    smooth = trend + t["relief_m"] * _noise_grid(ny, nx, 4.0, rng, 0.15 * L / grid)
    rough = t["roughness_m"] * _noise_grid(ny, nx, t["roughness_beta"], rng, 2.0,
                                           min(10.0, 0.3 * L) / grid)
    steps = np.zeros_like(X)
    for ledge in t["ledges"]:          # a step up the slope, fading out at its ends
        line = ledge["y_m"] + ledge["tilt"] * (X - W / 2)
        x0, x1 = ledge["x_range_m"]
        fade = max(0.05 * W, 1.0)
        lateral = _smoothstep((X - x0) / fade) * _smoothstep((x1 - X) / fade)
        steps += ledge["height_m"] * _smoothstep((Y - line) / ledge["width_m"] + 0.5) * lateral
    full = smooth + rough + steps
    geo = p["slide"].get("geometry_poor")
    heights = flat_patch(X, Y, smooth, full, geo) if geo else full
    return xs, ys, X, Y, smooth, heights


def _slide(p: dict, X, Y, smooth, grid: float, rng) -> tuple:
    """The slide's (ny, nx, 3) displacement: tapering at the rim, strained along the slope,
    veering across it, its head sinking; also the smooth surface's gradients."""
    s = p["slide"]
    ny, nx = X.shape
    r = _ellipse_r(X, Y, s)
    taper = np.where(r < 1.0, (1.0 - r ** 2) ** 2, 0.0)
    along = (Y - s["cy"]) / s["b"]                    # -1 at the toe, +1 at the head
    modul = 0.85 + 0.15 * _noise_grid(ny, nx, 4.0, rng, 0.5 * s["b"] / grid).clip(-1, 1)
    mag = taper * (1.0 - s["strain"] * along) * modul
    mag *= s["max_m"] / max(float(mag.max()), 1e-12)
    wander = _noise_grid(ny, nx, 4.0, rng, 0.5 * s["a"] / grid).clip(-1, 1)
    turn = np.deg2rad(s["veer_deg"]) * np.clip(0.6 * (X - s["cx"]) / s["a"] + 0.4 * wander,
                                                -1, 1)
    d, gx, gy = downslope_field(smooth, grid, mag, turn)
    d[..., 2] -= s["sink"] * s["max_m"] * taper * along
    return d, gx, gy


def _heading(scene: Scene, gx, gy, x: float, y: float, deg: float) -> np.ndarray:
    """Unit downslope direction at (x, y) turned by ``deg`` about the vertical."""
    return _rot_z(np.deg2rad(deg)) @ _downslope(scene, gx, gy, x, y)


def _blocks(scene: Scene, p: dict, grid: float, rng, gx, gy) -> list[dict]:
    info = []
    for i, b in enumerate(p["blocks"]):
        U, V = slab_grid(*b["size_m"], grid)
        thick = b["thickness_m"] * (1.0 + 0.05 * _noise_grid(*U.shape, 3.0, rng, 2.0 / grid))
        verts, tri, uv = slab_mesh(scene, b["cx"], b["cy"], b["yaw"], U, V, thick, b["edge_m"])
        t = _heading(scene, gx, gy, b["cx"], b["cy"], b["direction_deg"]) * b["move_m"]
        R = _rot_axis(np.array([*b["tilt"], 1.0]), np.deg2rad(b["rotation_deg"]))
        centre = np.array([b["cx"], b["cy"], float(scene.height(b["cx"], b["cy"]))])
        v2 = (verts - centre) @ R.T + centre + t
        scene.surfaces.append(Surface(f"rigid_block-{i}", verts, v2, tri,
                                      np.full(len(tri), BLOCK, np.uint8), uv + [97.0 * i, 0]))
        info.append({"centre": centre.tolist(), "translation": t.tolist(),
                     "rotation_deg": rotation_deg(R), "rotation": R.tolist()})
    return info


def _boulders(scene: Scene, p: dict, grid: float, rng, gx, gy, ground_motion) -> list[dict]:
    """Boulder groups: rigid, riding on the ground's motion at their base plus their own."""
    info = []
    for gi, g in enumerate(p["boulder_groups"]):
        x, y = g["x"], g["y"]
        meshes, centres = [], []
        cx, cy, prev = x, y, 0.0
        for m in g["members"]:
            if centres:        # touching the previous member
                step = 0.8 * (prev + m["size_m"] / 2)
                cx, cy = cx + step * np.cos(m["bearing"]), cy + step * np.sin(m["bearing"])
            v, tri = boulder_mesh(rng, m["shape"], m["size_m"], m["axes"], grid)
            v = v @ _rot_z(m["yaw"]).T
            z = float(scene.height(cx, cy)) - v[:, 2].min() - g["burial"] * np.ptp(v[:, 2])
            meshes.append((v + [cx, cy, z], tri))
            centres.append([cx, cy, z])
            prev = m["size_m"] / 2
        pivot = np.mean(centres, axis=0)
        base = ground_motion(np.array([x]), np.array([y]))[0]
        if g["still"]:
            R, own = np.eye(3), np.zeros(3)
        else:
            plan = _heading(scene, gx, gy, x, y, g["direction_deg"])[:2]
            plan /= np.linalg.norm(plan)
            x2, y2 = np.array([x, y]) + plan * g["move_m"]
            own = np.array([*(plan * g["move_m"]),
                            float(scene.height(x2, y2) - scene.height(x, y))])
            axis = np.array([-plan[1], plan[0], g["roll_axis_z"]])
            R = _rot_z(np.deg2rad(g["turn_deg"])) @ _rot_axis(axis, np.deg2rad(g["roll_deg"]))
        code = STILL_BOULDER if g["still"] else BOULDER
        for k, (v1, tri) in enumerate(meshes):
            v2 = (v1 - pivot) @ R.T + pivot + own + base
            uv = v1[:, :2] - pivot[:2] + 0.6 * (v1[:, 2:3] - pivot[2]) * np.array([1.0, -1.0]) \
                + [1000.0 + 37 * gi + 5 * k, 90.0 * gi]
            scene.surfaces.append(Surface(f"boulder-{gi}.{k}", v1, v2, tri,
                                          np.full(len(tri), code, np.uint8), uv))
        info.append({"centres": np.asarray(centres).tolist(),
                     "pivot": pivot.tolist(), "still": g["still"],
                     "base_displacement": base.tolist(), "own_translation": own.tolist(),
                     "translation": (own + base).tolist(), "rotation_deg": rotation_deg(R),
                     "rotation": R.tolist()})
    return info


def build_random_scene(p: dict, grid: float, rng: np.random.Generator) -> Scene:
    """Build the scene of drawn parameters ``p`` (all further randomness from ``rng``)."""
    xs, ys, X, Y, smooth, heights = _terrain(p, grid, rng)
    d, gx, gy = _slide(p, X, Y, smooth, grid, rng)
    s = p["slide"]
    patches = [(s, SLIDE)] + [(s[k], code) for k, code in
                              (("geometry_poor", GEOMETRY_POOR), ("texture_poor", TEXTURE_POOR))
                              if k in s]
    scene = Scene(p["width_m"], p["length_m"], [terrain_surface(X, Y, heights, d, patches)],
                  xs, ys, heights)

    def ground_motion(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.column_stack([scene.sample(d[..., k], x, y) for k in range(3)])

    blocks = _blocks(scene, p, grid, rng, gx, gy)
    boulders = _boulders(scene, p, grid, rng, gx, gy, ground_motion)
    avoid = [(b["cx"], b["cy"], 0.5 * np.hypot(*b["size_m"]) + b["edge_m"]) for b in p["blocks"]]
    avoid += [(c[0], c[1], m["size_m"] * 0.6) for g, bi in zip(p["boulder_groups"], boulders)
              for c, m in zip(bi["centres"], g["members"])]
    surface, n_shrubs = shrubs(scene, rng, p["clutter"], ground_motion, avoid)
    if surface is not None:
        scene.surfaces.append(surface)
    scene.info = {"slope_deg": p["slope_deg"], "slide": dict(s),
                  "slide_max_displacement": float(np.linalg.norm(d, axis=-1).max()),
                  "rigid_blocks": blocks, "boulders": boulders, "shrubs": n_shrubs}
    return scene


def generate_random(out: Path, seed: int, pose_error_px: float, progress,
                    images: bool = True, n_epochs: int = 2) -> dict:
    """Draw, build and scan the random scene of ``seed`` into ``out`` (see ``simulate``)."""
    report = progress or (lambda stage, fraction: None)
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    p = draw_parameters(rng)
    grid = mesh_grid(p)
    report("terrain", 0.0)
    scene = build_random_scene(p, grid, rng)
    head = {"generator": "dvf-geo simulate", "preset": "random", "seed": seed,
            "random_parameters": p, "mesh_grid_m": grid,
            "timings_s": {"scene": time.perf_counter() - t0}}
    origin = random_origin(rng)
    sc = p["scanner"]
    toe = float(scene.height(p["width_m"] / 2, 0.0))
    first = np.array([p["width_m"] / 2 + sc["lateral_m"], -sc["distance_m"], toe + sc["height_m"]])
    setups = [first] + ([first + [sc["setup_offset_m"], 0.0, 0.0]] if sc["setups"] == 2 else [])
    stations, lights = epoch_setups(rng, setups, n_epochs)
    timeline = Timeline.draw(scene, n_epochs, rng) if n_epochs > 2 else None
    texel = float(np.clip(0.5 * p["resolution_m"], 0.01, 0.1))
    return acquire(out, scene, stations, lights, rng, origin, p["points"], IMAGE_SIZE,
                   pose_error_px, report, images, head, lambda: time.perf_counter() - t0, texel,
                   timeline)
