"""Camera intrinsics and lens distortion of the COLMAP models (see :mod:`dvf_geo.camera`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import CameraModelError

MODELS: dict[str, tuple[str, ...]] = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
}

#: Indices of (fx, fy, cx, cy, k1, k2, p1, p2) in each model's params (missing = 0).
_LAYOUT = {"SIMPLE_PINHOLE": (0, 0, 1, 2), "PINHOLE": (0, 1, 2, 3),
           "SIMPLE_RADIAL": (0, 0, 1, 2, 3), "RADIAL": (0, 0, 1, 2, 3, 4),
           "OPENCV": tuple(range(8))}



def _dataclass_eq(self, other: object) -> bool:
    """Field-wise equality of dataclasses holding arrays (exact comparison)."""
    if type(other) is not type(self):
        return NotImplemented
    return all(np.array_equal(getattr(self, f), getattr(other, f))
               if isinstance(getattr(self, f), np.ndarray) else
               getattr(self, f) == getattr(other, f) for f in self.__dataclass_fields__)


def _as_points(a: np.ndarray, dim: int, what: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise CameraModelError(f"{what} must have shape (N, {dim}), got {arr.shape}")
    return arr


@dataclass
class Camera:
    """Intrinsics of one COLMAP camera.

    Parameters
    ----------
    camera_id, model, width, height
        As in ``cameras.txt``; ``model`` is one of :data:`MODELS`.
    params
        The model's parameters in COLMAP's order (float64).
    """

    camera_id: int
    model: str
    width: int
    height: int
    params: np.ndarray

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise CameraModelError(f"unknown camera model {self.model!r} "
                                   f"(supported: {', '.join(MODELS)})")
        self.params = np.array(self.params, dtype=np.float64).reshape(-1)
        names = MODELS[self.model]
        if self.params.size != len(names):
            raise CameraModelError(
                f"camera {self.camera_id}: model {self.model} takes {len(names)} "
                f"parameters ({' '.join(names)}), got {self.params.size}")
        if not np.all(np.isfinite(self.params)):
            raise CameraModelError(f"camera {self.camera_id}: non-finite parameter")
        fx, fy = self._coeffs()[:2]
        if fx <= 0 or fy <= 0:
            raise CameraModelError(f"camera {self.camera_id}: focal length must be > 0")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CameraModelError(f"camera {self.camera_id}: image size must be > 0")
        self.camera_id, self.width, self.height = (int(self.camera_id), int(self.width),
                                                   int(self.height))

    __eq__ = _dataclass_eq

    def _coeffs(self) -> tuple[float, ...]:
        """``(fx, fy, cx, cy, k1, k2, p1, p2)`` for any model."""
        c = [float(self.params[i]) for i in _LAYOUT[self.model]]
        return tuple(c + [0.0] * (8 - len(c)))

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix."""
        fx, fy, cx, cy = self._coeffs()[:4]
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return any(c != 0.0 for c in self._coeffs()[4:])

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Apply the lens distortion to normalized coordinates, shape (N, 2)."""
        xy = _as_points(xy, 2, "xy")
        k1, k2, p1, p2 = self._coeffs()[4:]
        if not self.has_distortion:
            return xy.copy()
        x, y = xy[:, 0], xy[:, 1]
        with np.errstate(over="ignore", invalid="ignore"):
            r2 = x * x + y * y
            radial = k1 * r2 + k2 * r2 * r2
            xd = x + x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            yd = y + y * radial + 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y)
        return np.column_stack([xd, yd])

    def _jacobian(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
        k1, k2, p1, p2 = self._coeffs()[4:]
        r2 = x * x + y * y
        g = 1.0 + k1 * r2 + k2 * r2 * r2
        h = 2.0 * (k1 + 2.0 * k2 * r2)  # d(g)/d(r2) * 2
        a = g + h * x * x + 2.0 * p1 * y + 6.0 * p2 * x
        b = h * x * y + 2.0 * p1 * x + 2.0 * p2 * y
        d = g + h * y * y + 2.0 * p2 * x + 6.0 * p1 * y
        return a, b, b, d

    def undistort(self, xy_distorted: np.ndarray, max_iter: int = 50) -> np.ndarray:
        """Invert :meth:`distort` by Newton's method.

        Converges to well below 1e-12 for realistic distortions; a point for
        which it does not converge (beyond the model's fold) comes back NaN.
        """
        target = _as_points(xy_distorted, 2, "xy_distorted")
        if not self.has_distortion:
            return target.copy()
        out = target.copy()
        active = np.flatnonzero(np.all(np.isfinite(target), axis=1))
        with np.errstate(all="ignore"):
            for _ in range(max_iter):
                if active.size == 0:
                    break
                p, t = out[active], target[active]
                f = self.distort(p) - t
                a, b, c, d = self._jacobian(p[:, 0], p[:, 1])
                det = a * d - b * c
                step = np.column_stack([(d * f[:, 0] - b * f[:, 1]) / det,
                                        (a * f[:, 1] - c * f[:, 0]) / det])
                out[active] = p - step
                small = np.max(np.abs(step), axis=1) <= 1e-15 * (1.0 + np.max(np.abs(p), axis=1))
                active = active[~small & np.all(np.isfinite(step), axis=1)]
            resid = np.max(np.abs(self.distort(out) - target), axis=1)
        out[~(resid <= 1e-11)] = np.nan
        return out

    def normalized_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """Normalized (undistorted) coordinates to pixels: distort, then ``K``."""
        fx, fy, cx, cy = self._coeffs()[:4]
        xd = self.distort(xy)
        return np.column_stack([fx * xd[:, 0] + cx, fy * xd[:, 1] + cy])

    def pixel_to_normalized(self, uv: np.ndarray) -> np.ndarray:
        """Pixels to normalized (undistorted) coordinates: ``K^-1``, then undistort."""
        uv = _as_points(uv, 2, "uv")
        fx, fy, cx, cy = self._coeffs()[:4]
        return self.undistort(np.column_stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy]))

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """Whether pixel coordinates lie in ``[-0.5, W-0.5) x [-0.5, H-0.5)``."""
        uv = _as_points(uv, 2, "uv")
        u, v = uv[:, 0], uv[:, 1]
        return (u >= -0.5) & (u < self.width - 0.5) & (v >= -0.5) & (v < self.height - 0.5)

    def max_normalized_radius2(self) -> float:
        """Squared normalized radius beyond which no point can be in the image.

        The smaller of (1.05 x the largest radius of the undistorted image
        border)^2 and the radius where the radial distortion folds back
        (``d(r (1 + k1 r^2 + k2 r^4))/dr = 0``); beyond it the distortion
        polynomial would bring points from far outside the field of view back
        into the image.
        """
        if not self.has_distortion:
            return np.inf
        k1, k2 = self._coeffs()[4:6]
        roots = np.roots([5.0 * k2, 3.0 * k1, 1.0]) if k2 != 0 else (
            np.array([-1.0 / (3.0 * k1)]) if k1 != 0 else np.array([]))
        roots = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0]
        s_fold = min(roots) if roots else np.inf
        n = 64
        w, h = self.width - 0.5, self.height - 0.5
        su, sv = np.linspace(-0.5, w, n), np.linspace(-0.5, h, n)
        border = np.concatenate([
            np.column_stack([su, np.full(n, -0.5)]), np.column_stack([su, np.full(n, h)]),
            np.column_stack([np.full(n, -0.5), sv]), np.column_stack([np.full(n, w), sv])])
        xy = self.pixel_to_normalized(border)
        r2 = np.sum(xy * xy, axis=1)
        r2_border = 1.05 ** 2 * float(np.max(r2)) if np.all(np.isfinite(r2)) else np.inf
        return float(min(s_fold, r2_border))


