"""The per-point dimensions of a displacement field, as fixed by the interface contract.

Shared by everything that writes a field: the run's products and the simulator's truth.
"""

from __future__ import annotations

import numpy as np

from .linalg import eigh3, eigvalsh3
from .parallel import by_rows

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


#: Variance (m²) from which a direction counts as undetermined (contracts.md).
DETERMINED_LIMIT = 1e4
#: The variance (m²) given to a direction that a fit leaves free (above the limit).
FREE_VARIANCE = 1e6
#: 0.95 quantiles of χ² with 1, 2 and 3 degrees of freedom.
CHI2_95 = np.array([np.nan, 3.841459, 5.991465, 7.814728])
#: The 95 % quantile of χ² with 6 degrees of freedom: the likelihood-ratio bound between two
#: rigid motions of one fit.
CHI2_6_95 = 12.591587
#: The six covariance entries, in the order of a stored (N, 6) covariance.
COVARIANCE_NAMES = ("DVFCovXX", "DVFCovXY", "DVFCovXZ", "DVFCovYY", "DVFCovYZ", "DVFCovZZ")
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))

#: The uncertainty dimensions of contracts.md, their types and descriptions.
UNCERTAINTY_TYPES = {**{n: np.float64 for n in COVARIANCE_NAMES}, "DVFRank": np.uint8,
                     "DVFLoD95": np.float32, "DVFSignificant": np.uint8,
                     "DVFNormalX": np.float32, "DVFNormalY": np.float32,
                     "DVFNormalZ": np.float32, "DVFNormalDistance": np.float32,
                     "DVFNormalLoD95": np.float32}
UNCERTAINTY_DESCRIPTIONS = {
    **{n: f"covariance {n[-2:].lower()} (m2)" for n in COVARIANCE_NAMES},
    "DVFRank": "determined directions (0-3)", "DVFLoD95": "95% detection level (m)",
    "DVFSignificant": "1: differs from 0 at 95%", "DVFNormalX": "surface normal x (up)",
    "DVFNormalY": "surface normal y (up)", "DVFNormalZ": "surface normal z (up)",
    "DVFNormalDistance": "displacement along normal (m)",
    "DVFNormalLoD95": "normal distance LoD95 (m)"}


def full_covariance(cov6: np.ndarray) -> np.ndarray:
    """(N, 3, 3) symmetric matrices from (N, 6) entries xx, xy, xz, yy, yz, zz."""
    out = np.empty((len(cov6), 3, 3))
    for k, (i, j) in enumerate(_PAIRS):
        out[:, i, j] = out[:, j, i] = cov6[:, k]
    return out


def trace_below(cov: np.ndarray, limit: float) -> np.ndarray:
    """Whether each (..., 3, 3) covariance's trace is below ``limit`` (False where it is not
    finite): every eigenvalue is then below it, with no eigendecomposition."""
    finite = np.isfinite(cov).all((-1, -2))
    return np.trace(np.where(finite[..., None, None], cov, np.inf), axis1=-2, axis2=-1) < limit


def stored_covariance(dims: dict[str, np.ndarray], prefix: str = "DVF") -> np.ndarray | None:
    """(N, 3, 3) covariances from the six stored dimensions ``{prefix}CovXX`` .. ``CovZZ``
    (``E3`` for a series' epoch 3); None where one of them is missing."""
    names = [prefix + n[3:] for n in COVARIANCE_NAMES]
    if not all(n in dims for n in names):
        return None
    return full_covariance(np.column_stack([dims[n] for n in names]))


def packed_covariance(cov: np.ndarray) -> np.ndarray:
    """(N, 6) entries xx, xy, xz, yy, yz, zz of (N, 3, 3) covariances (as stored)."""
    rows, cols = zip(*_PAIRS)
    return cov[:, list(rows), list(cols)]


def largest_sigma(dims: dict[str, np.ndarray]) -> np.ndarray:
    """The largest 1σ axis (m) of each vector's covariance in ``dims`` (NaN: no vector)."""
    cov = full_covariance(np.column_stack([dims[n] for n in COVARIANCE_NAMES]))
    out = np.full(len(cov), np.nan)
    ok = np.isfinite(cov).all(axis=(1, 2))
    out[ok] = np.sqrt(np.maximum(by_rows(eigvalsh3, cov[ok])[:, -1], 0.0))
    return out


def mahalanobis(err: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """eᵀΣ⁺e over the determined directions of each (N, 3, 3) covariance (the variances
    below :data:`DETERMINED_LIMIT`), and their number r (the rank)."""
    lam, V = eigh3(cov)
    det = lam < DETERMINED_LIMIT
    proj = np.einsum("nij,ni->nj", V, err)              # e in the eigenbasis
    m2 = np.where(det, proj ** 2 / np.maximum(lam, 1e-30), 0.0).sum(1)
    return m2, det.sum(1)


def within_95(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Whether each (N, 3) error lies in its 95 % region: eᵀΣ⁺e ≤ χ²_r (False at rank 0)."""
    m2, r = mahalanobis(err, cov)
    return (r > 0) & (m2 <= CHI2_95[np.maximum(r, 1)])


def significance(displacement: np.ndarray, cov: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rank, LoD95 along the vector and the 95 % significance of (N, 3) vectors.

    ``cov``: (N, 3, 3). Only the determined directions (variance below
    :data:`DETERMINED_LIMIT`) count: the test is dᵀΣ⁺d > χ²_r over them.
    """
    n = len(displacement)
    rank, lod, sig = np.zeros(n, np.uint8), np.full(n, np.nan), np.zeros(n, np.uint8)
    ok = np.isfinite(displacement).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
    if not ok.any():
        return rank, lod, sig
    d = displacement[ok]
    m2, r = mahalanobis(d, cov[ok])
    with np.errstate(divide="ignore", invalid="ignore"):
        u = d / np.linalg.norm(d, axis=1, keepdims=True)
    var_u = np.einsum("ni,nij,nj->n", u, cov[ok], u)
    rank[ok] = r
    lod[ok] = np.where(r > 0, np.sqrt(CHI2_95[np.maximum(r, 1)] * var_u), np.nan)
    sig[ok] = (r > 0) & (m2 > CHI2_95[np.maximum(r, 1)])
    return rank, lod, sig


def uncertainty_dimensions(displacement: np.ndarray, cov6: np.ndarray, normal: np.ndarray,
                           normal_distance: np.ndarray, normal_variance: np.ndarray,
                           registration_error: float = 0.0) -> dict[str, np.ndarray]:
    """The contract's uncertainty dimensions from a field's vectors, their (N, 6)
    covariances, normals, normal distances and their variances.

    The co-registration error (1σ per axis, m) is added in quadrature to every covariance
    and to every normal distance's variance.
    """
    reg2 = float(registration_error) ** 2
    d = np.asarray(displacement, np.float64)
    cov6 = np.where(np.isfinite(d).all(axis=1)[:, None], cov6, np.nan)
    cov = full_covariance(cov6) + reg2 * np.eye(3)
    rank, lod, sig = by_rows(significance, d, cov)      # on two threads where free
    out = dict(zip(COVARIANCE_NAMES, packed_covariance(cov).T))
    nd = np.asarray(normal_distance, np.float64)
    nlod = 1.96 * np.sqrt(np.asarray(normal_variance, np.float64) + reg2)
    out |= {"DVFRank": rank, "DVFLoD95": lod, "DVFSignificant": sig,
            "DVFNormalX": normal[:, 0], "DVFNormalY": normal[:, 1], "DVFNormalZ": normal[:, 2],
            "DVFNormalDistance": nd, "DVFNormalLoD95": np.where(np.isfinite(nd), nlod, np.nan)}
    return {k: np.asarray(v).astype(UNCERTAINTY_TYPES[k]) for k, v in out.items()}
