"""dvf-geo: dense 3D displacement fields from two epochs of TLS point clouds and images."""

from .errors import DvfGeoError
from .io import PointCloud, read_points, write_points

__version__ = "0.1.0"

__all__ = ["DvfGeoError", "PointCloud", "read_points", "write_points", "__version__"]
