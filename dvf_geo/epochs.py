"""Loading and checking the two epochs of a run."""

from __future__ import annotations

import os
import warnings

import numpy as np

from .errors import InputError
from .io import PointCloud, read_points


def check_epoch(cloud: PointCloud, min_points: int = 10) -> None:
    """Reject an epoch that cannot be processed (too few points, NaN/Inf coordinates)."""
    if len(cloud) < min_points:
        raise InputError(f"too few points ({len(cloud)}; at least {min_points} needed)",
                         cloud.path)
    bad = ~np.isfinite(cloud.xyz).all(axis=1)
    if bad.any():
        raise InputError(f"{int(bad.sum())} points have NaN or Inf coordinates", cloud.path)


def load_epochs(source: str | os.PathLike, target: str | os.PathLike,
                max_displacement: float) -> tuple[PointCloud, PointCloud]:
    """Read both epochs and check that they can be compared.

    Raises
    ------
    InputError
        An epoch is unreadable, empty or non-finite, the CRSs differ, or the epochs'
        bounding boxes (grown by ``max_displacement``) do not overlap.
    """
    src, tgt = read_points(source), read_points(target)
    for cloud in (src, tgt):
        check_epoch(cloud)
    if (src.crs is None) != (tgt.crs is None) or (src.crs is not None and src.crs != tgt.crs):
        names = [c.crs.name if c.crs is not None else "no CRS" for c in (src, tgt)]
        raise InputError(f"the epochs have different CRSs ({names[0]} vs {names[1]}); "
                         "reproject one first", target)
    if src.crs is None:
        warnings.warn(f"{source}: no CRS in the header; assuming both epochs share one frame")
    (lo1, hi1), (lo2, hi2) = src.bounds(), tgt.bounds()
    if np.any(lo1 > hi2 + max_displacement) or np.any(lo2 > hi1 + max_displacement):
        raise InputError("the epochs do not overlap (bounding boxes apart by more than the "
                         f"maximum displacement {max_displacement:g} m)", target)
    return src, tgt
