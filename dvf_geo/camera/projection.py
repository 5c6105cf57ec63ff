"""Projection, z-buffer visibility and pixel rays (see :mod:`dvf_geo.camera`)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .colmap import CameraModel, ImagePose
from ..errors import CameraModelError
from .model import Camera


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
