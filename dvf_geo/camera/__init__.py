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

from .colmap import CameraModel, ImagePose, read_colmap_model, read_image, write_colmap_model
from .model import MODELS, Camera
from .projection import (Projection, image_fov_points_count, pixel_to_ray, project, visible,
                         zbuffer_mask)

__all__ = [
    "MODELS", "Camera", "ImagePose", "CameraModel", "Projection",
    "read_colmap_model", "write_colmap_model", "read_image", "project",
    "zbuffer_mask", "visible", "pixel_to_ray", "image_fov_points_count",
]
