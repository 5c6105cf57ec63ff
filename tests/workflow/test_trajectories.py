"""The per-point adjustment of a series' pairs (dvf_geo.workflow.trajectories)."""

from __future__ import annotations

import numpy as np
import pytest

from dvf_geo.dimensions import FREE_VARIANCE, within_95
from dvf_geo.workflow.trajectories import (
    Trajectories,
    adjust,
    estimate_components,
    fill_free,
    local_factor,
    observation,
    scale,
    series_pairs,
)

TIMES = np.array([0.0, 30.0, 75.0, 100.0, 140.0]) / 365.25


def _random_cov(rng, n, lo=1e-5, hi=1e-3):
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    return np.einsum("nij,nj,nkj->nik", q, rng.uniform(lo, hi, (n, 3)), q)


def _simulate(rng, n_points, times, rho, truth=None):
    """Pairs observed with the shared-epoch error model of the module at share ``rho``."""
    n = len(times) - 1
    pairs = series_pairs(n + 1)
    if truth is None:
        truth = np.cumsum(rng.normal(0, 0.1, (n_points, n, 3)), axis=1)
    cov = np.stack([_random_cov(rng, n_points) for _ in pairs], 1)
    lam, V = np.linalg.eigh(cov)
    root = np.einsum("npij,npj,npkj->npik", V, np.sqrt(lam), V)
    z_e, z_p = rng.normal(size=(n_points, n + 1, 3)), rng.normal(size=(n_points, len(pairs), 3))
    d = np.empty((n_points, len(pairs), 3))
    for p, (a, b) in enumerate(pairs):
        e = np.sqrt(rho / 2) * (z_e[:, b] - z_e[:, a]) + np.sqrt(1 - rho) * z_p[:, p]
        d[:, p] = truth[:, b - 1] - (truth[:, a - 1] if a else 0.0) \
            + np.einsum("nij,nj->ni", root[:, p], e)
    return pairs, truth, d, cov


def test_pairs_of_a_series():
    assert series_pairs(2) == [(0, 1)]
    assert series_pairs(4) == [(0, 1), (0, 2), (0, 3), (1, 2), (2, 3)]


def test_exact_observations_close_exactly():
    rng = np.random.default_rng(0)
    pairs, truth, d, cov = _simulate(rng, 200, TIMES, 0.0)
    n = len(TIMES) - 1
    tr = adjust(_exact(truth, pairs), cov, pairs, TIMES, 0.3)
    assert np.allclose(tr.x, truth, atol=1e-9)
    assert (tr.dof == 3 * (len(pairs) - n)).all() and np.allclose(tr.chi2, 0, atol=1e-9)
    assert not tr.closure.any()


def _exact(truth, pairs):
    """The pairs' error-free observations of a (N, n, 3) cumulative truth."""
    return np.stack([truth[:, b - 1] - (truth[:, a - 1] if a else 0.0) for a, b in pairs], 1)


def test_linear_and_quadratic_motion_give_velocity_and_acceleration():
    rng = np.random.default_rng(1)
    v, a = np.array([0.3, -0.2, 0.1]), np.array([5.0, 0.0, -4.0])
    tau = TIMES[1:, None]
    pairs, _, _, cov = _simulate(rng, 50, TIMES, 0.0)
    quad = adjust(_exact(np.broadcast_to(tau * v + 0.5 * tau ** 2 * a, (50, 4, 3)), pairs),
                  cov, pairs, TIMES, 0.0)
    assert np.allclose(quad.acceleration, a, atol=1e-6)
    lin = adjust(_exact(np.broadcast_to(tau * v, (50, 4, 3)), pairs), cov, pairs, TIMES, 0.0)
    assert np.allclose(lin.velocity, v, atol=1e-9) and np.allclose(lin.acceleration, 0, atol=1e-6)
    # a quadratic motion fitted by a line widens the velocity's uncertainty (a posteriori)
    assert (np.linalg.eigvalsh(quad.velocity_cov)[:, -1]
            > np.linalg.eigvalsh(lin.velocity_cov)[:, -1]).all()


@pytest.mark.parametrize("rho, stated", [(0.0, 1.0), (0.6, 1.0), (0.2, 4.0)])
def test_components_are_estimated_and_the_combination_is_calibrated(rho, stated):
    rng = np.random.default_rng(2)
    pairs, truth, d, cov = _simulate(rng, 6000, TIMES, rho)
    cov = cov * stated                     # the pairs claim ``stated`` times their variance
    share, factor = estimate_components(d, cov, pairs, TIMES)
    assert abs(share - rho) < 0.15 and abs(factor * stated - 1) < 0.15
    tr = adjust(d, cov * factor, pairs, TIMES, share)
    assert 0.93 <= 1 - tr.closure.mean() <= 0.97
    n = len(TIMES) - 1
    err = tr.x[:, -1] - truth[:, -1]
    assert 0.93 <= within_95(err, tr.cov[:, -1]).mean() <= 0.97
    direct = d[:, pairs.index((0, n))] - truth[:, -1]
    # combining the direct with the chained estimates is never worse than the direct alone
    assert np.mean((err ** 2).sum(1)) < np.mean((direct ** 2).sum(1))


def test_a_gross_error_fails_the_closure_and_widens_the_uncertainty():
    rng = np.random.default_rng(3)
    pairs, truth, d, cov = _simulate(rng, 500, TIMES, 0.3)
    d[:100, pairs.index((1, 2))] += 0.5                    # one wrong consecutive pair
    tr = adjust(d, cov, pairs, TIMES, 0.3)
    assert tr.closure[:100].all() and tr.closure[100:].mean() < 0.1
    err = tr.x[:100, -1] - truth[:100, -1]
    assert within_95(err, tr.cov[:100, -1]).mean() > 0.8   # its variance factor widens it


def test_normal_only_and_missing_observations():
    n_pts = 4
    normal = np.tile([0.0, 0.6, 0.8], (n_pts, 1)).astype(np.float32)
    d0, cov0 = observation(np.full((n_pts, 3), np.nan), np.full((n_pts, 3, 3), np.nan),
                           normal, np.full(n_pts, 0.1), np.full(n_pts, 1e-4))
    assert np.allclose(d0, 0.1 * normal) and (np.linalg.eigvalsh(cov0) > 0).all()
    lam = np.linalg.eigvalsh(cov0)
    assert np.allclose(lam[:, 0], 1e-4) and np.allclose(lam[:, 1:], FREE_VARIANCE)
    times = np.array([0.0, 1.0, 2.0])
    pairs = series_pairs(3)                               # (0,1), (0,2), (1,2)
    d = np.full((n_pts, 3, 3), np.nan)
    cov = np.full((n_pts, 3, 3, 3), np.nan)
    d[:, 0], cov[:, 0] = d0, cov0                          # E1: along the normal only
    d[:2, 1], cov[:2, 1] = [0.2, 0.1, 0.0], 1e-4 * np.eye(3)
    tr = adjust(d, cov, pairs, times, 0.0)
    rank1 = (np.linalg.eigvalsh(tr.cov[:, 0]) < 1e4).sum(1)
    assert (rank1 == 1).all()
    assert np.allclose(tr.x[:, 0] @ normal[0].astype(float), 0.1, atol=1e-6)
    assert np.allclose(tr.x[:2, 1], [0.2, 0.1, 0.0]) and (tr.dof == 0).all()
    assert np.isnan(tr.cov[2:, 1]).sum() == 0                   # free: FREE_VARIANCE
    assert (np.linalg.eigvalsh(tr.cov[2:, 1]) >= 1e4).all()
    # the run's own vectors fill the directions the adjustment leaves free
    direct = np.full((n_pts, 2, 3), np.nan)
    direct[:, 0] = [0.05, 0.06, 0.08]
    filled = fill_free(tr, direct, weak=1.0)
    assert isinstance(filled, Trajectories)
    assert filled.vector[:, 0].all() and not filled.vector[2:, 1].any()
    assert np.allclose(filled.x[:, 0] @ normal[0].astype(float), 0.1, atol=1e-6)
    assert np.allclose(np.cross(filled.x[:, 0] - direct[:, 0], normal[0]), 0, atol=1e-6)


def test_local_factor_calibrates_each_kind_of_ground():
    rng = np.random.default_rng(4)
    pairs, truth, d, cov = _simulate(rng, 8000, TIMES, 0.3)
    xyz = np.column_stack([rng.uniform(0, 100, 8000), rng.uniform(0, 50, 8000),
                           np.zeros(8000)])
    right = xyz[:, 0] > 50
    cov[right] *= 0.25                    # these pairs claim a quarter of their variance
    share, factor = estimate_components(d, cov, pairs, TIMES)
    tr = adjust(d, cov * factor, pairs, TIMES, share)
    err = tr.x[:, -1] - truth[:, -1]
    before = [within_95(err[m], tr.cov[m, -1]).mean() for m in (~right, right)]
    assert before[0] > 0.97 and before[1] < 0.93            # one factor cannot fit both
    f = local_factor(xyz, tr)
    assert (f >= 1).all() and np.median(f[right]) > np.median(f[~right]) + 0.1
    tr = scale(tr, f)
    after = [within_95(err[m], tr.cov[m, -1]).mean() for m in (~right, right)]
    assert after[0] >= before[0] and 0.93 <= after[1] <= 0.98


def test_cholesky_path_equals_the_eigenbasis_solution():
    """Normal equations solved by Cholesky where they are definite equal the pseudo-inverse
    in the eigenbasis, and the others keep their free directions."""
    from dvf_geo.dimensions import DETERMINED_LIMIT
    from dvf_geo.workflow.trajectories import _definite, _solve

    rng = np.random.default_rng(3)
    A = rng.normal(size=(400, 9, 6))
    A[::3, :, 0] = 0.0                               # every third: one free parameter
    A[1::7, :, :] *= 3e-3                            # some: below the determined limit
    N = A.transpose(0, 2, 1) @ A
    b = rng.normal(size=(400, 6))
    floor = 1.0 / DETERMINED_LIMIT
    np.testing.assert_array_equal(_definite(N, floor), np.linalg.eigvalsh(N)[:, 0] > floor)
    sol, cov, rank, logdet = _solve(N, b)
    mu, W = np.linalg.eigh(N)
    det = mu > floor
    inv = np.where(det, 1.0 / np.where(det, mu, 1.0), 0.0)
    ref_sol = np.einsum("nij,nj,nkj,nk->ni", W, inv, W, b)
    ref_cov = np.einsum("nij,nj,nkj->nik", W, np.where(det, inv, FREE_VARIANCE), W)
    np.testing.assert_allclose(sol, ref_sol, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(cov, ref_cov, rtol=1e-6, atol=1e-8)
    np.testing.assert_array_equal(rank, det.sum(1))
    np.testing.assert_allclose(logdet, np.where(det, np.log(np.where(det, mu, 1.0)), 0).sum(1))
    assert (rank[::3] <= 5).all() and (rank == 6).sum() > 100 and (rank < 6).sum() > 100


def _dense_system(d, cov, pairs, n, rho):
    """The whitened system written out row by row from the module's error model: one row per
    pair and determined direction, design A, values y and correlation R (the reference).
    Each pair's eigenbasis is the module's (:func:`~dvf_geo.linalg.eigh3`): a normal-only
    pair's 1e-4 against 1e6 m² leaves its small variance uncertain in the sixth digit
    whichever decomposition is used, so the reference must share it."""
    from dvf_geo.dimensions import DETERMINED_LIMIT
    from dvf_geo.linalg import eigh3

    rows_a, rows_y, loads = [], [], []
    for p, (a, b) in enumerate(pairs):
        lam, V = eigh3(cov[p])
        for j in range(3):
            if not (np.isfinite(d[p]).all() and 1e-12 < lam[j] < DETERMINED_LIMIT):
                continue
            row = np.zeros(3 * n)
            row[3 * (b - 1):3 * b] += V[:, j] / np.sqrt(lam[j])
            if a > 0:
                row[3 * (a - 1):3 * a] -= V[:, j] / np.sqrt(lam[j])
            load = np.zeros(3 * (n + 1))                # on the epochs' shared errors
            load[3 * b:3 * b + 3], load[3 * a:3 * a + 3] = V[:, j], -V[:, j]
            rows_a.append(row), rows_y.append(V[:, j] @ d[p] / np.sqrt(lam[j]))
            loads.append(load)
    G = np.array(loads)
    R = (1 - rho) * np.eye(len(G)) + rho / 2 * G @ G.T
    return np.array(rows_a), np.array(rows_y), R


def test_normal_equations_equal_the_dense_whitened_system():
    """AᵀR⁻¹A, AᵀR⁻¹y, yᵀR⁻¹y and log|R| from the pairs' 3x3 terms (Woodbury) equal those of
    the whitened system written out in full, with missing, normal-only and degenerate pairs."""
    from dvf_geo.workflow.trajectories import _gram, _normal_equations

    rng = np.random.default_rng(8)
    n, N = 3, 40
    pairs = series_pairs(n + 1)
    d = rng.normal(0, 0.1, (N, len(pairs), 3))
    cov = np.stack([_random_cov(rng, N) for _ in pairs], 1)
    d[::5, 1] = np.nan                                              # a pair missing
    u = rng.normal(size=(N, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    nn = np.einsum("ni,nj->nij", u, u)
    cov[1::4, 2] = 1e-4 * nn[1::4] + FREE_VARIANCE * (np.eye(3) - nn[1::4])   # normal only
    w = _gram(d, cov, pairs, n)
    for rho in (0.0, 0.3, 0.9):
        normal, rhs, yy, logdet = _normal_equations(w, rho, with_logdet=True)
        for i in range(N):
            A, y, R = _dense_system(d[i], cov[i], pairs, n, rho)
            Ri = np.linalg.inv(R)
            np.testing.assert_allclose(normal[i], A.T @ Ri @ A, rtol=1e-9, atol=1e-6)
            np.testing.assert_allclose(rhs[i], A.T @ Ri @ y, rtol=1e-9, atol=1e-6)
            np.testing.assert_allclose(yy[i], y @ Ri @ y, rtol=1e-9)
            np.testing.assert_allclose(logdet[i], np.linalg.slogdet(R)[1], rtol=1e-9,
                                       atol=1e-9)
            assert w.rows[i] == len(y)


def test_fits_from_the_normal_equations_equal_the_whitened_least_squares():
    """The GLS fit from AᵀR⁻¹A, AᵀR⁻¹y, yᵀR⁻¹y (all parameters, or a map H of fewer) gives
    the solution and residual χ² of least squares on the system whitened by R's Cholesky
    factor."""
    from dvf_geo.workflow.trajectories import _fit

    rng = np.random.default_rng(5)
    N, M, U = 300, 12, 6
    A, y = rng.normal(size=(N, M, U)), rng.normal(size=(N, M))
    C = rng.normal(size=(N, M, M)) * 0.2
    R = C @ C.transpose(0, 2, 1) + np.eye(M)
    H = np.kron(np.array([[1.0], [2.0]]), np.eye(3))                 # (6, 3)
    G = np.linalg.cholesky(R)
    At, yt = np.linalg.solve(G, A), np.linalg.solve(G, y[..., None])[..., 0]
    equations = (At.transpose(0, 2, 1) @ At, np.einsum("nmu,nm->nu", At, yt),
                 np.einsum("nm,nm->n", yt, yt))
    for h in (None, H):
        design = At if h is None else At @ h
        ref = np.stack([np.linalg.lstsq(d, v, rcond=None)[0] for d, v in zip(design, yt)])
        chi2 = np.sum((yt - np.einsum("nmu,nu->nm", design, ref)) ** 2, axis=1)
        sol, _, t2, rank, _ = _fit(*equations, h)
        np.testing.assert_allclose(sol, ref, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(t2, chi2, rtol=1e-8, atol=1e-10)
        assert (rank == design.shape[-1]).all()
