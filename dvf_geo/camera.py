"""Camera models, poses and projection for COLMAP text models.

Conventions (the interface contract of dvf-geo):

* ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`` with COLMAP's
  parameter orders and distortion formulas for the models in :data:`MODELS`.
* ``images.txt``: per image ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME``
  followed by one POINTS2D line (ignored on read, written empty).
* The pose is world-to-camera, ``X_cam = R(q) X_world + t``; the camera looks
  along +z with x right and y down.
* Pixel centres lie at integer coordinates: pixel (0, 0) is centred at
  ``u = v = 0`` and the image covers ``-0.5 <= u < width - 0.5``.  (COLMAP's own
  convention puts that centre at 0.5; a model taken from COLMAP unchanged is
  read here as shifted by half a pixel.)
* The world frame is the point cloud's georeferenced frame; camera coordinates
  are computed as ``R (X - C)`` so large coordinates keep their precision.

"Normalized" coordinates are ideal (undistorted) pinhole coordinates
``(x/z, y/z)``; "distorted" ones are those after the lens distortion, before
the intrinsic matrix.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from os import PathLike
from typing import NamedTuple

import cv2
import numpy as np

from dvf_geo.errors import CameraModelError

__all__ = [
    "MODELS", "Camera", "ImagePose", "CameraModel", "Projection",
    "read_colmap_model", "write_colmap_model", "read_image", "project",
    "zbuffer_mask", "visible", "pixel_to_ray", "image_fov_points_count",
]

#: Supported COLMAP models and their parameter names, in COLMAP's order.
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

_PathT = str | PathLike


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


def _quat_to_rot(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to unit quaternion (w, x, y, z), w >= 0 (Shepperd)."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise CameraModelError("rotation must be a finite 3x3 matrix")
    if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-6 or np.linalg.det(R) <= 0:
        raise CameraModelError("matrix is not a rotation (orthonormal with det +1)")
    U, _, Vt = np.linalg.svd(R)  # nearest exact rotation
    R = U @ Vt
    tr = np.trace(R)
    i = int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))
    if i == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif i == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif i == 2:
        s = 2.0 * np.sqrt(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q) / np.linalg.norm(q)
    return -q if q[0] < 0 else q


@dataclass
class ImagePose:
    """Pose of one image: world-to-camera quaternion (w, x, y, z) and translation."""

    image_id: int
    qvec: np.ndarray
    tvec: np.ndarray
    camera_id: int
    name: str

    __eq__ = _dataclass_eq

    def __post_init__(self) -> None:
        self.image_id, self.camera_id = int(self.image_id), int(self.camera_id)
        self.qvec = np.array(self.qvec, dtype=np.float64).reshape(-1)
        self.tvec = np.array(self.tvec, dtype=np.float64).reshape(-1)
        if self.qvec.size != 4 or not np.all(np.isfinite(self.qvec)) \
                or not np.linalg.norm(self.qvec) > 1e-12:
            raise CameraModelError(f"image {self.image_id}: quaternion must be 4 finite "
                                   "values, not all zero")
        if self.tvec.size != 3 or not np.all(np.isfinite(self.tvec)):
            raise CameraModelError(f"image {self.image_id}: translation must be 3 finite values")
        if not self.name or any(c.isspace() for c in self.name):
            raise CameraModelError(f"image {self.image_id}: name {self.name!r} is empty "
                                   "or contains whitespace")

    @property
    def R(self) -> np.ndarray:
        """World-to-camera rotation from the normalised quaternion."""
        return _quat_to_rot(self.qvec)

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, ``-R^T t``."""
        return -(self.R.T @ self.tvec)

    @classmethod
    def from_center(cls, image_id: int, R: np.ndarray, center: np.ndarray,
                    camera_id: int, name: str) -> ImagePose:
        """Build a pose from a world-to-camera rotation and the camera centre."""
        q = _rot_to_quat(R)
        c = np.asarray(center, dtype=np.float64).reshape(-1)
        if c.size != 3:
            raise CameraModelError("camera centre must have 3 values")
        return cls(image_id, q, -(_quat_to_rot(q) @ c), camera_id, name)

    @classmethod
    def from_rotation(cls, image_id: int, R: np.ndarray, tvec: np.ndarray,
                      camera_id: int, name: str) -> ImagePose:
        """Build a pose from a world-to-camera rotation and translation ``t``."""
        return cls(image_id, _rot_to_quat(R), tvec, camera_id, name)

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """Camera coordinates ``R (X - C)`` of world points, shape (N, 3)."""
        pts = _as_points(points, 3, "points")
        return (pts - self.center) @ self.R.T

    def camera_to_world(self, points_cam: np.ndarray) -> np.ndarray:
        """World coordinates ``R^T X_cam + C`` of camera-frame points, shape (N, 3)."""
        return _as_points(points_cam, 3, "points_cam") @ self.R + self.center


@dataclass
class CameraModel:
    """The cameras and image poses of one epoch, keyed by their ids."""

    cameras: dict[int, Camera] = field(default_factory=dict)
    images: dict[int, ImagePose] = field(default_factory=dict)

    def camera_of(self, image: ImagePose | int) -> Camera:
        """The camera of an image (given as :class:`ImagePose` or image id)."""
        pose = self.images[image] if isinstance(image, (int, np.integer)) else image
        try:
            return self.cameras[pose.camera_id]
        except KeyError:
            raise CameraModelError(f"image {pose.image_id} ({pose.name}) refers to "
                                   f"unknown camera {pose.camera_id}") from None

    def image_by_name(self, name: str) -> ImagePose:
        """The image pose with the given name (KeyError if absent)."""
        for pose in self.images.values():
            if pose.name == name:
                return pose
        raise KeyError(name)


# ---------------------------------------------------------------------- I/O

def _data_lines(path: str):
    try:
        with open(path, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise CameraModelError(f"cannot read file: {exc}", path) from None
    return lines


def _parse(tokens: list[str], kinds: str, path: str, lineno: int) -> list:
    out = []
    for tok, kind in zip(tokens, kinds):
        try:
            out.append(int(tok) if kind == "i" else float(tok) if kind == "f" else tok)
        except ValueError:
            what = "an integer" if kind == "i" else "a number"
            raise CameraModelError(f"line {lineno}: {tok!r} is not {what}", path) from None
    return out


def _read_cameras(path: str) -> dict[int, Camera]:
    cameras: dict[int, Camera] = {}
    for lineno, line in enumerate(_data_lines(path), 1):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        if len(tok) < 4:
            raise CameraModelError(f"line {lineno}: expected CAMERA_ID MODEL WIDTH HEIGHT "
                                   f"PARAMS..., got {len(tok)} fields", path)
        if tok[1] not in MODELS:
            raise CameraModelError(f"line {lineno}: unknown camera model {tok[1]!r} "
                                   f"(supported: {', '.join(MODELS)})", path)
        n = len(MODELS[tok[1]])
        if len(tok) != 4 + n:
            raise CameraModelError(f"line {lineno}: model {tok[1]} needs {4 + n} fields "
                                   f"(4 + {n} parameters), got {len(tok)}", path)
        vals = _parse(tok, "isii" + "f" * n, path, lineno)
        if vals[0] in cameras:
            raise CameraModelError(f"line {lineno}: duplicate camera id {vals[0]}", path)
        try:
            cameras[vals[0]] = Camera(vals[0], vals[1], vals[2], vals[3], np.array(vals[4:]))
        except CameraModelError as exc:
            raise CameraModelError(f"line {lineno}: {exc.message}", path) from None
    if not cameras:
        raise CameraModelError("no cameras in file", path)
    return cameras


def _read_images(path: str, cameras: dict[int, Camera]) -> dict[int, ImagePose]:
    images: dict[int, ImagePose] = {}
    names: set[str] = set()
    lines = _data_lines(path)
    i = 0
    while i < len(lines):
        lineno, tok = i + 1, lines[i].split()
        i += 1
        if not tok or tok[0].startswith("#"):
            continue
        # the POINTS2D line that follows (possibly empty) is ignored, but a
        # missing one (next image line read in its place) must not lose images
        pts = lines[i].split() if i < len(lines) else []
        if pts and not pts[0].startswith("#") and len(pts) % 3:
            raise CameraModelError(f"line {i + 1}: expected the POINTS2D line of image "
                                   f"line {lineno} (X Y POINT3D_ID triplets)", path)
        i += 1
        if len(tok) != 10:
            raise CameraModelError(
                f"line {lineno}: expected 10 fields IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID "
                f"NAME (names cannot contain spaces), got {len(tok)}", path)
        v = _parse(tok, "i" + "f" * 7 + "is", path, lineno)
        if v[0] in images:
            raise CameraModelError(f"line {lineno}: duplicate image id {v[0]}", path)
        if v[8] not in cameras:
            raise CameraModelError(f"line {lineno}: image {v[0]} refers to unknown "
                                   f"camera id {v[8]}", path)
        if v[9] in names:
            raise CameraModelError(f"line {lineno}: duplicate image name {v[9]!r}", path)
        try:
            images[v[0]] = ImagePose(v[0], np.array(v[1:5]), np.array(v[5:8]), v[8], v[9])
        except CameraModelError as exc:
            raise CameraModelError(f"line {lineno}: {exc.message}", path) from None
        names.add(v[9])
    if not images:
        raise CameraModelError("no images in file", path)
    return images


def read_colmap_model(model_dir: _PathT, image_dir: _PathT | None = None) -> CameraModel:
    """Read ``cameras.txt`` and ``images.txt`` of a COLMAP text model.

    Parameters
    ----------
    model_dir
        Folder holding the two files (``points3D.txt`` is ignored).
    image_dir
        If given, every image named in ``images.txt`` must exist in it.

    Raises
    ------
    CameraModelError
        Missing folder or file, malformed line (with its number), unknown model,
        unknown camera id, duplicate id or name, or a missing image file.
    """
    model_dir = os.fspath(model_dir)
    if not os.path.isdir(model_dir):
        raise CameraModelError("model folder does not exist", model_dir)
    paths = [os.path.join(model_dir, n) for n in ("cameras.txt", "images.txt")]
    for p in paths:
        if not os.path.isfile(p):
            raise CameraModelError("file does not exist", p)
    cameras = _read_cameras(paths[0])
    images = _read_images(paths[1], cameras)
    if image_dir is not None:
        image_dir = os.fspath(image_dir)
        if not os.path.isdir(image_dir):
            raise CameraModelError("image folder does not exist", image_dir)
        for pose in images.values():
            p = os.path.join(image_dir, pose.name)
            if not os.path.isfile(p):
                raise CameraModelError(f"image {pose.image_id} listed in {paths[1]} "
                                       "does not exist", p)
    return CameraModel(cameras, images)


def _atomic_write(path: str, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path) or ".",
                               prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_colmap_model(model_dir: _PathT, model: CameraModel) -> None:
    """Write ``cameras.txt`` and ``images.txt`` atomically, at full float precision.

    Floats are written with ``repr`` (shortest exact round trip); POINTS2D
    lines are written empty.  The folder is created if needed.
    """
    model_dir = os.fspath(model_dir)
    for key, cam in model.cameras.items():
        if key != cam.camera_id:
            raise CameraModelError(f"camera dict key {key} != camera_id {cam.camera_id}")
    for key, pose in model.images.items():
        if key != pose.image_id:
            raise CameraModelError(f"image dict key {key} != image_id {pose.image_id}")
        model.camera_of(pose)
    fmt = lambda a: " ".join(repr(float(x)) for x in a)  # noqa: E731
    cam_lines = ["# Camera list with one line of data per camera:",
                 "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
                 f"# Number of cameras: {len(model.cameras)}"]
    cam_lines += [f"{c.camera_id} {c.model} {c.width} {c.height} {fmt(c.params)}"
                  for _, c in sorted(model.cameras.items())]
    img_lines = ["# Image list with two lines of data per image:",
                 "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
                 "#   POINTS2D[] as (X, Y, POINT3D_ID)",
                 f"# Number of images: {len(model.images)}"]
    for _, p in sorted(model.images.items()):
        img_lines += [f"{p.image_id} {fmt(p.qvec)} {fmt(p.tvec)} {p.camera_id} {p.name}", ""]
    try:
        os.makedirs(model_dir, exist_ok=True)
        _atomic_write(os.path.join(model_dir, "cameras.txt"), "\n".join(cam_lines) + "\n")
        _atomic_write(os.path.join(model_dir, "images.txt"), "\n".join(img_lines) + "\n")
    except OSError as exc:
        raise CameraModelError(f"cannot write model: {exc}", model_dir) from None


def read_image(path: _PathT, camera: Camera | None = None) -> np.ndarray:
    """Read an image as (H, W, 3) uint8 RGB.

    The EXIF orientation is ignored (as COLMAP does), so the array has the
    pixel layout the camera model refers to.

    Raises
    ------
    CameraModelError
        Missing or undecodable file, or a size other than the camera's.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CameraModelError("image file does not exist", path)
    try:
        buf = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise CameraModelError(f"cannot read image: {exc}", path) from None
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION) \
        if buf.size else None
    if img is None:
        raise CameraModelError("cannot decode image (unsupported or corrupt file)", path)
    if camera is not None and img.shape[:2] != (camera.height, camera.width):
        raise CameraModelError(f"image is {img.shape[1]}x{img.shape[0]} pixels but camera "
                               f"{camera.camera_id} is {camera.width}x{camera.height}", path)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


# --------------------------------------------------------------- projection

class Projection(NamedTuple):
    """Result of :func:`project`.

    ``uv`` (N, 2) pixel coordinates, NaN where the point is behind the camera
    or outside the distortion model's domain; ``depth`` (N,) camera-frame z;
    ``valid`` (N,) z > 0 and inside the image.
    """

    uv: np.ndarray
    depth: np.ndarray
    valid: np.ndarray


def project(points: np.ndarray, camera: Camera, pose: ImagePose) -> Projection:
    """Project world points into an image.

    Parameters
    ----------
    points
        (N, 3) world coordinates (float64, any magnitude).
    camera, pose
        The image's intrinsics and world-to-camera pose.

    Returns
    -------
    Projection
        ``uv``, ``depth`` and ``valid``.  Distortion is applied only to points
        in front of the camera and within :meth:`Camera.max_normalized_radius2`,
        so points far outside the field of view are never folded into the
        image by the distortion polynomial.
    """
    xc = pose.world_to_camera(points)
    z = xc[:, 2]
    uv = np.full((len(z), 2), np.nan)
    front = z > 0
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        xy = xc[front, :2] / z[front, None]
        r2 = np.sum(xy * xy, axis=1)
    ok = r2 <= camera.max_normalized_radius2()
    idx = np.flatnonzero(front)[ok]
    uv[idx] = camera.normalized_to_pixel(xy[ok])
    valid = np.zeros(len(z), dtype=bool)
    valid[idx] = camera.in_image(uv[idx])
    return Projection(uv, z, valid)


def zbuffer_mask(proj: Projection, camera: Camera, cell_px: float = 4.0,
                 rel_tol: float = 0.01, abs_tol: float = 0.05,
                 neighbours: bool = False) -> np.ndarray:
    """Visibility of projected points by a z-buffer on cells of ``cell_px`` pixels.

    Parameters
    ----------
    proj
        Result of :func:`project` for the points.
    camera
        The image's camera (for the image size).
    cell_px
        Cell size in pixels; a cell should hold at least one point of the
        nearest surface, or occluded points show through the gaps.
    rel_tol, abs_tol
        A point is visible when it is valid and its depth is at most the
        minimum depth of its cell plus ``max(abs_tol, rel_tol * depth)``
        (metres).  Surfaces seen at grazing angles need a larger ``rel_tol``.
    neighbours
        Take the minimum over the 3x3 cells around the point's cell (stricter
        occlusion near depth edges, needs larger tolerances on slopes).

    Returns
    -------
    numpy.ndarray
        (N,) bool.
    """
    if not cell_px > 0 or rel_tol < 0 or abs_tol < 0:
        raise CameraModelError("cell_px must be > 0 and tolerances >= 0")
    idx = np.flatnonzero(proj.valid)
    out = np.zeros(len(proj.valid), dtype=bool)
    if idx.size == 0:
        return out
    nx = int(np.ceil(camera.width / cell_px))
    ny = int(np.ceil(camera.height / cell_px))
    cx = np.clip(((proj.uv[idx, 0] + 0.5) // cell_px).astype(np.int64), 0, nx - 1)
    cy = np.clip(((proj.uv[idx, 1] + 0.5) // cell_px).astype(np.int64), 0, ny - 1)
    cell = cy * nx + cx
    d = proj.depth[idx]
    zmin = np.full(nx * ny, np.inf)
    np.minimum.at(zmin, cell, d)
    if neighbours:
        from scipy.ndimage import minimum_filter
        zmin = minimum_filter(zmin.reshape(ny, nx), size=3, mode="nearest").reshape(-1)
    out[idx] = d <= zmin[cell] + np.maximum(abs_tol, rel_tol * d)
    return out


def visible(points: np.ndarray, camera: Camera, pose: ImagePose, cell_px: float = 4.0,
            rel_tol: float = 0.01, abs_tol: float = 0.05,
            neighbours: bool = False) -> np.ndarray:
    """Boolean (N,) mask of points seen unoccluded by the image; see :func:`zbuffer_mask`."""
    return zbuffer_mask(project(points, camera, pose), camera, cell_px, rel_tol, abs_tol,
                        neighbours)


def pixel_to_ray(uv: np.ndarray, camera: Camera,
                 pose: ImagePose) -> tuple[np.ndarray, np.ndarray]:
    """World rays through pixels, via undistortion.

    Parameters
    ----------
    uv
        (N, 2) pixel coordinates.
    camera, pose
        The image's intrinsics and pose.

    Returns
    -------
    origins, directions
        (N, 3) each: the camera centre, and unit world directions (NaN where
        the pixel cannot be undistorted).
    """
    xy = camera.pixel_to_normalized(uv)
    d = np.column_stack([xy, np.ones(len(xy))]) @ pose.R  # R^T applied to each row
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(pose.center, d.shape).copy(), d


def image_fov_points_count(points: np.ndarray, model: CameraModel) -> dict[int, int]:
    """Number of points (N, 3) projecting validly into each image, by image id."""
    return {iid: int(np.count_nonzero(project(points, model.camera_of(p), p).valid))
            for iid, p in model.images.items()}
