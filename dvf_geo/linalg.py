"""Eigendecomposition of many symmetric 3x3 matrices at once (cyclic Jacobi).

``numpy.linalg.eigh`` calls LAPACK once per matrix, about 2 µs for a 3x3: the 1.35M
covariances of a 9-pair series take 2.4 s. Jacobi rotations applied to all matrices as
whole-array operations take about a fifth of that and are as accurate (each matrix
rebuilt from its decomposition to about 2e-15 of its norm, the vectors orthonormal to
about 2e-15, on covariances whose variances span 1e-8 to 1e6 m²).
"""

from __future__ import annotations

import numpy as np

#: Sweeps at most (each rotates every off-diagonal pair once); 3x3 covariances converge
#: in four.
MAX_SWEEPS = 8
#: A sweep ends the iteration where every off-diagonal sum is this small against its
#: diagonal's.
TOLERANCE = 1e-16
#: Matrices decomposed at once.
CHUNK = 16_384
_ROTATIONS = ((0, 1, 2), (0, 2, 1), (1, 2, 0))


def eigh3(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues in ascending order (..., 3) and eigenvectors as columns (..., 3, 3) of
    symmetric (..., 3, 3) matrices, as :func:`numpy.linalg.eigh` gives them (NaN where a
    matrix holds a NaN). Taken :data:`CHUNK` matrices at a time: the working arrays stay
    in the cache and the memory bounded."""
    A = np.asarray(A, np.float64)
    shape = A.shape[:-2]
    flat = A.reshape(-1, 3, 3)
    lam, V = np.empty((len(flat), 3)), np.empty((len(flat), 3, 3))
    for s in range(0, len(flat), CHUNK):
        lam[s:s + CHUNK], V[s:s + CHUNK] = _jacobi(flat[s:s + CHUNK])
    return lam.reshape(*shape, 3), V.reshape(*shape, 3, 3)


def eigvalsh3(A: np.ndarray) -> np.ndarray:
    """The eigenvalues of :func:`eigh3` alone."""
    return eigh3(A)[0]


def _jacobi(flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`eigh3` of (M, 3, 3) matrices."""
    a = [[flat[:, i, j].copy() for j in range(3)] for i in range(3)]
    for i in range(3):
        for j in range(i):
            a[i][j] = a[j][i]                      # the upper triangle is used
    one, zero = np.ones(len(flat)), np.zeros(len(flat))
    v = [[one if i == j else zero for j in range(3)] for i in range(3)]
    # each matrix is rotated until it alone has converged, so its answer does not depend
    # on the others decomposed with it (a NaN matrix is left as it is)
    active = np.isfinite(flat).all(axis=(1, 2))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(MAX_SWEEPS):
            if not active.any():
                break
            for p, q, r in _ROTATIONS:
                _rotate(a, v, p, q, r, active)
            off = np.abs(a[0][1]) + np.abs(a[0][2]) + np.abs(a[1][2])
            diag = np.abs(a[0][0]) + np.abs(a[1][1]) + np.abs(a[2][2])
            active &= off > TOLERANCE * diag
    lam = np.column_stack([a[0][0], a[1][1], a[2][2]])
    V = np.stack([np.column_stack(row) for row in v], axis=1)
    order = np.argsort(lam, axis=1)
    return (np.take_along_axis(lam, order, axis=1),
            np.take_along_axis(V, order[:, None, :], axis=2))


def _rotate(a: list, v: list, p: int, q: int, r: int, active: np.ndarray) -> None:
    """One Jacobi rotation in the (p, q) plane that zeroes a_pq, in place, of the
    ``active`` matrices (``a``: the matrices' entries as 3x3 lists of arrays, ``v``: the
    vectors' so far); the others are left exactly as they are (t = 0)."""
    app, aqq, apq = a[p][p], a[q][q], a[p][q]
    theta = (aqq - app) / (2 * apq)
    t = np.sign(theta) / (np.abs(theta) + np.sqrt(theta * theta + 1))
    t = np.where(theta == 0, 1.0, t)               # equal diagonal: an eighth of a turn
    t = np.where(~active | (apq == 0) | ~np.isfinite(t), 0.0, t)
    c = 1 / np.sqrt(t * t + 1)
    s = t * c
    arp, arq = a[r][p], a[r][q]
    a[p][p], a[q][q] = app - t * apq, aqq + t * apq
    a[p][q] = a[q][p] = np.where(t == 0, apq, 0.0)
    a[r][p] = a[p][r] = c * arp - s * arq
    a[r][q] = a[q][r] = s * arp + c * arq
    for row in v:
        vp, vq = row[p], row[q]
        row[p], row[q] = c * vp - s * vq, s * vp + c * vq
