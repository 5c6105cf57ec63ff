"""Baseline displacement estimators run by ``dvfgeo run --method``."""

from .c2c import c2c_displacements

__all__ = ["c2c_displacements"]
