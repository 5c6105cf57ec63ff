"""Baseline displacement estimators run by ``dvfgeo run --method``."""

from .c2c import c2c_displacements
from .m3c2 import m3c2, m3c2_displacements
from .piecewise_icp import piecewise_icp_displacements

__all__ = ["c2c_displacements", "m3c2", "m3c2_displacements", "piecewise_icp_displacements"]
