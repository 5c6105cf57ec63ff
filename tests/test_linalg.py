"""The batched 3x3 eigendecomposition: numpy's eigh's answer, at a fraction of its cost."""

from __future__ import annotations

import numpy as np
import pytest

from dvf_geo import linalg
from dvf_geo.linalg import eigh3, eigvalsh3


def _covariances(n: int, seed: int = 0) -> np.ndarray:
    """Symmetric matrices as the engine and the series make them: variances from 1e-10 to
    1e6 m² in random axes, some with two or three equal, some singular, some diagonal."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    lam = 10.0 ** rng.uniform(-10, 6, size=(n, 3))
    lam[: n // 10, 1] = lam[: n // 10, 0]                       # a repeated eigenvalue
    lam[n // 10: n // 5] = 1e-6                                 # isotropic
    lam[n // 5: n // 4, 2] = 0.0                                # singular
    M = np.einsum("nik,nk,njk->nij", Q, lam, Q)
    M[n // 4: n // 3] = np.diag([3.0, 1e6, 2e-8])               # already diagonal
    return (M + M.transpose(0, 2, 1)) / 2


def test_decomposition_is_numpys_to_rounding():
    M = _covariances(20_000).reshape(100, 200, 3, 3)            # any leading shape
    lam, V = eigh3(M)
    ref = np.linalg.eigvalsh(M)
    norm = np.linalg.norm(M, axis=(-1, -2))
    assert lam.shape == (100, 200, 3) and V.shape == (100, 200, 3, 3)
    assert np.all(np.diff(lam, axis=-1) >= 0)                   # ascending, as eigh's
    assert np.max(np.abs(lam - ref).max(-1) / norm) < 1e-14
    rebuilt = np.einsum("...ik,...k,...jk->...ij", V, lam, V)
    assert np.max(np.abs(rebuilt - M).max((-1, -2)) / norm) < 1e-14
    assert np.max(np.abs(np.swapaxes(V, -1, -2) @ V - np.eye(3))) < 1e-14
    assert np.array_equal(eigvalsh3(M), lam)


def test_chunks_and_nan_stay_apart(monkeypatch):
    M = _covariances(1_000, seed=1)
    M[17, 0, 1] = M[17, 1, 0] = np.nan
    whole = eigh3(M)
    monkeypatch.setattr(linalg, "CHUNK", 64)
    parts = eigh3(M)
    assert np.isnan(whole[0][17]).all() and np.isfinite(np.delete(whole[0], 17, 0)).all()
    for a, b in zip(whole, parts):
        assert np.array_equal(a, b, equal_nan=True)


@pytest.mark.parametrize("M", [np.eye(3), np.zeros((3, 3)), np.diag([2.0, 2.0, 1.0]),
                               np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 5.0]])])
def test_exact_cases(M):
    lam, V = eigh3(M[None])
    assert np.allclose(lam[0], np.linalg.eigvalsh(M), atol=1e-15)
    assert np.allclose(V[0] @ np.diag(lam[0]) @ V[0].T, M, atol=1e-15)
