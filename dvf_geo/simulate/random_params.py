"""Parameters of the random scene family: their ranges and the sampler.

:data:`RANGES` documents every drawn quantity (docs/simulator.md lists them); a value
is drawn uniformly in its range unless :data:`LOG_UNIFORM` names it. Positions are in the
slope's local frame (x east across the slope, y north up it, from the toe's west corner).
"""

from __future__ import annotations

import numpy as np

#: (low, high) of each drawn quantity; counts are inclusive integer ranges.
RANGES: dict[str, tuple[float, float]] = {
    # sampling and extent
    "resolution_m": (0.03, 0.4),          # mean resolution (nearest-neighbour distance)
    "points": (80_000, 400_000),          # source points per epoch (all set-ups)
    "aspect": (0.6, 1.6),                 # plan length (up the slope) / width
    # scanner
    "distance_m": (30.0, 250.0),          # station 1 in front of the toe
    "scanner_height_m": (2.0, 40.0),      # above the toe
    "setups": (1, 2),                     # set-ups per epoch
    "setup_offset_frac": (0.2, 0.6),      # second set-up's lateral offset / width
    # terrain
    "slope_deg": (15.0, 50.0),            # mean slope angle
    "concavity": (0.0, 0.1),              # steepening up the slope, x length
    "relief_frac": (0.004, 0.03),         # large-scale undulation (std) / length
    "roughness_m": (0.005, 0.4),          # std of the fractal roughness (2 cells .. 10 m)
    "roughness_beta": (1.6, 3.4),         # its spectral slope (low: blocky, high: meadow)
    "ledges": (0, 4),                     # steps across the slope
    "ledge_height_m": (0.2, 2.5),         # height of a step
    "ledge_width_m": (0.05, 1.0),         # width of the step's face (sharpness)
    # slide
    "slide_max_m": (0.1, 5.0),            # at most half the slide's shorter half-axis
    "slide_a_frac": (0.15, 0.35),         # half-axes / width, length
    "slide_b_frac": (0.2, 0.4),           # (a across, b up the slope)
    "slide_veer_deg": (0.0, 40.0),        # largest turn of the direction from downslope
    "slide_strain": (-0.6, 0.6),          # > 0: toe faster (stretching), < 0: compression
    "slide_sink": (0.0, 0.2),             # head sinks, toe bulges (x the largest motion)
    "patch_frac": (0.25, 0.4),            # geometry- and texture-poor patches / slide axes
    # rigid blocks
    "blocks": (0, 2),                     # p 0.2, 0.6, 0.2
    "block_size_frac": (0.06, 0.2),       # long side / shorter slope extent
    "block_aspect": (1.0, 3.0),           # long / short side
    "block_thickness_m": (0.3, 3.0),      # at most half the short side
    "block_edge_frac": (0.0, 0.4),        # edge (transition) zone / short side; 0: sharp
    "block_move_m": (0.2, 4.0),           # translation
    "block_rotation_deg": (0.0, 10.0),    # either sense
    "block_tilt": (0.0, 0.5),             # horizontal part of the rotation axis
    "direction_deg": (-30.0, 30.0),       # motion's plan direction from downslope
    # boulders
    "boulder_groups": (0, 20),            # drawn; fewer where they do not fit
    "cluster_members": (2, 4),            # a group is a touching cluster with p 0.3
    "boulder_size_m": (0.5, 4.0),         # longest axis, at most 0.15 x shorter extent
    "boulder_axis_b": (0.55, 1.0),        # middle / longest axis
    "boulder_axis_c": (0.4, 1.0),         # vertical / longest axis
    "boulder_burial": (0.03, 0.55),       # share of its height below ground (< 0.15 perched)
    "boulder_move_m": (0.0, 4.0),         # own motion on top of the ground's at its base
    "boulder_roll_deg": (0.0, 40.0),      # about the horizontal across its path
    # vegetation clutter
    "clutter_cover": (0.0, 0.04),         # share of the slope under shrubs (0 with p 0.25)
    "shrub_radius_m": (0.15, 1.0),        # the scene's smallest and largest shrub
    "shrub_growth": (0.7, 1.4),           # size epoch 2 / epoch 1
    "leaf_jitter_m": (0.02, 0.2),         # leaves move that much between epochs
    "shrub_turnover": (0.0, 0.3),         # share of shrubs present in one epoch only
}
LOG_UNIFORM = {"resolution_m", "points", "roughness_m", "slide_max_m", "distance_m"}
SHAPES = ("ellipsoidal", "faceted", "angular")
#: Mean nearest-neighbour distance / density spacing sqrt(area / points) of the scans, by
#: set-ups (one: a regular angular grid stretched along the slope; two: interleaved grids).
NN_RATIO = {1: 0.75, 2: 0.6}
#: Most shrubs on a slope (a cap on the clutter's triangles).
MAX_SHRUBS = 600


def _draw(rng: np.random.Generator, key: str) -> float:
    lo, hi = RANGES[key]
    if key in LOG_UNIFORM:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    if isinstance(lo, int) and isinstance(hi, int):
        return int(rng.integers(lo, hi + 1))
    return float(rng.uniform(lo, hi))


def draw_parameters(rng: np.random.Generator) -> dict:
    """Draw one scene of the random family (plain JSON types, metres and degrees)."""
    g = lambda key: _draw(rng, key)
    res, points = g("resolution_m"), round(g("points"))
    aspect, slope, setups = g("aspect"), g("slope_deg"), g("setups")
    # points = slope area / spacing^2, the slope area being plan area / cos(slope)
    spacing = res / NN_RATIO[setups]
    area = points * spacing ** 2 * np.cos(np.deg2rad(slope))
    width = float(np.sqrt(area / aspect))
    length = float(aspect * width)
    p: dict = {"resolution_m": res, "spacing_m": spacing, "points": points, "width_m": width,
               "length_m": length, "slope_deg": slope}
    p["scanner"] = {"distance_m": g("distance_m"), "height_m": g("scanner_height_m"),
                    "lateral_m": float(rng.uniform(-0.1, 0.1) * width), "setups": setups}
    if p["scanner"]["setups"] == 2:
        p["scanner"]["setup_offset_m"] = float(rng.choice([-1, 1]) * g("setup_offset_frac")
                                               * width)
    ledges = [{"y_m": float(rng.uniform(0.1, 0.9) * length),
               "x_range_m": sorted(float(v) for v in rng.uniform(0, width, 2)),
               "tilt": float(rng.uniform(-0.15, 0.15)), "height_m": g("ledge_height_m"),
               "width_m": g("ledge_width_m")} for _ in range(g("ledges"))]
    p["terrain"] = {"concavity": g("concavity"), "relief_m": g("relief_frac") * length,
                    "roughness_m": g("roughness_m"), "roughness_beta": g("roughness_beta"),
                    "ledges": ledges}
    a, b = g("slide_a_frac") * width, g("slide_b_frac") * length
    slide = {"cx": float(rng.uniform(0.3, 0.7) * width), "cy": float(rng.uniform(0.35, 0.65)
             * length), "a": a, "b": b, "angle": float(rng.uniform(-0.3, 0.3)),
             "max_m": min(g("slide_max_m"), 0.5 * min(a, b)), "veer_deg": g("slide_veer_deg"),
             "strain": g("slide_strain"), "sink": g("slide_sink")}
    for name, side in (("geometry_poor", -1), ("texture_poor", 1)):
        if rng.random() < 0.6:
            f = g("patch_frac")
            slide[name] = {"cx": slide["cx"] + side * 0.45 * a, "cy": slide["cy"]
                           + float(rng.uniform(-0.2, 0.2)) * b, "a": f * a, "b": f * b,
                           "angle": float(rng.uniform(-0.5, 0.5))}
    p["slide"] = slide
    p["blocks"] = _draw_blocks(rng, g, width, length)
    p["boulder_groups"] = _draw_boulders(rng, g, width, length, p["blocks"], slide)
    cover = 0.0 if rng.random() < 0.25 else g("clutter_cover")
    radius = sorted(_draw(rng, "shrub_radius_m") for _ in range(2))
    n = int(min(MAX_SHRUBS, round(cover * width * length / (np.pi * np.mean(radius) ** 2))))
    p["clutter"] = {"cover": cover, "shrubs": n, "radius_m": radius, "growth": g("shrub_growth"),
                    "leaf_jitter_m": g("leaf_jitter_m"), "turnover": g("shrub_turnover")}
    return p


def _footprints(blocks: list[dict]) -> list[tuple[float, float, float]]:
    """(x, y, radius) circles around the blocks, their motion included."""
    return [(b["cx"], b["cy"], 0.5 * np.hypot(*b["size_m"]) + b["edge_m"] + b["move_m"])
            for b in blocks]


def _draw_blocks(rng, g, width: float, length: float) -> list[dict]:
    n = int(rng.choice([0, 1, 1, 1, 2]))
    blocks: list[dict] = []
    for _ in range(20 * n):
        if len(blocks) == n:
            break
        su = g("block_size_frac") * min(width, length)
        sv = su / g("block_aspect")
        block = {"cx": float(rng.uniform(0.15, 0.85) * width),
                 "cy": float(rng.uniform(0.2, 0.8) * length), "size_m": [su, sv],
                 "yaw": float(rng.uniform(-np.pi, np.pi)),
                 "thickness_m": min(g("block_thickness_m"), 0.5 * sv),
                 "edge_m": g("block_edge_frac") * sv, "move_m": g("block_move_m"),
                 "rotation_deg": g("block_rotation_deg") * float(rng.choice([-1, 1])),
                 "tilt": [float(v) for v in rng.uniform(-1, 1, 2) * g("block_tilt")],
                 "direction_deg": g("direction_deg")}
        x, y, r = _footprints([block])[0]
        if all(np.hypot(x - bx, y - by) > r + br for bx, by, br in _footprints(blocks)):
            blocks.append(block)
    return blocks


def _draw_boulders(rng, g, width: float, length: float, blocks: list[dict],
                   slide: dict) -> list[dict]:
    """Groups of boulders (one, or a touching cluster), clear of the blocks and each other;
    with p 0.4 a group stands on the slide body (and rides on it)."""
    taken = list(_footprints(blocks))
    n = g("boulder_groups")
    top = min(RANGES["boulder_size_m"][1], 0.15 * min(width, length))
    groups = []
    for _ in range(10 * n):
        if len(groups) == n:
            break
        k = g("cluster_members") if rng.random() < 0.3 else 1
        members = []
        for _ in range(k):
            size = float(rng.uniform(RANGES["boulder_size_m"][0], max(top, 0.5)))
            members.append({"size_m": size, "axes": [1.0, g("boulder_axis_b"),
                                                     g("boulder_axis_c")],
                            "shape": str(rng.choice(SHAPES)), "yaw": float(rng.uniform(0, 6.3)),
                            "bearing": float(rng.uniform(0, 2 * np.pi))})
        still = bool(rng.random() < 0.35)
        if rng.random() < 0.4:         # on the slide: a point of its ellipse (r < 0.8)
            r, phi = 0.8 * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
            u, v = r * slide["a"] * np.cos(phi), r * slide["b"] * np.sin(phi)
            c, s = np.cos(slide["angle"]), np.sin(slide["angle"])
            x, y = slide["cx"] + c * u - s * v, slide["cy"] + s * u + c * v
        else:
            x, y = rng.uniform(0.06, 0.94) * width, rng.uniform(0.1, 0.9) * length
        group = {"x": float(x), "y": float(y), "members": members,
                 "burial": g("boulder_burial"), "still": still,
                 "move_m": 0.0 if still else g("boulder_move_m"),
                 "roll_deg": 0.0 if still else g("boulder_roll_deg"),
                 "turn_deg": 0.0 if still else float(rng.uniform(-12.0, 12.0)),
                 "roll_axis_z": float(rng.uniform(-0.2, 0.2)),
                 "direction_deg": g("direction_deg")}
        reach = sum(m["size_m"] for m in members) + group["move_m"]
        if all(np.hypot(group["x"] - x, group["y"] - y) > reach + r for x, y, r in taken):
            groups.append(group)
            taken.append((group["x"], group["y"], reach))
    return groups
