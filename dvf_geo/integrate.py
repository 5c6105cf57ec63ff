"""Integration of the partition levels: level 1 where valid, else level 2, else level 3."""

from __future__ import annotations

import numpy as np


def integrate_levels(valid: list[np.ndarray], levels: tuple[int, ...]) -> np.ndarray:
    """Per element, the first level (in ``levels`` order) with a valid estimate, or 0.

    Parameters
    ----------
    valid
        One (N,) bool array per entry of ``levels``.
    levels
        Level numbers in priority order, e.g. (1, 2, 3).

    Returns
    -------
    np.ndarray
        (N,) uint8 chosen level (0: no estimate).
    """
    chosen = np.zeros(len(valid[0]) if valid else 0, dtype=np.uint8)
    for lev, ok in zip(levels, valid):
        chosen[(chosen == 0) & ok] = lev
    return chosen
