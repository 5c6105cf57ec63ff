"""Simulated landslide slope: fractal terrain, moving parts and their true motion.

Everything here is in a local metric frame (x east, y north, z up) whose origin is added
in float64 when points are written. Each surface carries its vertices at both epochs (an
epoch in between of a series: a share of that motion), so the true displacement of any
surface point is the barycentric interpolation of its triangle's vertex displacements.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .texture import fractal_noise

#: Region codes written with the ground truth.
#: ``still_boulder``: a boulder that does not move relative to the ground under it (random
#: scenes); ``clutter``: vegetation that is not the same surface in both epochs (no truth,
#: left out of the scores like outliers).
REGIONS = {0: "stable", 1: "slide", 2: "rigid_block", 3: "boulder", 4: "geometry_poor",
           5: "texture_poor", 6: "still_boulder", 254: "clutter", 255: "outlier"}
STABLE, SLIDE, BLOCK, BOULDER, GEOMETRY_POOR, TEXTURE_POOR, OUTLIER = 0, 1, 2, 3, 4, 5, 255
STILL_BOULDER, CLUTTER = 6, 254
#: Regions without a true displacement (NaN, DVFLevel 0).
NO_TRUTH = (CLUTTER, OUTLIER)


@dataclass
class Surface:
    """A triangle mesh with its vertex positions at both epochs.

    Parameters
    ----------
    name
        What it is (terrain, block, boulder-3, ...).
    v1, v2
        (V, 3) float64 vertex positions at epoch 1 and epoch 2.
    tri
        (T, 3) int32 vertex indices.
    region
        (T,) uint8 region code of each triangle.
    uv
        (V, 2) texture coordinates in metres (they move with the surface).
    """

    name: str
    v1: np.ndarray
    v2: np.ndarray
    tri: np.ndarray
    region: np.ndarray
    uv: np.ndarray

    def vertices(self, epoch: int) -> np.ndarray:
        """Vertex positions at epoch 1 or 2."""
        return self.v1 if epoch == 1 else self.v2

    def at(self, fraction: float) -> np.ndarray:
        """Vertex positions when ``fraction`` (0..1) of the motion v1 -> v2 has happened
        (exactly ``v1`` at 0 and ``v2`` at 1)."""
        if fraction == 0.0:
            return self.v1
        if fraction == 1.0:
            return self.v2
        return self.v1 + fraction * (self.v2 - self.v1)


@dataclass
class Scene:
    """The slope: surfaces, terrain height grid and a description of its regions."""

    width: float
    length: float
    surfaces: list[Surface]
    grid_x: np.ndarray
    grid_y: np.ndarray
    heights: np.ndarray
    info: dict = field(default_factory=dict)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear terrain height (epoch 1) at plan positions."""
        return self.sample(self.heights, x, y)

    def sample(self, values: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of a (ny, nx) grid of ``values`` at plan positions."""
        g = self.grid_x[1] - self.grid_x[0]
        fx = np.clip((np.asarray(x) - self.grid_x[0]) / g, 0, len(self.grid_x) - 1.001)
        fy = np.clip((np.asarray(y) - self.grid_y[0]) / g, 0, len(self.grid_y) - 1.001)
        i, j = np.floor(fx).astype(int), np.floor(fy).astype(int)
        a, b = fx - i, fy - j
        h = values
        return ((h[j, i] * (1 - a) + h[j, i + 1] * a) * (1 - b)
                + (h[j + 1, i] * (1 - a) + h[j + 1, i + 1] * a) * b)


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _ellipse_r(x, y, e: dict) -> np.ndarray:
    c, s = np.cos(e["angle"]), np.sin(e["angle"])
    dx, dy = x - e["cx"], y - e["cy"]
    u, v = c * dx + s * dy, -s * dx + c * dy
    return np.sqrt((u / e["a"]) ** 2 + (v / e["b"]) ** 2)


def _grid_triangles(ny: int, nx: int) -> np.ndarray:
    idx = np.arange(ny * nx).reshape(ny, nx)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])]).astype(np.int32)


def _noise_grid(ny: int, nx: int, beta: float, rng, min_period: float,
                max_period: float | None = None) -> np.ndarray:
    size = int(2 ** np.ceil(np.log2(max(nx, ny))))
    field = fractal_noise(size, beta, rng, min_period, max_period)[:ny, :nx]
    return field.astype(np.float64)


def _rot_z(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_deg(R: np.ndarray) -> float:
    """Angle (degrees) of a rotation matrix."""
    return float(np.rad2deg(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def _rot_axis(axis: np.ndarray, theta: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def build_scene(width: float, length: float, grid: float, rng: np.random.Generator,
                max_slide: float = 3.0, n_boulders: int = 10) -> Scene:
    """Build a slope with a slide, a rigid block, boulders and two special patches.

    Parameters
    ----------
    width, length
        Plan extent (east, north) in metres; the slope rises to the north.
    grid
        Terrain mesh spacing in metres.
    rng
        Random generator (all randomness of the scene).
    max_slide
        Largest displacement of the slide body in metres.
    n_boulders
        Number of moving boulders.
    """
    xs = np.arange(0.0, width + grid / 2, grid)
    ys = np.arange(0.0, length + grid / 2, grid)
    nx, ny = len(xs), len(ys)
    X, Y = np.meshgrid(xs, ys)
    slope = np.tan(np.deg2rad(rng.uniform(28.0, 36.0)))
    trend = Y * slope + 0.06 * length * (Y / length) ** 2
    low = 2.5 * _noise_grid(ny, nx, 4.0, rng, 20.0 / grid)
    # Surface roughness in bands, as on debris and rock: metre-scale relief and stones.
    mid = 0.25 * _noise_grid(ny, nx, 3.0, rng, 1.2 / grid, 10.0 / grid)
    fine = 0.06 * _noise_grid(ny, nx, 2.0, rng, 2.0, 1.5 / grid)
    smooth = trend + low

    jit = lambda s: rng.uniform(-s, s)  # noqa: E731
    slide = dict(cx=width * (0.33 + jit(0.04)), cy=length * (0.55 + jit(0.04)),
                 a=width * 0.21, b=length * 0.30, angle=jit(0.2))
    geo_poor = dict(cx=slide["cx"] - 0.45 * slide["a"], cy=slide["cy"] - 0.05 * slide["b"],
                    a=0.34 * slide["a"], b=0.30 * slide["b"], angle=jit(0.5))
    snow = dict(cx=slide["cx"] + 0.42 * slide["a"], cy=slide["cy"] + 0.2 * slide["b"],
                a=0.34 * slide["a"], b=0.30 * slide["b"], angle=jit(0.5))
    heights = flat_patch(X, Y, smooth, smooth + mid + fine, geo_poor)

    # Slide displacement: downslope along the smooth surface, tapering to zero at the rim.
    r = _ellipse_r(X, Y, slide)
    taper = np.where(r < 1.0, (1.0 - r ** 2) ** 2, 0.0)
    modul = 0.75 + 0.25 * _noise_grid(ny, nx, 4.0, rng, 15.0 / grid).clip(-1, 1)
    fan = np.deg2rad(12.0) * (X - slide["cx"]) / slide["a"]
    mag = max_slide * taper * modul
    d, gx, gy = downslope_field(smooth, grid, mag, fan)
    d[..., 2] -= 0.12 * max_slide * taper * (Y - slide["cy"]) / slide["b"]  # head sinks, toe bulges

    terrain = terrain_surface(X, Y, heights, d, [(slide, SLIDE), (geo_poor, GEOMETRY_POOR),
                                                 (snow, TEXTURE_POOR)])
    scene = Scene(width, length, [terrain], xs, ys, heights)

    block = _make_block(scene, rng, grid, gx, gy)
    scene.surfaces.append(block["surface"])
    boulders = _make_boulders(scene, rng, grid, n_boulders, slide, block, gx, gy)
    scene.info = {"slope_deg": float(np.rad2deg(np.arctan(slope))), "slide": slide,
                  "slide_max_displacement": float(np.abs(mag).max()),
                  "geometry_poor": geo_poor, "texture_poor": snow,
                  "rigid_block": {k: v for k, v in block.items() if k != "surface"},
                  "boulders": boulders}
    return scene


def flat_patch(X: np.ndarray, Y: np.ndarray, smooth: np.ndarray, full: np.ndarray,
               patch: dict) -> np.ndarray:
    """Heights ``full`` with a geometry-poor ``patch`` (ellipse): there the smooth surface's
    best-fitting plane, blended in over the outer quarter of its radius."""
    r_geo = _ellipse_r(X, Y, patch)
    w_flat = _smoothstep((1.25 - r_geo) / 0.25)
    inside = r_geo < 1.25
    A = np.column_stack([X[inside], Y[inside], np.ones(inside.sum())])
    coef = np.linalg.lstsq(A, smooth[inside], rcond=None)[0]
    plane = coef[0] * X + coef[1] * Y + coef[2]
    return (1.0 - w_flat) * full + w_flat * plane


def downslope_field(smooth: np.ndarray, grid: float, mag: np.ndarray, turn: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ny, nx, 3) displacement of length ``mag`` along the ``smooth`` surface's fall line
    turned by ``turn`` (rad, about the vertical); also the surface's gradients gx, gy."""
    gy, gx = np.gradient(smooth, grid)
    gnorm = np.hypot(gx, gy) + 1e-9
    tx, ty = -gx / gnorm, -gy / gnorm
    tx, ty = np.cos(turn) * tx - np.sin(turn) * ty, np.sin(turn) * tx + np.cos(turn) * ty
    d = np.stack([tx, ty, -gnorm], axis=-1) / np.sqrt(1 + gnorm ** 2)[..., None]
    d *= mag[..., None]
    return d, gx, gy


def terrain_surface(X: np.ndarray, Y: np.ndarray, heights: np.ndarray, d: np.ndarray,
                    patches: list[tuple[dict, int]]) -> Surface:
    """The terrain mesh moved by ``d``; triangles inside each (ellipse, code) patch, later
    ones on top, get its region code (the rest is stable)."""
    ny, nx = heights.shape
    v1 = np.column_stack([X.ravel(), Y.ravel(), heights.ravel()])
    v2 = v1 + d.reshape(-1, 3)
    tri = _grid_triangles(ny, nx)
    cen = v1[tri].mean(axis=1)
    region = np.zeros(len(tri), dtype=np.uint8)
    for ellipse, code in patches:
        region[_ellipse_r(cen[:, 0], cen[:, 1], ellipse) < 1.0] = code
    return Surface("terrain", v1, v2, tri, region, v1[:, :2].copy())


def _downslope(scene: Scene, gx: np.ndarray, gy: np.ndarray, x: float, y: float) -> np.ndarray:
    g = scene.grid_x[1] - scene.grid_x[0]
    i = int(np.clip(round(x / g), 0, len(scene.grid_x) - 1))
    j = int(np.clip(round(y / g), 0, len(scene.grid_y) - 1))
    v = np.array([-gx[j, i], -gy[j, i], -(gx[j, i] ** 2 + gy[j, i] ** 2)])
    return v / np.linalg.norm(v)


def _make_block(scene: Scene, rng, grid: float, gx, gy) -> dict:
    """A raised rock slab that slides rigidly downslope and turns slightly."""
    W, L = scene.width, scene.length
    cx, cy = W * (0.76 + rng.uniform(-0.03, 0.03)), L * (0.45 + rng.uniform(-0.04, 0.04))
    su, sv = 0.13 * W, 0.10 * L
    yaw = rng.uniform(-0.35, 0.35)
    U, V = slab_grid(su, sv, grid)
    thick = 1.0 + 0.25 * _noise_grid(*U.shape, 3.0, rng, 2.0 / grid) * 0.2
    verts, tri, uv = slab_mesh(scene, cx, cy, yaw, U, V, thick)
    distance = rng.uniform(1.0, 2.0)
    theta = np.deg2rad(rng.uniform(1.5, 4.0)) * rng.choice([-1, 1])
    t = _downslope(scene, gx, gy, cx, cy) * distance
    centre = np.array([cx, cy, float(scene.height(cx, cy))])
    R = _rot_z(theta)
    v2 = (verts - centre) @ R.T + centre + t
    region = np.full(len(tri), BLOCK, dtype=np.uint8)
    surface = Surface("rigid_block", verts, v2, tri, region, uv)
    return {"surface": surface, "centre": centre.tolist(), "size": [su, sv], "yaw": yaw,
            "translation": t.tolist(), "rotation_deg": float(np.rad2deg(theta))}


def slab_grid(su: float, sv: float, grid: float) -> tuple[np.ndarray, np.ndarray]:
    """Local (u, v) grid of a slab's top, of about ``grid`` spacing, centred on zero."""
    us = np.linspace(-su / 2, su / 2, max(int(su / grid), 2) + 1)
    vs = np.linspace(-sv / 2, sv / 2, max(int(sv / grid), 2) + 1)
    return np.meshgrid(us, vs)


def slab_mesh(scene: Scene, cx: float, cy: float, yaw: float, U: np.ndarray, V: np.ndarray,
              thick: np.ndarray, bevel: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A slab standing ``thick`` above the terrain with walls down into it.

    ``bevel`` (m) moves the walls' feet outwards: 0 gives vertical walls and sharp edges,
    more a sloping edge zone that meets the ground that far out. Returns (verts, tri, uv).
    """
    c, s = np.cos(yaw), np.sin(yaw)
    x, y = cx + c * U - s * V, cy + s * U + c * V
    ground = scene.height(x, y)
    top = np.column_stack([x.ravel(), y.ravel(), (ground + thick).ravel()])
    nv, nu = U.shape
    idx = np.arange(nv * nu).reshape(nv, nu)
    ring = np.concatenate([idx[0, :], idx[1:, -1], idx[-1, -2::-1], idx[-2:0:-1, 0]])
    bottom = top[ring].copy()
    if bevel:
        u, v = U.ravel()[ring], V.ravel()[ring]
        ou = np.where(np.isclose(np.abs(u), U.max()), np.sign(u), 0.0)
        ov = np.where(np.isclose(np.abs(v), V.max()), np.sign(v), 0.0)
        bottom[:, 0] += bevel * (c * ou - s * ov)
        bottom[:, 1] += bevel * (s * ou + c * ov)
    bottom[:, 2] = scene.height(bottom[:, 0], bottom[:, 1]) - 0.5
    verts = np.vstack([top, bottom])
    nb = len(ring)
    k = np.arange(nb)
    t0, t1 = ring[k], ring[(k + 1) % nb]
    b0, b1 = len(top) + k, len(top) + (k + 1) % nb
    walls = np.concatenate([np.column_stack([t0, b0, b1]), np.column_stack([t0, b1, t1])])
    tri = np.vstack([_grid_triangles(nv, nu), walls]).astype(np.int32)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(top[ring], axis=0), axis=1))])
    uv = np.vstack([top[:, :2] + [517.0, 311.0],
                    np.column_stack([arc + 733.0, bottom[:, 2]])])
    uv[ring] = np.column_stack([arc + 733.0, top[ring, 2]])
    return verts, tri, uv


def _rock_mesh(rng, radius: float, grid: float, axes: tuple[float, float, float] = (1.0, 1.0, 0.75),
               relief: float = 0.12) -> tuple[np.ndarray, np.ndarray]:
    """A rough icosphere of about ``grid`` edge length, scaled by ``axes`` (default: slightly
    flattened) with bumps of ``relief`` of the radius."""
    import open3d as o3d

    levels = int(np.clip(np.ceil(np.log2(max(radius * 1.1 / grid, 1.0))), 1, 6))
    mesh = o3d.geometry.TriangleMesh.create_icosahedron(1.0).subdivide_loop(levels)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    bump = np.zeros(len(v))
    for k in range(2, 9):
        direction = rng.standard_normal(3)
        bump += rng.uniform(0.3, 1.0) / k * np.sin(k * 1.7 * v @ direction + rng.uniform(0, 6.3))
    v *= (radius * (1.0 + relief * bump / np.abs(bump).max()))[:, None]
    v *= np.asarray(axes)
    return v, np.asarray(mesh.triangles, dtype=np.int32)


def _make_boulders(scene: Scene, rng, grid, n: int, slide: dict, block: dict, gx, gy) -> list:
    """Boulders on stable ground that roll downslope (translation + rotation)."""
    W, L = scene.width, scene.length
    bc, (su, sv) = np.array(block["centre"]), block["size"]
    placed: list[tuple[np.ndarray, float]] = []
    info = []
    for i in range(20 * n):
        if len(placed) == n:
            break
        radius = rng.uniform(1.2, 3.0)
        x, y = rng.uniform(0.08 * W, 0.92 * W), rng.uniform(0.1 * L, 0.85 * L)
        down = _downslope(scene, gx, gy, x, y)
        dist = rng.uniform(1.0, 4.0)
        plan = down[:2] / np.linalg.norm(down[:2])
        a = rng.uniform(-0.35, 0.35)
        plan = np.array([np.cos(a) * plan[0] - np.sin(a) * plan[1],
                         np.sin(a) * plan[0] + np.cos(a) * plan[1]])
        x2, y2 = x + plan[0] * dist, y + plan[1] * dist
        ok = all(_ellipse_r(px, py, slide) > 1.0 + 2.5 * radius / slide["a"]
                 and np.hypot(px - bc[0], py - bc[1]) > 0.6 * np.hypot(su, sv) + 2 * radius
                 and 0.04 * W < px < 0.96 * W and 0.06 * L < py < 0.9 * L
                 for px, py in ((x, y), (x2, y2)))
        ok = ok and all(np.hypot(x - c[0], y - c[1]) > 2.5 * (radius + rp) + dist
                        for c, rp in placed)
        if not ok:
            continue
        v, tri = _rock_mesh(rng, radius, grid)
        c1 = np.array([x, y, float(scene.height(x, y)) + 0.45 * radius])
        c2 = np.array([x2, y2, float(scene.height(x2, y2)) + 0.45 * radius])
        # Partly buried boulders ride and tilt with the ground rather than roll freely:
        # a tilt of 5-30 degrees about a mostly horizontal axis, and a turn about the vertical.
        axis = np.array([-plan[1], plan[0], rng.uniform(-0.3, 0.3)])
        R = _rot_z(rng.uniform(-0.25, 0.25)) @ _rot_axis(axis, np.deg2rad(rng.uniform(5, 30)))
        v1 = v + c1
        v2 = v @ R.T + c2
        uv = v[:, :2] + 0.6 * v[:, 2:3] * np.array([1.0, -1.0]) + [1000.0 + 37 * i, 90.0 * i]
        scene.surfaces.append(Surface(f"boulder-{len(placed)}", v1, v2, tri,
                                      np.full(len(tri), BOULDER, dtype=np.uint8), uv))
        placed.append((c1, radius))
        info.append({"centre": c1.tolist(), "radius": radius, "translation": (c2 - c1).tolist(),
                     "rotation_deg": rotation_deg(R)})
    return info
