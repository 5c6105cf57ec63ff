"""The displacement history of every reference point, adjusted from the pairs of a series.

Each pair (a, b) of epochs observes, at a reference point of E0, the difference x_b - x_a of
the cumulative displacements since E0 (x_0 = 0). The direct pairs (0, i) and the consecutive
pairs (i-1, i) together over-determine x_1..x_n; a least-squares adjustment per point (as in
a geodetic network) gives the combined x with its covariance, the velocity and the
acceleration, and one joint χ² test of the residuals: the closure of direct against chained.

Pairs that share an epoch share that epoch's scan, so their errors correlate. Each pair's
error is modelled as Σ^{1/2}(√(ρ/2)(s_a z_a + s_b z_b) + √(1-ρ) z_ab), z_e a standard normal
vector per epoch, z_ab one per pair, s = -1 for the pair's first epoch and +1 for its second:
the pair's covariance stays Σ and two pairs sharing epoch e get the cross-covariance
s s ρ/2 Σ_p^{1/2} Σ_q^{1/2}. The share ρ and a variance factor s² of the pairs' covariances are
estimated from the closures themselves (variance components, :func:`estimate_components`).
Only the determined directions of each pair (variance below :data:`DETERMINED_LIMIT`) enter:
in each pair's eigenbasis the whitened cross-covariance is s s ρ/2 V_pᵀV_q, whatever the
variances.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from ..dimensions import DETERMINED_LIMIT, FREE_VARIANCE, trace_below
from ..linalg import eigh3

#: Memory of the points adjusted at once: about 8 (64 m + 54 (n+1)²) bytes per point for m
#: pairs of n + 1 epochs (the pairs' 3x3 terms and the Gram matrices of :class:`_Gram`), so
#: the chunk shrinks as the series grows and the peak stays bounded whatever the number of
#: points.
CHUNK_BYTES = 128 * 2**20
#: The largest shared share ρ (at 1 the model is singular).
MAX_SHARE = 0.9
#: Closure tests around each point that set its local variance factor.
LOCAL_TESTS = 200
#: One point in this many has its local factor computed; the others take their nearest's.
LOCAL_STEP = 8
#: Threads that adjust chunks of points at once (numpy releases the GIL in them).
THREADS = min(2, os.cpu_count() or 1)


def chunk_points(m: int) -> int:
    """Points adjusted at once for ``m`` pairs (2n - 1 for n + 1 epochs)."""
    n = (m + 1) // 2
    return max(500, CHUNK_BYTES // (8 * (64 * m + 54 * (n + 1) ** 2)))


def series_pairs(n_epochs: int) -> list[tuple[int, int]]:
    """The pairs of a series of ``n_epochs``: the direct pairs (0, i) for i = 1..n, then the
    consecutive pairs (i-1, i) for i = 2..n ((0, 1) is both)."""
    n = n_epochs - 1
    return [(0, i) for i in range(1, n + 1)] + [(i - 1, i) for i in range(2, n + 1)]


def observation(d: np.ndarray, cov: np.ndarray, normal: np.ndarray, distance: np.ndarray,
                variance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One pair's observation at each point: its vector and covariance, or where it has
    no vector, its normal distance as a rank-1 vector (free across the normal)."""
    d, cov = np.array(d, np.float64), np.array(cov, np.float64)
    vec = np.isfinite(d).all(1) & np.isfinite(cov).all((1, 2))
    nrm = ~vec & np.isfinite(distance) & (variance > 0) & np.isfinite(normal).all(1)
    u = np.asarray(normal[nrm], np.float64)
    u /= np.linalg.norm(u, axis=1, keepdims=True)        # stored as float32
    nn = np.einsum("ni,nj->nij", u, u)
    d[nrm] = distance[nrm, None] * u
    cov[nrm] = variance[nrm, None, None] * nn + FREE_VARIANCE * (np.eye(3) - nn)
    none = ~(vec | nrm)
    d[none], cov[none] = np.nan, np.nan
    return d, cov


@dataclass
class Trajectories:
    """The adjusted history of N points over n later epochs (see the module docstring).

    ``x``: (N, n, 3) cumulative displacement (determined directions; 0 in free ones),
    ``cov``: (N, n, 3, 3); ``velocity``, ``acceleration``: (N, 3) with (N, 3, 3)
    covariances (NaN acceleration with fewer than 3 later epochs); ``chi2``, ``dof``: the
    closure test's statistic and degrees of freedom (0: nothing to close); ``share``: ρ.
    """

    x: np.ndarray
    cov: np.ndarray
    velocity: np.ndarray
    velocity_cov: np.ndarray
    acceleration: np.ndarray
    acceleration_cov: np.ndarray
    chi2: np.ndarray
    dof: np.ndarray
    share: float
    vector: np.ndarray | None = None      #: (N, n): a vector is given (see fill_free)

    @property
    def closure(self) -> np.ndarray:
        """1 where the closure test fails at 95 %."""
        return fails(self.chi2, self.dof)


def fill_free(traj: Trajectories, direct: np.ndarray, weak: float) -> Trajectories:
    """Give a vector wherever all its directions are determined or the direct pair gave
    one, so the series never has fewer vectors than its pairs.

    A direction counts as determined where its variance is below ``weak`` (e.g. the square
    of the scan resolution): a direction that only the angle between two pairs' planes
    fixes is not. Undetermined directions become free (FREE_VARIANCE); where the direct
    pair gave a vector they take its components."""
    finite = np.isfinite(traj.cov).all((-1, -2))
    limit = min(weak, DETERMINED_LIMIT)
    look = ~trace_below(traj.cov, limit)          # elsewhere nothing is free
    x, cov = traj.x.copy(), traj.cov.copy()
    free = np.zeros(finite.shape + (3,), bool)
    if look.any():
        c, fin = traj.cov[look], finite[look]
        lam, V = eigh3(np.where(fin[..., None, None], c, 0.0))
        has = np.isfinite(direct[look]).all(-1)
        fr = ~fin[..., None] | (lam >= limit)
        proj = np.einsum("kia,ka,kja->kij", V, fr, V)        # onto the free directions
        xl = np.nan_to_num(traj.x[look])
        x[look] = np.where(has[..., None], xl + np.einsum("kij,kj->ki", proj, np.where(
            has[..., None], direct[look], 0.0) - xl), traj.x[look])
        swap = fr.any(-1) & fin
        lam = np.where(fr, FREE_VARIANCE, lam)
        cov[look] = np.where(swap[..., None, None], np.einsum("kia,ka,kja->kij", V, lam, V), c)
        free[look] = fr
    has = np.isfinite(direct).all(-1)
    traj.x, traj.cov, traj.vector = x, cov, ~free.any(-1) | has
    return traj


def local_factor(xyz: np.ndarray, traj: Trajectories, k: int = LOCAL_TESTS) -> np.ndarray:
    """Each point's variance factor relative to the series-wide one: the 95 % quantile of
    χ²/χ²_dof,0.95 over the closure tests of its ``k`` nearest tested points, at least 1
    (1 where fewer than ``k`` points are tested). The quantile is taken around every
    :data:`LOCAL_STEP`-th point (a seeded sample) and each point takes its nearest one's:
    ``k`` neighbours span many sample spacings, so the factor barely changes between them.

    The pairs' errors differ between kinds of ground (a slide, a smooth slope, stable
    rock); the closures around a point show where its 95 % region must be wider. It is
    never narrowed: the closures do not see the errors the direct and chained estimates
    share, so a region whose closures are tight is not shown to be better."""
    from scipy.spatial import cKDTree

    tested = traj.dof > 0
    if tested.sum() < k:
        return np.ones(len(xyz))
    ratio = traj.chi2[tested] / chi2_quantile(0.95, traj.dof[tested])
    origin = xyz.min(axis=0)
    tree = cKDTree(xyz[tested] - origin)
    rng = np.random.default_rng(0)
    anchors = np.sort(rng.choice(len(xyz), max(1, len(xyz) // LOCAL_STEP), replace=False))
    at = np.empty(len(anchors))
    for s in range(0, len(anchors), 20_000):
        _, idx = tree.query(xyz[anchors[s:s + 20_000]] - origin, k=k, workers=-1)
        at[s:s + 20_000] = np.quantile(ratio[idx], 0.95, axis=1)
    _, near = cKDTree(xyz[anchors] - origin).query(xyz - origin, workers=-1)
    return np.maximum(at[near], 1.0)


def scale(traj: Trajectories, f: np.ndarray) -> Trajectories:
    """The trajectories with every covariance of point i multiplied by f[i]."""
    traj.cov = traj.cov * f[:, None, None, None]
    for name in ("velocity_cov", "acceleration_cov"):
        setattr(traj, name, getattr(traj, name) * f[:, None, None])
    return traj


def chi2_quantile(q: float, dof: np.ndarray) -> np.ndarray:
    """``chi2.ppf(q, dof)`` of integer degrees of freedom (at least 1), looked up in a table
    of them: the same values, without one evaluation per point."""
    dof = np.asarray(dof, np.int64)
    table = chi2.ppf(q, np.arange(1, int(dof.max(initial=1)) + 1))
    return table[dof - 1]


def fails(stat: np.ndarray, dof: np.ndarray) -> np.ndarray:
    """Whether χ² statistics exceed their 95 % quantile (False at 0 degrees of freedom)."""
    return (dof > 0) & (stat > chi2_quantile(0.95, np.maximum(dof, 1)))


def _pair_terms(d: np.ndarray, cov: np.ndarray):
    """Each pair's determined part, from its eigenbasis: Σ⁺ (the inverse over the determined
    directions), Σ^-1/2 there and the projector onto them (N, m, 3, 3), Σ⁺d and Σ^-1/2 d
    (N, m, 3), and per point Σ dᵀΣ⁺d and the number of determined directions."""
    ok = np.isfinite(d).all(-1) & np.isfinite(cov).all((-1, -2))
    safe = np.where(ok[..., None, None], cov, np.eye(3))
    lam, V = eigh3(safe)
    det = ok[..., None] & (lam < DETERMINED_LIMIT) & (lam > 1e-12)
    inv = np.where(det, 1.0 / np.sqrt(np.where(det, lam, 1.0)), 0.0)
    y = np.einsum("nmij,nmi->nmj", V, np.where(ok[..., None], d, 0.0)) * inv   # whitened
    Vt = V.transpose(0, 1, 3, 2)
    Vi = V * inv[..., None, :]
    terms = (Vi * inv[..., None, :]) @ Vt, Vi @ Vt, (V * det[..., None, :]) @ Vt
    return (*terms, (Vi @ y[..., None])[..., 0], (V @ y[..., None])[..., 0],
            np.einsum("nmj,nmj->n", y, y), det.sum((1, 2)))


def _signs(pairs: list[tuple[int, int]], n: int) -> np.ndarray:
    """(m, n + 1): -1 at each pair's first epoch, +1 at its second (the coefficients of
    x_0..x_n in its observation, and of its epochs' shared errors)."""
    S = np.zeros((len(pairs), n + 1))
    for p, (a, b) in enumerate(pairs):
        S[p, a], S[p, b] = -1.0, 1.0
    return S


def _blocks(X: np.ndarray, L: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Σ_p L_pi M_pj X_p as block (i, j) of an (N, 3a, 3b) matrix, from (N, m, 3, 3) ``X``
    and (m, a), (m, b) coefficients (a small product per point: no threads of BLAS's own
    beside the adjustment's)."""
    N, (a, b) = len(X), (L.shape[1], M.shape[1])
    Y = np.einsum("pi,pj->ijp", L, M).reshape(a * b, len(L)) @ X.reshape(N, len(L), 9)
    return Y.reshape(N, a, b, 3, 3).transpose(0, 1, 3, 2, 4).reshape(N, 3 * a, 3 * b)


def _stacked(x: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Σ_p L_pi x_p as part i of an (N, 3a) vector, from (N, m, 3) ``x``."""
    return (L.T @ x).reshape(len(x), -1)


@dataclass
class _Gram:
    """A chunk of points' least-squares terms, whatever ρ.

    The whitened system has one row per pair and determined direction: design A (3n
    columns, x_1..x_n), values y and correlation R = (1-ρ)I + (ρ/2)GGᵀ, G (3(n+1) columns)
    the rows' loads on the epochs' shared errors (the module's model: G_(p,j),(e,k) =
    s_p(e) v_pj,k). Everything the fit needs is AᵀA, Aᵀy, yᵀy, F = GᵀA, g = Gᵀy and GᵀG,
    each a sum of the pairs' 3x3 terms, so R is never formed (:func:`_normal_equations`).
    """

    AA: np.ndarray
    Ay: np.ndarray
    yy: np.ndarray
    F: np.ndarray
    g: np.ndarray
    GG: np.ndarray
    rows: np.ndarray         #: the number of determined rows (N,)


def _gram(d, cov, pairs: list[tuple[int, int]], n: int) -> _Gram:
    """One chunk's :class:`_Gram`."""
    S = _signs(pairs, n)
    B = S[:, 1:]                                    # x_0 = 0
    pinv, root, proj, pinv_d, root_d, yy, rows = _pair_terms(d, cov)
    return _Gram(_blocks(pinv, B, B), _stacked(pinv_d, B), yy, _blocks(root, S, B),
                 _stacked(root_d, S), _blocks(proj, S, S), rows)


def _definite(M: np.ndarray, floor: float) -> np.ndarray:
    """Whether each symmetric matrix's smallest eigenvalue exceeds ``floor``: a batched
    Cholesky factorisation of M - floor·I that succeeds."""
    A = M - floor * np.eye(M.shape[-1])
    L = np.zeros_like(A)
    ok = np.ones(len(M), bool)
    for j in range(M.shape[-1]):
        s = A[:, j, j] - np.einsum("nk,nk->n", L[:, j, :j], L[:, j, :j])
        ok &= s > 0
        L[:, j, j] = np.sqrt(np.where(s > 0, s, 1.0))
        L[:, j + 1:, j] = (A[:, j + 1:, j] - np.einsum("nik,nk->ni", L[:, j + 1:, :j],
                                                       L[:, j, :j])) / L[:, j, j, None]
    return ok


def _solve(normal: np.ndarray, rhs: np.ndarray, with_cov: bool = True,
           with_logdet: bool = True):
    """Pseudo-inverse solution, covariance (free directions get FREE_VARIANCE; None unless
    ``with_cov``), the number of determined directions and the log-determinant over them
    (NaN for the fully determined systems unless ``with_logdet``), of batched normal
    equations. Fully determined systems are solved directly, the others in their
    eigenbases."""
    N, U = rhs.shape
    full = _definite(normal, 1.0 / DETERMINED_LIMIT)
    sol, cov = np.empty((N, U)), np.empty((N, U, U)) if with_cov else None
    rank, logdet = np.full(N, U), np.full(N, np.nan)
    if full.any():
        if with_cov:
            cov[full] = np.linalg.inv(normal[full])
            sol[full] = (cov[full] @ rhs[full, :, None])[..., 0]
        else:
            sol[full] = np.linalg.solve(normal[full], rhs[full, :, None])[..., 0]
        if with_logdet:
            L = np.linalg.cholesky(normal[full])
            logdet[full] = 2 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(1)
    rest = ~full
    if rest.any():
        mu, W = np.linalg.eigh(normal[rest])
        det = mu > 1.0 / DETERMINED_LIMIT
        inv = np.where(det, 1.0 / np.where(det, mu, 1.0), 0.0)
        Wt = W.transpose(0, 2, 1)
        sol[rest] = (W @ (inv[..., None] * (Wt @ rhs[rest, :, None])))[..., 0]
        if with_cov:
            cov[rest] = (W * np.where(det, inv, FREE_VARIANCE)[:, None, :]) @ Wt
        rank[rest] = det.sum(1)
        logdet[rest] = np.where(det, np.log(np.where(det, mu, 1.0)), 0.0).sum(1)
    return sol, cov, rank, logdet


def _normal_equations(w: _Gram, share: float, with_logdet: bool = False):
    """AᵀR⁻¹A, AᵀR⁻¹y, yᵀR⁻¹y and log|R| (None unless ``with_logdet``) of the chunk's GLS
    problems at ``share`` ρ, by Woodbury: R⁻¹ = (I - αG(I + αGᵀG)⁻¹Gᵀ)/(1-ρ),
    α = ρ/(2(1-ρ)), one solve with I + αGᵀG (3(n+1) rows, fewer than R's 3m) per point."""
    c = 1.0 / (1.0 - share)
    logdet = w.rows * np.log1p(-share) if with_logdet else None
    if share == 0:
        return w.AA, w.Ay, w.yy, logdet
    alpha = share * c / 2
    K = alpha * w.GG
    K[:, np.arange(K.shape[1]), np.arange(K.shape[1])] += 1.0
    Z = np.linalg.solve(K, np.concatenate([w.F, w.g[..., None]], axis=-1))
    Ft = w.F.transpose(0, 2, 1)
    normal = c * (w.AA - alpha * (Ft @ Z[..., :-1]))
    rhs = c * (w.Ay - alpha * (Ft @ Z[..., -1:])[..., 0])
    yy = c * (w.yy - alpha * np.einsum("ne,ne->n", w.g, Z[..., -1]))
    if with_logdet:
        logdet = logdet + 2 * np.log(np.diagonal(np.linalg.cholesky(K), axis1=1,
                                                 axis2=2)).sum(1)
    return (normal + normal.transpose(0, 2, 1)) / 2, rhs, yy, logdet


def _fit(normal: np.ndarray, rhs: np.ndarray, yy: np.ndarray, H: np.ndarray | None = None,
         likelihood: bool = False):
    """GLS fit from the normal equations (:func:`_normal_equations`) of the parameters
    ``H`` (U, k) maps to the design's (all of them where None): solution, covariance,
    residual χ², the number of determined parameters and the log-determinant of the normal
    matrix over them (``likelihood``: the log-determinant instead of the covariance)."""
    if H is not None:
        normal, rhs = H.T @ normal @ H, rhs @ H
    sol, cov, rank, logdet = _solve(normal, rhs, with_cov=not likelihood,
                                    with_logdet=likelihood)
    t2 = yy - 2 * np.einsum("nu,nu->n", sol, rhs) \
        + np.einsum("nu,nuv,nv->n", sol, normal, sol)
    return sol, cov, np.maximum(t2, 0.0), rank, logdet


def _adjust_chunk(w: _Gram, times, share: float, with_rates: bool = True) -> dict:
    """Adjust one chunk of points at the shared share ``share``: see :func:`adjust`."""
    N, n = len(w.yy), w.AA.shape[-1] // 3
    *equations, log_r = _normal_equations(w, share, with_logdet=not with_rates)
    x, cx, t2, rank, logdet = _fit(*equations, likelihood=not with_rates)
    dof = np.maximum(w.rows - rank, 0)
    out = {"x": x.reshape(N, n, 3), "cov_full": cx, "chi2": t2, "dof": dof}
    if not with_rates:                  # the components' likelihood: log |R| |AᵀR⁻¹A|
        out["logdet"] = log_r + logdet
    else:
        tau = np.asarray(times[1:], np.float64) - times[0]
        eye = np.eye(3)
        for name, H in (("velocity", np.kron(tau[:, None], eye)),
                        ("acceleration", np.kron(np.column_stack([tau, tau ** 2 / 2]), eye))):
            if name == "acceleration" and n < 3:
                out[name] = np.full((N, 3), np.nan)
                out[name + "_cov"] = np.full((N, 3, 3), np.nan)
                continue
            sol, c, t, r, _ = _fit(*equations, H)
            # the model's misfit (a slide that accelerates is not linear) widens the rate's
            # uncertainty: a posteriori variance factor where it exceeds 1
            f = np.maximum(1.0, t / np.maximum(w.rows - r, 1))
            k = 0 if name == "velocity" else 3
            out[name] = sol[:, k:k + 3]
            out[name + "_cov"] = c[:, k:k + 3, k:k + 3] * f[:, None, None]
    return out


def _slices(N: int, m: int) -> list[slice]:
    """Chunks of the N points for m pairs: :func:`chunk_points` shared among the threads."""
    step = max(500, chunk_points(m) // THREADS)
    return [slice(s, s + step) for s in range(0, N, step)]


def _mapped(fn, items):
    """``fn`` over ``items`` on :data:`THREADS` threads (numpy's linear algebra releases
    the GIL), in order; each item's result is independent of the others."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    if THREADS < 2 or len(items) < 2:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(THREADS) as pool:
        pending: deque = deque()
        for item in items:                    # at most THREADS + 1 chunks in memory
            pending.append(pool.submit(fn, item))
            if len(pending) > THREADS:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def adjust(d: np.ndarray, cov: np.ndarray, pairs: list[tuple[int, int]], times: np.ndarray,
           share: float) -> Trajectories:
    """Adjust every point's history.

    Parameters
    ----------
    d, cov
        (N, m, 3) observations and (N, m, 3, 3) covariances of the ``pairs`` (NaN: none).
    times
        The n + 1 epochs' times (any unit: velocities come out per that unit).
    share
        ρ, the share of each pair's variance that comes from its two epochs' scans.
    """
    n = len(times) - 1
    N = len(d)
    x, cx = np.full((N, n, 3), np.nan), np.full((N, n, 3, 3), np.nan)
    v, cv, a, ca = (np.full((N, 3), np.nan), np.full((N, 3, 3), np.nan),
                    np.full((N, 3), np.nan), np.full((N, 3, 3), np.nan))
    t2, dof = np.zeros(N), np.zeros(N, np.int64)
    def one(sl):
        return _adjust_chunk(_gram(d[sl], cov[sl], pairs, n), times, share)

    slices = _slices(N, len(pairs))
    for sl, o in zip(slices, _mapped(one, slices)):
        f = np.where(fails(o["chi2"], o["dof"]), o["chi2"] / np.maximum(o["dof"], 1), 1.0)
        blocks = o["cov_full"].reshape(-1, n, 3, n, 3)
        x[sl] = o["x"]
        cx[sl] = np.einsum("nijik->nijk", blocks) * f[:, None, None, None]
        v[sl], cv[sl] = o["velocity"], o["velocity_cov"] * f[:, None, None]
        a[sl], ca[sl] = o["acceleration"], o["acceleration_cov"] * f[:, None, None]
        t2[sl], dof[sl] = o["chi2"], o["dof"]
    return Trajectories(x, cx, v, cv, a, ca, t2, dof, share)


def _median_factor(stat: np.ndarray, dof: np.ndarray) -> float:
    """The variance factor at which the median p-value of the χ² statistics is one half
    (bisection on its log: the median falls as the factor grows)."""
    lo, hi = -12.0, 12.0
    for _ in range(40):
        mid = (lo + hi) / 2
        p = np.median(chi2.cdf(stat / np.exp(mid), dof))
        lo, hi = (mid, hi) if p > 0.5 else (lo, mid)
    return float(np.exp((lo + hi) / 2))


def estimate_components(d: np.ndarray, cov: np.ndarray, pairs: list[tuple[int, int]],
                        times: np.ndarray, sample: int = 10_000, seed: int = 0
                        ) -> tuple[float, float]:
    """The shared share ρ and the variance factor s² of the pairs' covariances, from the
    closures of a random sample of points (variance components).

    ρ maximises a robust restricted likelihood of the closures: for each ρ on a grid, with
    the factor at which the tests' median p-value is one half,
    -½ Σ (dof log s² + log|R_ρ| + log|AᵀR_ρ⁻¹A| + min(χ²/s², χ²_dof,0.99)) (the cap keeps
    gross errors from steering it). s² then makes 95 % of the closure tests pass: the pairs'
    95 % regions are scaled to what the closures show (their errors are heavy-tailed, so a
    factor fitted to the bulk would leave the tails over-confident). (0, 1) where nothing
    can be closed (two epochs).
    """
    n = len(times) - 1
    if n < 2 or not len(d):
        return 0.0, 1.0
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(d), min(sample, len(d)), replace=False)
    d, cov = d[idx], cov[idx]
    chunks = [_gram(d[sl], cov[sl], pairs, n) for sl in _slices(len(d), len(pairs))]
    grid = np.linspace(0.0, MAX_SHARE, 7)
    keys = ("chi2", "dof", "logdet")

    def test(job):
        o = _adjust_chunk(chunks[job[1]], times, grid[job[0]], with_rates=False)
        return {k: o[k] for k in keys}

    tests = list(_mapped(test, [(r, c) for r in range(len(grid)) for c in range(len(chunks))]))
    best = (-np.inf, 0.0, None)
    for r, rho in enumerate(grid):
        parts = tests[r * len(chunks):(r + 1) * len(chunks)]
        o = {k: np.concatenate([q[k] for q in parts]) for k in keys}
        ok = o["dof"] > 0
        if not ok.any():
            return 0.0, 1.0
        t, k = o["chi2"][ok], o["dof"][ok]
        s2 = _median_factor(t, k)
        ll = -0.5 * np.sum(k * np.log(s2) + o["logdet"][ok]
                           + np.minimum(t / s2, chi2_quantile(0.99, k)))
        if ll > best[0]:
            best = (ll, float(rho), (t, k))
    t, k = best[2]
    return best[1], float(np.quantile(t / chi2_quantile(0.95, k), 0.95))
