"""Procedural surface albedo and per-epoch lighting for the simulator."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Albedo of the snow-like, texture-poor region.
SNOW = np.array([0.90, 0.91, 0.93], dtype=np.float32)


def fractal_noise(size: int, beta: float, rng: np.random.Generator,
                  min_period: float = 2.0, max_period: float | None = None) -> np.ndarray:
    """Return periodic 2-D noise with a 1/f^beta power spectrum, zero mean, unit std.

    Parameters
    ----------
    size
        Side of the square grid.
    beta
        Spectral exponent (2 fine-grained ... 4 smooth).
    rng
        Random generator.
    min_period
        Shortest wavelength kept, in cells.
    max_period
        Longest wavelength kept, in cells (None: all).
    """
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f = np.hypot(fx, fy)
    amp = np.zeros_like(f)
    keep = (f > 0) & (f <= 1.0 / min_period)
    if max_period is not None:
        keep &= f >= 1.0 / max_period
    amp[keep] = f[keep] ** (-beta / 2.0)
    spec = amp * (rng.standard_normal(f.shape) + 1j * rng.standard_normal(f.shape))
    field = np.fft.irfft2(spec, s=(size, size))
    field -= field.mean()
    return (field / (field.std() + 1e-12)).astype(np.float32)


@dataclass
class Texture:
    """A periodic albedo map sampled in metres of material (epoch-1) coordinates.

    Parameters
    ----------
    albedo
        (S, S, 3) float32 albedo in [0, 1].
    texel
        Size of one texel in metres.
    """

    albedo: np.ndarray
    texel: float

    @classmethod
    def generate(cls, rng: np.random.Generator, texel: float, size: int = 2048) -> "Texture":
        """Synthesise a natural-looking slope texture (soil, rock, grass, grain)."""
        low = fractal_noise(size, 4.0, rng, min_period=8)
        mid = fractal_noise(size, 3.0, rng, min_period=3)
        high = fractal_noise(size, 2.0, rng)
        soil = np.array([0.46, 0.37, 0.28], dtype=np.float32)
        rock = np.array([0.58, 0.57, 0.54], dtype=np.float32)
        grass = np.array([0.27, 0.38, 0.16], dtype=np.float32)
        dark = np.array([0.20, 0.19, 0.17], dtype=np.float32)
        w_grass = np.clip((low - 0.3) * 1.5, 0, 1)[..., None]
        w_rock = np.clip((mid - 0.2) * 1.2, 0, 1)[..., None]
        w_dark = np.clip((high - 1.6) * 2.0, 0, 1)[..., None]
        base = soil * (1 - w_grass) + grass * w_grass
        base = base * (1 - w_rock) + rock * w_rock
        base = base * (1 - w_dark) + dark * w_dark
        albedo = base * (1.0 + 0.22 * high[..., None] + 0.10 * mid[..., None])
        return cls(np.clip(albedo, 0.02, 0.98).astype(np.float32), float(texel))

    def sample(self, uv: np.ndarray) -> np.ndarray:
        """Bilinear, wrapping lookup of the albedo at (N, 2) coordinates in metres."""
        size = self.albedo.shape[0]
        g = uv / self.texel
        i0 = np.floor(g).astype(np.int64)
        f = (g - i0).astype(np.float32)
        i0 %= size
        i1 = (i0 + 1) % size
        a = self.albedo
        fu, fv = f[:, 0:1], f[:, 1:2]
        top = a[i0[:, 1], i0[:, 0]] * (1 - fu) + a[i0[:, 1], i1[:, 0]] * fu
        bot = a[i1[:, 1], i0[:, 0]] * (1 - fu) + a[i1[:, 1], i1[:, 0]] * fu
        return top * (1 - fv) + bot * fv


@dataclass
class Lighting:
    """Sun, sky and camera response of one epoch.

    Parameters
    ----------
    sun
        Unit vector towards the sun (local frame, z up).
    ambient, diffuse
        Sky and direct-sun contributions.
    white_balance
        Per-channel gains of the camera.
    exposure
        Global gain.
    """

    sun: np.ndarray
    ambient: float
    diffuse: float
    white_balance: np.ndarray
    exposure: float

    @classmethod
    def random(cls, rng: np.random.Generator) -> "Lighting":
        """Draw a plausible daylight condition (sun in the southern sky, behind the scanner)."""
        az = np.deg2rad(rng.uniform(120.0, 240.0))  # from north, clockwise
        el = np.deg2rad(rng.uniform(20.0, 60.0))
        sun = np.array([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])
        return cls(sun=sun, ambient=float(rng.uniform(0.25, 0.45)),
                   diffuse=float(rng.uniform(0.6, 0.9)),
                   white_balance=rng.uniform(0.9, 1.1, 3).astype(np.float32),
                   exposure=float(rng.uniform(0.85, 1.15)))

    def shade(self, albedo: np.ndarray, normals: np.ndarray, lit: np.ndarray) -> np.ndarray:
        """Return linear RGB radiance of surfaces with outward ``normals``.

        ``lit`` is False where the sun is blocked (cast shadow).
        """
        cos = np.clip(normals @ self.sun, 0.0, None) * lit
        light = (self.ambient + self.diffuse * cos).astype(np.float32)[:, None]
        return albedo * light * self.white_balance * self.exposure

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {"sun": self.sun.round(4).tolist(), "ambient": round(self.ambient, 4),
                "diffuse": round(self.diffuse, 4), "exposure": round(self.exposure, 4),
                "white_balance": self.white_balance.round(4).tolist()}


def to_display(linear: np.ndarray) -> np.ndarray:
    """Gamma-encode linear RGB to [0, 1] display values (sRGB-like 1/2.2)."""
    return np.clip(linear, 0.0, 1.0) ** (1.0 / 2.2)
