"""Ray-cast sensors of the simulator: the laser scanner and its built-in camera."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..camera import Camera, ImagePose
from .scene import OUTLIER, TEXTURE_POOR, Scene
from .texture import SNOW, Lighting, Texture, to_display

_SKY_TOP = np.array([0.35, 0.52, 0.85], dtype=np.float32)
_SKY_LOW = np.array([0.75, 0.80, 0.88], dtype=np.float32)


@dataclass
class Hits:
    """Ray hits on the merged scene mesh (only rays that hit)."""

    ray: np.ndarray    # index of the ray
    t: np.ndarray      # range along the unit ray, float64
    tri: np.ndarray    # merged triangle index
    bary: np.ndarray   # (N, 3) barycentric weights of the triangle's vertices
    normal: np.ndarray  # (N, 3) unit normals facing the ray origin


class Caster:
    """The scene of one epoch, merged into one mesh, ready for ray casting.

    Parameters
    ----------
    scene
        The simulated slope.
    epoch
        1 or 2: which vertex positions to cast against.
    fractions
        Instead of ``epoch``: each surface's share (0..1) of its motion v1 -> v2 (an epoch
        of a series, :meth:`Surface.at`).
    """

    def __init__(self, scene: Scene, epoch: int = 1,
                 fractions: Sequence[float] | None = None) -> None:
        import open3d as o3d

        surfaces = scene.surfaces
        if fractions is None:
            fractions = [0.0 if epoch == 1 else 1.0] * len(surfaces)
        offsets = np.cumsum([0] + [len(s.v1) for s in surfaces])
        self.v1 = np.vstack([s.v1 for s in surfaces])
        self.v2 = np.vstack([s.v2 for s in surfaces])
        self.uv = np.vstack([s.uv for s in surfaces])
        self.tri = np.vstack([s.tri + o for s, o in zip(surfaces, offsets)])
        self.region = np.concatenate([s.region for s in surfaces])
        #: index in ``scene.surfaces`` of each merged triangle
        self.surface = np.repeat(np.arange(len(surfaces), dtype=np.int32),
                                 [len(s.tri) for s in surfaces])
        self.vertices = np.vstack([s.at(f) for s, f in zip(surfaces, fractions)])
        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                                  o3d.core.Tensor(self.tri.astype(np.uint32)))

    def cast(self, origins: np.ndarray, dirs: np.ndarray, chunk: int = 2_000_000) -> Hits:
        """Cast unit rays (local frame) and return the hits; origins broadcast."""
        origins = np.broadcast_to(origins, dirs.shape)
        parts = []
        for s in range(0, len(dirs), chunk):
            o, d = origins[s:s + chunk], dirs[s:s + chunk]
            rays = np.hstack([o, d]).astype(np.float32)
            ans = self._scene.cast_rays(self._o3d.core.Tensor(rays))
            t = ans["t_hit"].numpy()
            ok = np.isfinite(t)
            uv = ans["primitive_uvs"].numpy()[ok].astype(np.float64)
            n = ans["primitive_normals"].numpy()[ok].astype(np.float64)
            n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
            n *= -np.sign(np.einsum("ij,ij->i", n, d[ok]))[:, None]
            bary = np.column_stack([1.0 - uv.sum(axis=1), uv])
            parts.append(Hits(np.flatnonzero(ok) + s, t[ok].astype(np.float64),
                              ans["primitive_ids"].numpy()[ok].astype(np.int64), bary, n))
        return Hits(*(np.concatenate([getattr(p, f) for p in parts])
                      for f in ("ray", "t", "tri", "bary", "normal")))

    def interp(self, values: np.ndarray, hits: Hits) -> np.ndarray:
        """Interpolate per-vertex ``values`` at the hits."""
        corners = values[self.tri[hits.tri]]            # (N, 3, k)
        return np.einsum("ij,ijk->ik", hits.bary, corners)

    def lit(self, points: np.ndarray, normals: np.ndarray, sun: np.ndarray) -> np.ndarray:
        """True where the sun is not blocked (cast-shadow test)."""
        start = points + normals * 0.05
        dirs = np.broadcast_to(sun, start.shape)
        rays = np.hstack([start, dirs]).astype(np.float32)
        t = self._scene.cast_rays(self._o3d.core.Tensor(rays))["t_hit"].numpy()
        return ~np.isfinite(t)

    def radiance(self, hits: Hits, points: np.ndarray, texture: Texture,
                 lighting: Lighting) -> np.ndarray:
        """Linear RGB of the surface at the hits under an epoch's lighting."""
        albedo = texture.sample(self.interp(self.uv, hits))
        snow = self.region[hits.tri] == TEXTURE_POOR
        albedo[snow] = SNOW * (1.0 + 0.01 * (albedo[snow].mean(axis=1, keepdims=True) - 0.4))
        lit = self.lit(points, hits.normal, lighting.sun)
        return lighting.shade(albedo, hits.normal, lit)


@dataclass
class Scan:
    """One epoch's TLS points (local frame) and what is known of them."""

    xyz: np.ndarray          # measured points, float64
    true_xyz: np.ndarray     # noise-free surface points
    displacement: np.ndarray  # true displacement epoch 1 -> 2 of that surface point
    region: np.ndarray       # uint8 region code (OUTLIER for outliers)
    rgb: np.ndarray          # float32 display colours in [0, 1]
    intensity: np.ndarray    # uint16
    surface: np.ndarray      # index in scene.surfaces of the surface hit


def angular_grid(az: tuple[float, float], el: tuple[float, float], step: float,
                 phase: tuple[float, float]) -> np.ndarray:
    """Unit ray directions on a scanner's azimuth/elevation grid (azimuth from north)."""
    a = np.arange(az[0] + phase[0] * step, az[1], step)
    e = np.arange(el[0] + phase[1] * step, el[1], step)
    A, E = np.meshgrid(a, e)
    A, E = A.ravel(), E.ravel()
    return np.column_stack([np.sin(A) * np.cos(E), np.cos(A) * np.cos(E), np.sin(E)])


def scan(caster: Caster, station: np.ndarray, dirs: np.ndarray, rng: np.random.Generator,
         texture: Texture, lighting: Lighting, range_noise: tuple[float, float] = (0.003, 2e-5),
         outlier_fraction: float = 5e-4) -> Scan:
    """Simulate a TLS scan: ray cast, range noise, outliers, colours and intensity.

    Parameters
    ----------
    caster
        The epoch's scene.
    station
        Scanner position (local frame).
    dirs
        Unit ray directions (see :func:`angular_grid`).
    rng
        Random generator.
    texture, lighting
        Surface albedo and the epoch's light (points are coloured like the scanner's
        camera sees them).
    range_noise
        (constant, proportional) standard deviation of the range, metres and m/m.
    outlier_fraction
        Share of points replaced by gross range errors.
    """
    origins = np.broadcast_to(station, dirs.shape)
    hits = caster.cast(origins, dirs)
    d = dirs[hits.ray]
    # The noise-free point on the mesh, through barycentrics (float64 exact).
    true_xyz = caster.interp(caster.vertices, hits)
    rng_t = np.linalg.norm(true_xyz - station, axis=1)
    sigma = range_noise[0] + range_noise[1] * rng_t
    measured = station + d * (rng_t + rng.standard_normal(len(rng_t)) * sigma)[:, None]
    region = caster.region[hits.tri].copy()
    disp = caster.interp(caster.v2 - caster.v1, hits)
    n_out = int(round(outlier_fraction * len(hits.t)))
    if n_out:
        k = rng.choice(len(hits.t), n_out, replace=False)
        factor = np.where(rng.random(n_out) < 0.7, rng.uniform(0.3, 0.95, n_out),
                          1.0 + rng.uniform(0.01, 0.05, n_out))
        measured[k] = station + d[k] * (rng_t[k] * factor)[:, None]
        region[k] = OUTLIER
        disp[k] = np.nan
    rad = caster.radiance(hits, true_xyz, texture, lighting)
    rgb = (np.round(to_display(rad) * 255) / 255).astype(np.float32)
    cos_inc = np.abs(np.einsum("ij,ij->i", hits.normal, d))
    refl = (rad.mean(axis=1) / lighting.exposure) * (0.4 + 0.6 * cos_inc)
    intensity = np.clip(refl * 40000 * (100.0 / np.maximum(rng_t, 1.0)) ** 0.5, 0, 65535)
    return Scan(measured, true_xyz, disp, region, rgb, intensity.astype(np.uint16),
                caster.surface[hits.tri])


def camera_rays(camera: Camera) -> np.ndarray:
    """Unit ray directions in the camera frame through every pixel centre (row-major)."""
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    uv = np.column_stack([u.ravel(), v.ravel()]).astype(np.float64)
    xy = camera.pixel_to_normalized(uv)
    d = np.column_stack([xy, np.ones(len(xy))])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def render(caster: Caster, camera: Camera, pose: ImagePose, rays: np.ndarray,
           texture: Texture, lighting: Lighting, rng: np.random.Generator) -> np.ndarray:
    """Render an 8-bit RGB image of the epoch with the (true) camera pose.

    ``rays`` are the camera-frame pixel rays of :func:`camera_rays`.
    """
    h, w = camera.height, camera.width
    dirs = rays @ pose.R                     # camera -> world: R^T d, row-wise
    origins = pose.center
    img = np.empty((h * w, 3), dtype=np.float32)
    sky = np.clip(dirs[:, 2:3], 0, 1).astype(np.float32)
    img[:] = to_display((_SKY_LOW * (1 - sky) + _SKY_TOP * sky) * lighting.exposure)
    hits = caster.cast(origins, dirs)
    pts = caster.interp(caster.vertices, hits)
    img[hits.ray] = to_display(caster.radiance(hits, pts, texture, lighting))
    v, u = np.divmod(np.arange(h * w), w)
    r2 = ((u - w / 2) ** 2 + (v - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    img *= (1.0 - 0.2 * r2).astype(np.float32)[:, None]
    img += rng.normal(0.0, 1.5 / 255, img.shape).astype(np.float32)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8).reshape(h, w, 3)
