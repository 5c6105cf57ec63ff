"""Fine matching: robust Kabsch (RANSAC) and point-to-point ICP, batched over patches.

Every function works on many groups (patch matches or motion hypotheses) at once with
segment sums and batched 3x3 SVDs: no Python loop runs over points or patches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..dimensions import CHI2_95
from .groups import group_outer_sums, group_sums

#: A direction counts as fixed by a surface only where its normals vary along it by at least
#: this much (mean of (n·u)² over the points): a flat neighbourhood verifies no in-plane
#: motion, whatever the rest of its patch says (the uncertainty stage's local determinability
#: and :func:`least_translation`).
LOCAL_MIN_SCATTER = 0.002
#: The distinctiveness test's residuals count at least this many voxels (the noise level).
AMBIGUITY_FLOOR = 0.1


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """(N,) rotation angles (degrees) of (N, 3, 3) rotation matrices."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.rad2deg(np.arccos(np.clip(c, -1.0, 1.0)))


def kabsch(p: np.ndarray, q: np.ndarray, group: np.ndarray, n: int,
           weight: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares rigid motions q ~ R p + t per group.

    Returns
    -------
    R, t, ok
        (n, 3, 3), (n, 3) and (n,) bool (False where fewer than 3 weighted points).
    """
    w = np.ones(len(p)) if weight is None else weight.astype(np.float64)
    W = np.bincount(group, w, minlength=n)
    ok = W >= 3
    Wd = np.where(ok, W, 1.0)
    mp = np.column_stack([np.bincount(group, w * p[:, k], minlength=n)
                          for k in range(3)]) / Wd[:, None]
    mq = np.column_stack([np.bincount(group, w * q[:, k], minlength=n)
                          for k in range(3)]) / Wd[:, None]
    pc, qc = p - mp[group], q - mq[group]
    H = np.empty((n, 3, 3))
    for a in range(3):
        for b in range(3):
            H[:, a, b] = np.bincount(group, w * pc[:, a] * qc[:, b], minlength=n)
    U, _, Vt = np.linalg.svd(H)
    # det(V Uᵀ) = det(V) det(U): the sign that makes R a rotation
    d = np.sign(det3(U) * det3(Vt))
    d[d == 0] = 1.0
    Vt[:, 2, :] *= d[:, None]                        # D Vᵀ, D = diag(1, 1, d)
    R = np.einsum("nji,nlj->nil", Vt, U)             # V D Uᵀ
    R[~ok] = np.eye(3)
    t = mq - np.einsum("nij,nj->ni", R, mp)
    t[~ok] = 0.0
    return R, t, ok


def det3(A: np.ndarray) -> np.ndarray:
    """(N,) determinants of (N, 3, 3) matrices (cofactor expansion)."""
    return (A[:, 0, 0] * (A[:, 1, 1] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 1])
            - A[:, 0, 1] * (A[:, 1, 0] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 0])
            + A[:, 0, 2] * (A[:, 1, 0] * A[:, 2, 1] - A[:, 1, 1] * A[:, 2, 0]))


def apply(R: np.ndarray, t: np.ndarray, group: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Transform points by their group's motion."""
    # the twelve numbers of each motion gathered as twelve contiguous rows (12, Q)
    M = np.concatenate([R.reshape(-1, 9), t], axis=1).T.copy()[:, group]
    out = np.empty_like(p)
    for i in range(3):
        out[:, i] = (M[3 * i] * p[:, 0] + M[3 * i + 1] * p[:, 1]
                     + M[3 * i + 2] * p[:, 2] + M[9 + i])
    return out


def ransac(p: np.ndarray, q: np.ndarray, group: np.ndarray, n: int, iterations: int,
           threshold: float, seed: int = 0, score_matches: int = 64,
           chunk: int = 4_000_000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RANSAC over 3-point samples, then Kabsch on the inliers of the best sample.

    Parameters
    ----------
    p, q
        (M, 3) point matches; ``group`` (M,) their patch match in [0, n).
    iterations
        Samples drawn per group.
    threshold
        Inlier residual |R p + t - q| (m).
    seed
        Random seed.
    score_matches
        Matches per group (a random subset) on which samples are scored.
    chunk
        Most (hypothesis, match) residuals evaluated at once (bounds memory).

    Returns
    -------
    R, t, inliers
        Motions and the number of inlier matches per group (0: no estimate).
    """
    rng = np.random.default_rng(seed)
    order = np.argsort(group, kind="stable")
    p, q, group = p[order], q[order], group[order]
    ptr = np.searchsorted(group, np.arange(n + 1))
    size = np.diff(ptr)
    R = np.tile(np.eye(3), (n, 1, 1))
    t = np.zeros((n, 3))
    live = np.flatnonzero(size >= 3)
    if len(live) == 0:
        return R, t, np.zeros(n, dtype=np.int64)
    hyp_group = np.repeat(live, iterations)
    k = len(hyp_group)
    pick = (rng.random((k, 3)) * size[hyp_group][:, None]).astype(np.int64)
    pick += ptr[hyp_group][:, None]
    Rh, th, _ = kabsch(p[pick.ravel()], q[pick.ravel()], np.repeat(np.arange(k), 3), k)
    # Score every hypothesis on (up to ``score_matches``) matches of its group, padded to a
    # dense (groups, matches) block so the residuals are batched matrix products.
    m = int(min(size.max(), score_matches))
    slot = np.arange(m)
    take = np.minimum(slot[None, :], size[live][:, None] - 1)
    sub = (rng.random((len(live), m)) * size[live][:, None]).astype(np.int64)
    idx = ptr[live][:, None] + np.where(size[live][:, None] > m, sub, take)
    valid = slot[None, :] < size[live][:, None]
    counts = np.zeros((len(live), iterations))
    Rh = Rh.reshape(len(live), iterations, 3, 3)
    th = th.reshape(len(live), iterations, 3)
    per = max(1, chunk // (m * iterations))
    for s in range(0, len(live), per):          # chunks of groups: bounded memory
        sl = slice(s, s + per)
        P = p[idx[sl]].transpose(0, 2, 1)[:, None]              # (g, 1, 3, m)
        X = np.matmul(Rh[sl], P) + th[sl][..., None]          # (g, it, 3, m)
        res = np.linalg.norm(X - q[idx[sl]].transpose(0, 2, 1)[:, None], axis=2)
        counts[sl] = ((res <= threshold) & valid[sl][:, None]).sum(axis=2)
    Rh = Rh.reshape(k, 3, 3)
    th = th.reshape(k, 3)
    best = np.argmax(counts, axis=1)
    best_of = np.full(n, -1)
    best_of[live] = best + np.arange(len(live)) * iterations
    has = best_of[group] >= 0
    res = np.full(len(p), np.inf)
    res[has] = np.linalg.norm(apply(Rh, th, best_of[group[has]], p[has]) - q[has], axis=1)
    w = res <= threshold
    R2, t2, ok = kabsch(p, q, group, n, w.astype(np.float64))
    R[ok], t[ok] = R2[ok], t2[ok]
    inl = np.where(ok, np.bincount(group, w, minlength=n), 0).astype(np.int64)
    return R, t, inl


def plane_step(x: np.ndarray, q: np.ndarray, nq: np.ndarray, group: np.ndarray, n: int,
                w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One linearised point-to-plane step per group: (dR, dt, ok) about group centroids."""
    W = np.bincount(group, w, minlength=n)
    ok = W >= 6
    c = np.column_stack([np.bincount(group, w * x[:, k], minlength=n) for k in range(3)])
    c /= np.where(ok, W, 1.0)[:, None]
    xc = x - c[group]
    # the rows (xc × n, n) as six contiguous columns, each once weighted
    a = np.empty((6, len(x)))
    a[0] = xc[:, 1] * nq[:, 2] - xc[:, 2] * nq[:, 1]
    a[1] = xc[:, 2] * nq[:, 0] - xc[:, 0] * nq[:, 2]
    a[2] = xc[:, 0] * nq[:, 1] - xc[:, 1] * nq[:, 0]
    a[3:] = nq.T
    wa = w * a
    r = np.einsum("ij,ij->i", x - q, nq)
    AtA = np.empty((n, 6, 6))
    for i in range(6):
        for j in range(i, 6):
            AtA[:, i, j] = AtA[:, j, i] = np.bincount(group, wa[i] * a[j], minlength=n)
    Atb = np.column_stack([np.bincount(group, -wa[i] * r, minlength=n) for i in range(6)])
    reg = 1e-9 * np.trace(AtA, axis1=1, axis2=2)[:, None, None] + 1e-12
    AtA = AtA + reg * np.eye(6)
    xi = np.linalg.solve(AtA, Atb[..., None])[..., 0]
    xi[~ok] = 0.0
    w_rot = xi[:, :3]
    theta = np.linalg.norm(w_rot, axis=1)
    k = w_rot / np.maximum(theta, 1e-15)[:, None]
    K = np.zeros((n, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    dR = (np.eye(3) + np.sin(theta)[:, None, None] * K
          + (1 - np.cos(theta))[:, None, None] * K @ K)
    # x -> dR (x - c) + c + dt
    dt = c + xi[:, 3:] - np.einsum("nij,nj->ni", dR, c)
    return dR, dt, ok


@dataclass
class Anchors:
    """Point matches that ICP keeps as point-to-point terms (lifted image matches).

    ``p``, ``q`` (A, 3) source and target points, ``group`` (A,) their hypothesis; an
    anchor counts with ``weight`` while its residual is within ``threshold`` (m).
    ``pose`` (A, 3, 3): the covariance its image pair's pose leaves in ``q`` (m²; None:
    none).
    """

    p: np.ndarray
    q: np.ndarray
    group: np.ndarray
    weight: float
    threshold: float
    pose: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.pose is None:
            self.pose = np.zeros((len(self.p), 3, 3))

    def agreement(self, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per hypothesis: anchors within the threshold under (R, t), and all anchors."""
        n = len(R)
        ok = self.residuals(R, t) <= self.threshold
        return (np.bincount(self.group, ok, minlength=n).astype(np.int64),
                np.bincount(self.group, minlength=n))

    def residuals(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        return np.linalg.norm(apply(R, t, self.group, self.p) - self.q, axis=1)

    def show_motion(self, held: np.ndarray, R: np.ndarray, t: np.ndarray, R0: np.ndarray,
                    t0: np.ndarray, centre: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """Per hypothesis: whether its anchored motion (R, t) moves its patch's ``centre``
        along the surface (across ``normal``) away from the motion (R0, t0) by more than
        the 95 % region (χ², 2 directions) of its ``held`` anchors: their images' pose
        covariance plus their residual variance over their number."""
        n = len(R)
        g = self.group[held]
        count = np.bincount(g, minlength=n)
        r = apply(R, t, g, self.p[held]) - self.q[held]
        c = np.maximum(count, 1)[:, None, None]
        var = np.bincount(g, np.sum(r * r, 1) / 3, minlength=n)[:, None, None] / c
        cov = group_sums(g, self.pose[held], n) / c + var / c * np.eye(3)
        u = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        P = np.eye(3) - np.einsum("ni,nj->nij", u, u)
        d = np.einsum("nij,nj->ni", P, apply(R, t, np.arange(n), centre)
                      - apply(R0, t0, np.arange(n), centre))
        lam, U = np.linalg.eigh(P @ cov @ P)
        big = lam > 1e-12 * np.maximum(lam[:, -1:], 1e-300)
        z = np.einsum("nik,ni->nk", U, d)
        stat = np.sum(np.where(big, z * z / np.where(big, lam, 1.0), 0.0), axis=1)
        return (count > 0) & (stat > CHI2_95[2])


_AXES = np.eye(3)


def icp(src: np.ndarray, group: np.ndarray, R: np.ndarray, t: np.ndarray, tree: cKDTree,
        tgt: np.ndarray, iterations: int, max_distance: float, inlier_distance: float,
        tgt_normals: np.ndarray | None = None, anchors: Anchors | None = None,
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """ICP of every group of source points against the target, all groups together.

    Point-to-point (the paper) by default; point-to-plane when ``tgt_normals`` are given.

    Parameters
    ----------
    src
        (Q, 3) source points; ``group`` (Q,) their motion hypothesis.
    R, t
        Initial motions (H, 3, 3), (H, 3).
    tree, tgt
        KD-tree of the target points and the points.
    iterations
        ICP iterations.
    max_distance
        Correspondence distance.
    inlier_distance
        Distance counted as an inlier in the returned score.
    tgt_normals
        (M, 3) unit normals of the target points, for point-to-plane ICP.
    anchors
        Point matches added to every iteration (they fix what the geometry leaves free,
        e.g. the in-plane motion of a flat patch).

    Returns
    -------
    R, t, inlier_fraction, rmse
        Refined motions, share of points within ``inlier_distance`` and the RMS distance
        of those inliers (to the target's tangent plane with normals), per hypothesis.
    """
    n = len(R)
    R, t = R.copy(), t.copy()
    for _ in range(iterations):
        x = apply(R, t, group, src)
        d, j = tree.query(x, k=1, distance_upper_bound=max_distance, workers=-1)
        w = np.isfinite(d)
        if not w.any():
            break
        jj = np.where(w, j, 0)
        w = w.astype(np.float64)
        if anchors is not None and len(anchors.p):
            wa = anchors.weight * (anchors.residuals(R, t) <= anchors.threshold)
        if tgt_normals is None:
            if anchors is not None and len(anchors.p):
                R2, t2, ok = kabsch(np.vstack([src, anchors.p]), np.vstack([tgt[jj], anchors.q]),
                                    np.r_[group, anchors.group], n, np.r_[w, wa])
            else:
                R2, t2, ok = kabsch(src, tgt[jj], group, n, w)
        else:
            xs, qs, ns, gs, ws = x, tgt[jj], tgt_normals[jj], group, w
            if anchors is not None and len(anchors.p):   # one plane term per axis
                xa = apply(R, t, anchors.group, anchors.p)
                m = len(xa)
                xs = np.vstack([xs, np.tile(xa, (3, 1))])
                qs = np.vstack([qs, np.tile(anchors.q, (3, 1))])
                ns = np.vstack([ns, np.repeat(_AXES, m, axis=0)])
                gs, ws = np.r_[gs, np.tile(anchors.group, 3)], np.r_[ws, np.tile(wa, 3)]
            dR, dt, ok = plane_step(xs, qs, ns, gs, n, ws)
            R2 = np.einsum("nij,njk->nik", dR, R)
            t2 = np.einsum("nij,nj->ni", dR, t) + dt
        R[ok], t[ok] = R2[ok], t2[ok]
    x = apply(R, t, group, src)
    d, j = tree.query(x, k=1, distance_upper_bound=inlier_distance, workers=-1)
    inl = np.isfinite(d)
    if tgt_normals is not None:      # the residual that point-to-plane ICP minimises
        jj = np.where(inl, j, 0)
        d = np.abs(np.einsum("ij,ij->i", x - tgt[jj], tgt_normals[jj]))
    cnt = np.maximum(np.bincount(group, minlength=n), 1)
    frac = np.bincount(group, inl, minlength=n) / cnt
    with np.errstate(invalid="ignore", divide="ignore"):
        rmse = np.sqrt(np.bincount(group, np.where(inl, d, 0.0) ** 2, minlength=n)
                       / np.bincount(group, inl, minlength=n))
    return R, t, frac, rmse


def least_translation(src: np.ndarray, group: np.ndarray, n: int, tree: cKDTree,
                      tgt: np.ndarray, tgt_normals: np.ndarray, iterations: int,
                      max_distance: float, min_scatter: float) -> np.ndarray:
    """(n, 3) translations of each group from no motion onto the target's tangent planes,
    moving only along the directions the surface fixes.

    Point-to-plane steps whose normal matrix Σ n nᵀ / m is inverted only over eigen-
    directions of at least ``min_scatter``: along a plane or a ridge axis the step is zero,
    not a drift along the sampling's noise (the least change the data ask for).
    """
    t = np.zeros((n, 3))
    for _ in range(iterations):
        x = src + t[group]
        d, j = tree.query(x, k=1, distance_upper_bound=max_distance, workers=-1)
        w = np.isfinite(d).astype(np.float64)
        jj = np.where(w > 0, j, 0)
        nq = tgt_normals[jj]
        r = np.einsum("ij,ij->i", x - tgt[jj], nq)
        W = np.maximum(np.bincount(group, w, minlength=n), 1.0)
        M = group_outer_sums(group, nq * w[:, None], n) / W[:, None, None]
        g = np.column_stack([np.bincount(group, -w * nq[:, a] * r, minlength=n)
                             for a in range(3)]) / W[:, None]
        lam, V = np.linalg.eigh(M)
        inv = np.where(lam >= min_scatter, 1.0 / np.maximum(lam, 1e-12), 0.0)
        t += np.einsum("nik,nk,njk,nj->ni", V, inv, V, g)
    return t


def ambiguity(src: np.ndarray, group: np.ndarray, normals: np.ndarray, R: np.ndarray,
              t: np.ndarray, tree: cKDTree, tgt: np.ndarray, tgt_normals: np.ndarray,
              shift: float, cap: float, floor: float = 0.0) -> np.ndarray:
    """How distinct each group's fit is: RMS point-to-plane distance after an in-plane
    shift over before.

    Each group's points, moved by its motion, are shifted by ``shift`` along the four
    in-plane directions of the group's mean surface; a flat or ridge-like surface fits about
    as well after the shift (ratio near 1), a rough one much worse. Distances are measured
    to the tangent plane of the nearest target point and capped at ``cap``; the residual
    before the shift counts as at least ``floor`` (the data's noise level), so that a
    fit that is nearly perfect (a noise-free plane) is not called distinct by a ratio of
    two tiny numbers.

    Returns
    -------
    np.ndarray
        (H,) smallest ratio over the four shifts (>= 0; large is distinct).
    """
    n = len(R)
    x = apply(R, t, group, src)
    nrm = np.column_stack([np.bincount(group, normals[:, k], minlength=n) for k in range(3)])
    nrm = np.einsum("nij,nj->ni", R, nrm)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
    helper = np.where(np.abs(nrm[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t1 = np.cross(nrm, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True) + 1e-12
    t2 = np.cross(nrm, t1)

    def rms(points):
        _, j = tree.query(points, k=1, workers=-1)
        d = np.minimum(np.abs(np.einsum("ij,ij->i", points - tgt[j], tgt_normals[j])), cap)
        return np.sqrt(np.bincount(group, d * d, minlength=n)
                       / np.maximum(np.bincount(group, minlength=n), 1))

    base = np.maximum(rms(x), max(floor, 1e-6))
    ratio = np.full(n, np.inf)
    for direction in (t1, -t1, t2, -t2):
        ratio = np.minimum(ratio, rms(x + shift * direction[group]) / base)
    return ratio


def normal_spread(labels: np.ndarray, normals: np.ndarray, n: int) -> np.ndarray:
    """Per patch, the smallest over the largest eigenvalue of its normals' scatter matrix.

    Near 0 for a plane (and small for a ridge): the directions a point-to-plane fit
    cannot constrain (Gelfand et al. 2003).
    """
    ok = labels >= 0
    lab, nr = labels[ok], normals[ok]
    N = np.empty((n, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            N[:, a, b] = N[:, b, a] = np.bincount(lab, nr[:, a] * nr[:, b], minlength=n)
    ev = np.linalg.eigvalsh(N)
    return ev[:, 0] / np.maximum(ev[:, 2], 1e-12)
