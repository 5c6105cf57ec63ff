"""The per-point dimensions of a displacement field, as fixed by the interface contract.

Shared by everything that writes a field: the run's products and the simulator's truth.
"""

from __future__ import annotations

import numpy as np

#: Dimension names and descriptions fixed by the interface contract.
DVF_DESCRIPTIONS = {
    "DisplacementX": "displacement east/x (m)",
    "DisplacementY": "displacement north/y (m)",
    "DisplacementZ": "displacement up/z (m)",
    "DisplacementMagnitude": "displacement length (m)",
    "DVFLevel": "0 none, 1-3 partition level",
}


def dvf_dimensions(displacement: np.ndarray, level: np.ndarray) -> dict[str, np.ndarray]:
    """Build the contract's extra dimensions from (N, 3) vectors and (N,) levels.

    Points with level 0 get NaN vectors; vectors that are NaN get level 0.
    """
    d = np.array(displacement, dtype=np.float64, copy=True)
    level = np.asarray(level, dtype=np.uint8).copy()
    bad = ~np.isfinite(d).all(axis=1)
    level[bad] = 0
    d[level == 0] = np.nan
    return {"DisplacementX": d[:, 0], "DisplacementY": d[:, 1], "DisplacementZ": d[:, 2],
            "DisplacementMagnitude": np.linalg.norm(d, axis=1), "DVFLevel": level}
