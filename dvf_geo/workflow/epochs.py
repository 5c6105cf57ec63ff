"""Loading and checking the two epochs of a run."""

from __future__ import annotations

import os
import warnings

import numpy as np

from ..errors import InputError
from ..io import PointCloud, read_points
from ..io.stream import EpochFile


def check_epoch(cloud: PointCloud, min_points: int = 10) -> None:
    """Reject an epoch that cannot be processed (too few points, NaN/Inf coordinates)."""
    if len(cloud) < min_points:
        raise InputError(f"too few points ({len(cloud)}; at least {min_points} needed)",
                         cloud.path)
    bad = ~np.isfinite(cloud.xyz).all(axis=1)
    if bad.any():
        raise InputError(f"{int(bad.sum())} points have NaN or Inf coordinates", cloud.path)


def _check_pair(source, target, crs, bounds, max_displacement: float) -> None:
    """The epochs share a CRS and their boxes, grown by ``max_displacement``, overlap."""
    (c1, c2), ((lo1, hi1), (lo2, hi2)) = crs, bounds
    if (c1 is None) != (c2 is None) or (c1 is not None and c1 != c2):
        names = [c.name if c is not None else "no CRS" for c in (c1, c2)]
        raise InputError(f"the epochs have different CRSs ({names[0]} vs {names[1]}); "
                         "reproject one first", target)
    if c1 is None:
        warnings.warn(f"{source}: no CRS in the header; assuming both epochs share one frame")
    if np.any(lo1 > hi2 + max_displacement) or np.any(lo2 > hi1 + max_displacement):
        raise InputError("the epochs do not overlap (bounding boxes apart by more than the "
                         f"maximum displacement {max_displacement:g} m)", target)


def load_epochs(source: str | os.PathLike, target: str | os.PathLike,
                max_displacement: float) -> tuple[PointCloud, PointCloud]:
    """Read both epochs whole and check that they can be compared.

    Raises
    ------
    InputError
        An epoch is unreadable, empty or non-finite, the CRSs differ, or the epochs'
        bounding boxes (grown by ``max_displacement``) do not overlap.
    """
    src, tgt = read_points(source), read_points(target)
    for cloud in (src, tgt):
        check_epoch(cloud)
    _check_pair(source, target, (src.crs, tgt.crs), (src.bounds(), tgt.bounds()),
                max_displacement)
    return src, tgt


def open_epochs(source: str | os.PathLike, target: str | os.PathLike,
                max_displacement: float, min_points: int = 10) -> tuple[EpochFile, EpochFile]:
    """Open both epochs for bounded reads (headers only) and check them as
    :func:`load_epochs` does."""
    src, tgt = EpochFile.open(source), EpochFile.open(target)
    for e in (src, tgt):
        if e.count < min_points:
            raise InputError(f"too few points ({e.count}; at least {min_points} needed)",
                             e.path)
        if not e.finite():
            raise InputError("points have NaN or Inf coordinates", e.path)
    _check_pair(source, target, (src.crs, tgt.crs), ((src.lo, src.hi), (tgt.lo, tgt.hi)),
                max_displacement)
    return src, tgt
