"""Poses, COLMAP text models and images (see :mod:`dvf_geo.camera`)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from os import PathLike

import cv2
import numpy as np

from ..atomic import atomic_path
from ..errors import CameraModelError
from .model import MODELS, Camera, _as_points, _dataclass_eq

_PathT = str | PathLike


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
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())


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

