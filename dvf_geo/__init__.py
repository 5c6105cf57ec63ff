"""dvf-geo: dense 3D displacement fields from two epochs of TLS point clouds and images.

The public API, importable from here (the heavier parts load on first use):

- point clouds: :class:`PointCloud`, :func:`read_points`, :func:`write_points`;
- configuration: :class:`RunConfig`, :func:`load_config`;
- the engine for one tile pair: :func:`estimate_tile` (a :class:`TileEstimate`);
- the workflow: :func:`run` (``dvfgeo run``), :func:`series` (``dvfgeo series``, its epochs
  from :func:`read_manifest` or :func:`series_from_args`); the simulator is
  :func:`dvf_geo.simulate.simulate` (``dvfgeo simulate``);
- the products: :func:`read_dvf`, :func:`write_dvf`, :func:`write_gpkg`,
  :func:`write_report`, :func:`compare`, :func:`evaluate`;
- errors: every one is a :class:`DvfGeoError`.

The layers, bottom up, are described in ``docs/architecture.md``.
"""

import os
from importlib import import_module

# OpenMP threads that wait for work sleep instead of spinning (unless told otherwise): the
# parallel regions (cut pursuit, FPFH) of two Dask workers on two cores otherwise burn each
# other's time spinning (two concurrent partitions: 10.3 s -> 9.1 s; one alone: no slower).
# Set before any OpenMP runtime loads; the results do not depend on it.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .config import RunConfig, load_config
from .errors import DvfGeoError
from .io import PointCloud, read_points, write_points

__version__ = "0.1.0"

#: Names loaded on first use, and the module that defines each.
_LAZY = {
    "estimate_tile": "dvf_geo.engine", "TileEstimate": "dvf_geo.engine",
    "run": "dvf_geo.workflow.run", "series": "dvf_geo.workflow.series",
    "read_manifest": "dvf_geo.workflow.series_inputs",
    "series_from_args": "dvf_geo.workflow.series_inputs",
    "read_dvf": "dvf_geo.products.laz", "write_dvf": "dvf_geo.products.laz",
    "write_gpkg": "dvf_geo.products.gis", "write_report": "dvf_geo.products.report",
    "compare": "dvf_geo.products.compare", "evaluate": "dvf_geo.products.evaluate",
}

__all__ = ["DvfGeoError", "PointCloud", "RunConfig", "load_config", "read_points",
           "write_points", *_LAZY, "__version__"]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'dvf_geo' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
