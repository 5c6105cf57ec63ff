"""How sure every answer is: the covariance of each vector and a normal distance everywhere.

A vector's covariance comes from the fit of its motion (a level's patch, a component, an
object: every voxel that holds one motion), the same way for all of them. Each voxel of
the motion, moved, meets the target's tangent plane with a residual r; a small change
(ω, τ) of the motion about the voxels' centroid changes r by (a × n)·ω + n·τ (a: the
voxel's offset from the centroid, n: the target normal). The information of the residuals
about the six parameters, H = Σ JᵀJ, scaled by the fit's residual variance and by the
correlation of neighbouring residuals (they are not independent measurements), gives the
parameters' covariance; at a point p with offset a_p it is G Σθ Gᵀ with G = [-[a_p]×, I].
Directions that the residuals do not fix (a plane's in-plane shift and turn, a ridge's
axis) carry :data:`FREE_VARIANCE`; so do the directions along which a shift by the reach
leaves a voxel's neighbourhood fitting as well (:meth:`MotionCovariance._local`), and the
directions along which the cost is flatter than its curvature says are widened to what it
excludes (:meth:`MotionCovariance._profile`). ``docs/uncertainty.md`` states the model and
what it assumes.

The M3C2-like normal distance where a vector does not fix its normal component is in
:mod:`.normal_distance`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ..dimensions import CHI2_6_95, CHI2_95, DETERMINED_LIMIT, FREE_VARIANCE, within_95
from ..parallel import at_once, by_rows
from .fine import LOCAL_MIN_SCATTER
from .groups import (expand_groups, group_outer_sums, group_sums, window_inflation,
                     window_sums)
from .sampling import local_reach

#: Relative size of an information eigenvalue below which its direction counts as free.
_FREE_RATIO = 1e-7
#: What the fit's covariance leaves out, learned on development data only (simulated seeds
#: small-3 and small-7, and a split of the lone-star scan's northern half; see
#: docs/uncertainty.md): a floor as a multiple of the fit's residual standard deviation (a
#: motion is not known better than its residuals scatter: systematic differences of the two
#: samplings, vegetation), and an error proportional to the displacement (a rigid motion
#: only approximates a deforming surface).
RESIDUAL_FLOOR, RELATIVE_ERROR = 1.5, 0.02
#: Candidate motions tested against each motion's own fit: no motion and the motions of
#: its neighbouring voxels, at most this many in all.
ALTERNATIVES = 4
#: Doublings of the shift that tests how far a motion slides along its loosest directions.
PROFILE_ROUNDS = 6


class Planes(NamedTuple):
    """The target voxels' tangent planes: their KD-tree, unit normals n and offsets n·q."""

    tree: cKDTree
    normals: np.ndarray
    offset: np.ndarray


def _cross_matrix(a: np.ndarray) -> np.ndarray:
    """(N, 3, 3) matrices [a]× with [a]× b = a × b."""
    z = np.zeros(len(a))
    return np.stack([np.stack([z, -a[:, 2], a[:, 1]], -1),
                     np.stack([a[:, 2], z, -a[:, 0]], -1),
                     np.stack([-a[:, 1], a[:, 0], z], -1)], 1)


class MotionCovariance:
    """The covariance of the six motion parameters of every distinct motion of a tile.

    Parameters
    ----------
    xyz
        (V, 3) source voxels (local frame); ``neighbours`` (V, k) their nearest voxels.
    motion
        (V,) id of each voxel's motion (-1: none); ``R``, ``t`` (V, 3, 3), (V, 3) the motion.
    tree, tgt, tgt_normals
        The target voxels' KD-tree, positions and unit normals.
    inlier_distance
        Beyond it a moved voxel meets no target surface and does not count.

    A motion with too few residuals to estimate its own variance (12 or fewer) takes the
    median variance of the tile's other motions: the scan's noise, as the fits see it.
    """

    def __init__(self, xyz: np.ndarray, neighbours: np.ndarray, motion: np.ndarray,
                 R: np.ndarray, t: np.ndarray, tree: cKDTree, tgt: np.ndarray,
                 tgt_normals: np.ndarray, inlier_distance: float,
                 anchors: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> None:
        vox = np.flatnonzero(motion >= 0)
        self.ids, g = np.unique(motion[vox], return_inverse=True)
        n = len(self.ids)
        self.group = np.full(len(xyz), -1, np.int64)
        self.group[vox] = g
        self.first = np.zeros(n, np.int64)
        self.first[g[::-1]] = vox[::-1]                # one voxel of each motion
        self._R, self._t = R, t
        y = np.einsum("nij,nj->ni", R[vox], xyz[vox]) + t[vox]
        cnt = np.maximum(np.bincount(g, minlength=n), 1)
        self.centre = np.column_stack([np.bincount(g, y[:, k], minlength=n) for k in range(3)]) \
            / cnt[:, None]
        a = y - self.centre[g]
        self.scale = np.maximum(np.sqrt(np.bincount(g, np.sum(a * a, 1), minlength=n) / cnt),
                                1e-3)        # rotations in metres at the motion's extent
        # one search serves the fit (within the inlier distance) and the alternatives' test
        # (within each voxel's reach, :func:`local_reach`)
        tau = local_reach(xyz, neighbours, inlier_distance)
        reach = float(tau[vox].max()) if len(vox) else inlier_distance
        d, j = tree.query(y, k=1, distance_upper_bound=reach, workers=-1)
        ok = d < inlier_distance
        jj = np.where(ok, j, 0)
        nq = tgt_normals[jj]
        r = np.where(ok, np.einsum("ij,ij->i", y - tgt[jj], nq), 0.0)
        rows = np.hstack([np.cross(a, nq) / self.scale[g][:, None], nq]) * ok[:, None]
        H = group_outer_sums(g, rows, n)
        m = np.bincount(g, ok, minlength=n)
        ss = np.bincount(g, r * r, minlength=n)
        with np.errstate(invalid="ignore", divide="ignore"):
            var = ss / (m - 6)
        fitted = (m > 12) & np.isfinite(var) & (var > 0)
        noise2 = float(np.median(var[fitted])) if fitted.any() else (0.1 * inlier_distance) ** 2
        var = np.where(fitted, var, noise2)
        self.residual_sd = np.sqrt(var)
        window = self._window(vox, neighbours)
        self.inflation = self._correlation(vox, r, ok, window, var)
        H = H / (var * self.inflation)[:, None, None]
        self._held = self._held_anchors(anchors, R, t) if anchors is not None else None
        if self._held is not None:
            H = H + self._anchor_information()
        self.theta = self._invert(H, np.ones(n))
        planes = Planes(tree, tgt_normals, np.einsum("ij,ij->i", tgt, tgt_normals))
        cost = _truncated_cost(y, tau[vox], planes, (d, j))
        cost0 = np.bincount(g, cost, minlength=n)
        self.loose = np.zeros((len(xyz), 3, 3))
        scaled = var * self.inflation

        def loosest() -> None:                   # theta, then loose from it
            self._profile(y, g, tau[vox], planes, cost0, scaled)
            self._local(y, vox, g, window, tau[vox], planes, cost, scaled)

        # the alternatives read neither: on a second thread beside them
        (self.alt_R, self.alt_t), _ = at_once(
            lambda: self._plausible(xyz, vox, g, neighbours, R, t, planes, tau, cost0,
                                    scaled), loosest)

    def _window(self, vox: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
        """Each motion voxel's neighbours that hold the same motion (V elsewhere and where
        there is none): the window of :meth:`_correlation` and :meth:`_local`."""
        V, group = len(self.group), np.r_[self.group, -1]

        def rows(vox):
            nb = neighbours[vox]
            nb = np.where((nb >= 0) & (nb < V), nb, V)
            return np.where(group[nb] == group[vox][:, None], nb, V)

        return by_rows(rows, vox)

    def _correlation(self, vox: np.ndarray, r: np.ndarray, ok: np.ndarray,
                     window: np.ndarray, var: np.ndarray) -> np.ndarray:
        """Per motion, 1 + the summed correlation of a residual with its neighbours'.

        The variance of a least-squares fit to residuals correlated over a window grows
        by about that factor over the fit to independent ones (effective number of
        points: N over the factor)."""
        n, V = len(self.ids), len(self.group)
        if window.shape[1] == 0 or len(vox) == 0:
            return np.ones(n)
        r_all, ok_all = np.zeros(V + 1), np.zeros(V + 1, bool)     # none at V
        r_all[vox], ok_all[vox] = r, ok

        def rows(r, ok, window):
            return window_sums(r, r_all[window], ok[:, None] & ok_all[window])

        return window_inflation(self.group[vox], *by_rows(rows, r, ok, window),
                                window.shape[1], var, n)

    def _held_anchors(self, anchors, R: np.ndarray, t: np.ndarray):
        """The anchors (lifted image matches ``p`` → ``q`` of the motions ``motion``, and
        the covariance ``pose`` their images' poses leave in ``q``) of this tile's motions:
        their motion, points, and per motion the square root of the weight of one anchor,
        (pooled residual variance · I + the mean pose covariance)^-1/2 (n, 3, 3)."""
        p, q, motion, pose = anchors
        n = len(self.ids)
        if n == 0 or len(p) == 0:
            return None
        pos = np.minimum(np.searchsorted(self.ids, motion), n - 1)
        hit = self.ids[pos] == motion
        if not hit.any():
            return None
        ga, p, q = pos[hit], p[hit], q[hit]
        r = np.einsum("nij,nj->ni", R[self.first[ga]], p) + t[self.first[ga]] - q
        var = max(float(np.mean(r * r)), 1e-8)
        count = np.maximum(np.bincount(ga, minlength=n), 1)
        shared = group_sums(ga, pose[hit], n)
        lam, U = np.linalg.eigh(var * np.eye(3) + shared / count[:, None, None])
        return ga, p, q, (U / np.sqrt(lam)[:, None, :]) @ U.transpose(0, 2, 1)

    def _anchor_information(self) -> np.ndarray:
        """(n, 6, 6) information of the held anchors about each motion: a point-to-point
        term per anchor, weighted by the anchors' residual variance and their images' pose
        uncertainty (:meth:`_held_anchors`) over their number."""
        ga, p, q, root = self._held
        f = self.first[ga]
        # the motions' R, t at their first voxel are those of every voxel of the motion
        a = np.einsum("nij,nj->ni", self._R[f], p) + self._t[f] - self.centre[ga]
        # the residual's derivative by the six parameters, whitened by the anchor's weight
        turn = np.cross(a[:, None, :], np.eye(3)[None]) / self.scale[ga][:, None, None]
        A = np.concatenate([turn, np.broadcast_to(np.eye(3), (len(a), 3, 3))], axis=2)
        rows = (root[ga] @ A).reshape(-1, 6)
        # the anchors of one motion share their images' pose errors: together they know the
        # motion about as well as one of them (their residual spread), not N times better
        count = np.maximum(np.bincount(ga, minlength=len(self.ids)), 1)
        return group_outer_sums(np.repeat(ga, 3), rows, len(self.ids)) / count[:, None, None]

    def _anchor_excess(self, owner: np.ndarray, R_alt: np.ndarray, t_alt: np.ndarray
                       ) -> np.ndarray:
        """Per (owner, alternative) pair: how much worse the alternative explains the owner
        motion's anchors, in units of their variance (0 where it has none)."""
        if self._held is None:
            return np.zeros(len(owner))
        ga, p, q, root = self._held
        start = np.r_[0, np.cumsum(np.bincount(ga, minlength=len(self.ids)))]
        rep, pos = expand_groups(start, owner)
        ai = np.argsort(ga, kind="stable")[pos]
        f = self.first[ga[ai]]
        y_alt = np.einsum("nij,nj->ni", R_alt[rep], p[ai]) + t_alt[rep]
        y_own = np.einsum("nij,nj->ni", self._R[f], p[ai]) + self._t[f]
        w = root[ga[ai]]
        d = np.sum(np.einsum("nij,nj->ni", w, y_alt - q[ai]) ** 2, axis=1) \
            - np.sum(np.einsum("nij,nj->ni", w, y_own - q[ai]) ** 2, axis=1)
        return np.bincount(rep, d, minlength=len(owner))

    def _profile(self, y: np.ndarray, g: np.ndarray, tau: np.ndarray, planes: Planes,
                 cost0: np.ndarray, var: np.ndarray) -> None:
        """Widen each motion's translation variance along its two loosest directions to
        what the data actually exclude (in place, ``theta``).

        The information matrix is a local curvature: noisy normals on smooth ground lend it
        a grip along the surface that the cost itself does not have. So each motion is
        shifted along those directions by twice its claimed 95 % half-width (at least its
        residual standard deviation), doubling while the shifted motion still fits within
        the 95 % profile-likelihood bound (truncated squared residuals over χ²₁ times the
        residual variance, image anchors included); the largest plausible shift δ becomes
        the standard deviation along that direction."""
        n = len(self.ids)
        if n == 0:
            return
        lam, U = np.linalg.eigh(self.theta[:, 3:, 3:])
        order = np.argsort(g, kind="stable")
        start = np.r_[0, np.cumsum(np.bincount(g, minlength=n))]
        for k in (1, 2):
            u = U[:, :, k]
            shift = np.maximum(2.0 * np.sqrt(CHI2_95[1] * lam[:, k]), self.residual_sd)
            live = np.flatnonzero(lam[:, k] < DETERMINED_LIMIT)
            widest = np.zeros(n)
            for _ in range(PROFILE_ROUNDS):
                if len(live) == 0:
                    break
                owner = np.r_[live, live]
                off = np.r_[shift[live], -shift[live]][:, None] * u[owner]
                rep, pos = expand_groups(start, owner)
                vx = order[pos]
                c = np.bincount(rep, _truncated_cost(y[vx] + off[rep], tau[vx], planes),
                                minlength=len(owner))
                f = self.first[owner]
                excess = (c - cost0[owner]) / var[owner] \
                    + self._anchor_excess(owner, self._R[f], self._t[f] + off)
                ok = (excess <= CHI2_95[1]).reshape(2, -1).any(0)
                live = live[ok]
                widest[live] = shift[live]
                shift[live] *= 2.0
            grow = np.maximum(widest * widest - lam[:, k], 0.0)
            self.theta[:, 3:, 3:] += grow[:, None, None] * np.einsum("ni,nj->nij", u, u)

    def _local(self, y: np.ndarray, vox: np.ndarray, g: np.ndarray,
               window: np.ndarray, tau: np.ndarray, planes: Planes,
               cost: np.ndarray, var: np.ndarray) -> None:
        """Mark the loose directions that a voxel's own neighbourhood does not verify
        (``loose``: per voxel, the projector onto them).

        A patch's rough parts fix its motion along the surface for all of it; a smooth
        part of it follows by the rigid assumption alone. Shifted by its reach along the
        motion's two loosest directions, a voxel and its neighbours of the same motion
        fitting within the 95 % profile bound (as in :meth:`_profile`) leave that
        direction free there. Motions held by image anchors are verified by the images."""
        V = len(self.group)
        if window.shape[1] == 0 or len(vox) == 0:
            return
        lam, U = np.linalg.eigh(self.theta[:, 3:, 3:])
        held = np.zeros(len(self.ids), bool)
        if self._held is not None:
            held[self._held[0]] = True
        for k in (1, 2):
            u = U[g, :, k]
            free = np.zeros(len(vox), bool)
            for sign in (1.0, -1.0):
                c = _truncated_cost(y + sign * tau[:, None] * u, tau, planes)
                d_all = np.zeros(V + 1)                  # none at V
                d_all[vox] = c - cost
                excess = (c - cost + np.sum(d_all[window], axis=1)) / var[g]
                free |= excess <= CHI2_95[1]
            free &= (lam[g, k] < DETERMINED_LIMIT) & ~held[g]
            self.loose[vox[free]] += np.einsum("ni,nj->nij", u[free], u[free])

    def _plausible(self, xyz, vox, g, neighbours, R, t, planes: Planes, tau: np.ndarray,
                   cost0: np.ndarray, var: np.ndarray):
        """Per motion, the other motions that fit its voxels about as well (see
        :data:`ALTERNATIVES`): (n, K, 3, 3) rotations and (n, K, 3) translations, NaN where
        none. An alternative is plausible where its truncated squared residuals exceed the
        motion's own by less than the 95 % likelihood-ratio bound, χ²₆ times the residual
        variance (correlation included): the data do not tell the two motions apart."""
        n, V = len(self.ids), len(xyz)
        first = self.first
        cand_R = np.concatenate([np.eye(3)[None], R[first]])   # 0: no motion
        cand_t = np.concatenate([np.zeros((1, 3)), t[first]])
        # candidates: no motion, and the motions that neighbouring voxels hold
        nb = neighbours[vox] if neighbours.shape[1] else np.zeros((len(vox), 0), np.int64)
        nb_g = self.group[np.clip(nb, 0, V - 1)]
        pair = (nb >= 0) & (nb < V) & (nb_g >= 0) & (nb_g != g[:, None])
        keys, counts = np.unique(np.repeat(g, pair.sum(1)) * (n + 1) + 1 + nb_g[pair],
                                 return_counts=True)
        owner, other = keys // (n + 1), keys % (n + 1)
        order = np.lexsort((-counts, owner))
        owner, other = owner[order], other[order]
        rank = np.arange(len(owner)) - np.searchsorted(owner, owner)
        keep = rank < ALTERNATIVES - 1
        owner = np.concatenate([np.arange(n), owner[keep]])
        other = np.concatenate([np.zeros(n, np.int64), other[keep]])
        slot = np.concatenate([np.zeros(n, np.int64), rank[keep] + 1])
        # each candidate applied to every voxel of its owner
        start = np.r_[0, np.cumsum(np.bincount(g, minlength=n))]
        rep, pos = expand_groups(start, owner)
        vx = vox[np.argsort(g, kind="stable")[pos]]
        y = xyz[vx]                               # candidate 0, no motion, leaves them
        moved = np.flatnonzero(other[rep] > 0)
        y[moved] = np.einsum("nij,nj->ni", cand_R[other[rep[moved]]], y[moved]) \
            + cand_t[other[rep[moved]]]
        cost = np.bincount(rep, _truncated_cost(y, tau[vx], planes),
                           minlength=len(owner))
        excess = (cost - cost0[owner]) / var[owner] \
            + self._anchor_excess(owner, cand_R[other], cand_t[other])
        good = excess <= CHI2_6_95
        alt_R = np.full((n, ALTERNATIVES, 3, 3), np.nan)
        alt_t = np.full((n, ALTERNATIVES, 3), np.nan)
        alt_R[owner[good], slot[good]] = cand_R[other[good]]
        alt_t[owner[good], slot[good]] = cand_t[other[good]]
        return alt_R, alt_t

    @staticmethod
    def _invert(H: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """``scale`` H⁻¹, with :data:`FREE_VARIANCE` along the directions H leaves free."""
        lam, V = np.linalg.eigh(H)
        top = np.maximum(lam[:, -1:], 1e-300)
        with np.errstate(divide="ignore"):
            v = np.where(lam > _FREE_RATIO * top, scale[:, None] / lam, FREE_VARIANCE)
        v = np.minimum(v, FREE_VARIANCE)
        return np.einsum("nik,nk,njk->nij", V, v, V)

    def free_at(self, voxel: np.ndarray) -> np.ndarray:
        """(P, 3, 3) :data:`FREE_VARIANCE` along the directions that the neighbourhood of
        each point's voxel leaves free (:meth:`_local`), to add to :meth:`at`."""
        return FREE_VARIANCE * self.loose[voxel]

    def at(self, voxel: np.ndarray, points: np.ndarray, R: np.ndarray,
           t: np.ndarray) -> np.ndarray:
        """(P, 3, 3) covariance of the displacement of ``points`` of the given voxels.

        ``R``, ``t``: the motion of each point's voxel; NaN where a voxel has no motion.
        """
        g = self.group[voxel]
        out = np.full((len(points), 3, 3), np.nan)
        sel = np.flatnonzero(g >= 0)
        gs = g[sel]
        a = np.einsum("nij,nj->ni", R[sel], points[sel]) + t[sel] - self.centre[gs]
        G = np.concatenate([-_cross_matrix(a) / self.scale[gs][:, None, None],
                            np.broadcast_to(np.eye(3), (len(sel), 3, 3))], axis=2)
        out[sel] = G @ self.theta[gs] @ G.transpose(0, 2, 1)
        # a plausible alternative motion makes a mixture (:func:`_mixture`)
        p, moved = points[sel], a + self.centre[gs]
        for k in range(ALTERNATIVES):
            Rk, tk = self.alt_R[gs, k], self.alt_t[gs, k]
            on = np.isfinite(tk).all(axis=1)
            if on.any():
                out[sel[on]] += _mixture(Rk[on], tk[on], p[on], moved[on])
        return out


def disagreement(points: np.ndarray, moved: np.ndarray, voxel: np.ndarray,
                 motions: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> np.ndarray:
    """(P, 3, 3) mixture term of the other answers the levels give for the same points.

    ``motions``: per level, its (V, 3, 3) rotations, (V, 3) translations and (V,) validity
    per voxel. Where a level holds a valid motion of a point's ``voxel`` that moves it
    elsewhere than ``moved``, the engine has two answers for it and the data chose one by
    priority, not by a test: half the outer product of their offset is added, as for a
    plausible alternative."""
    out = np.zeros((len(points), 3, 3))
    for R, t, valid in motions:
        sel = np.flatnonzero(valid[voxel] & np.isfinite(moved).all(axis=1))
        v = voxel[sel]
        out[sel] += _mixture(R[v], t[v], points[sel], moved[sel])
    return out


def _mixture(R: np.ndarray, t: np.ndarray, points: np.ndarray, moved: np.ndarray
             ) -> np.ndarray:
    """(P, 3, 3) half the outer product of the offset between where the other motion
    (``R``, ``t``) and the estimate (``moved``) take ``points``: the second moment about
    the estimate of a mixture that gives the other motion half the weight."""
    off = np.einsum("nij,nj->ni", R, points) + t - moved
    return 0.5 * np.einsum("ni,nj->nij", off, off)


def _truncated_cost(y: np.ndarray, tau: np.ndarray, planes: Planes,
                    nearest: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Squared distance of each moved voxel ``y`` to the nearest target voxel's tangent
    plane, truncated at ``tau²`` (also where no target voxel lies within ``tau``).
    ``nearest``: the distances and indices of a search bounded by ``tau.max()``, if made."""
    d, j = nearest if nearest is not None else \
        planes.tree.query(y, k=1, distance_upper_bound=float(tau.max()), workers=-1)
    hit = d <= tau
    jj = np.where(hit, j, 0)
    r = np.einsum("ij,ij->i", y, planes.normals[jj]) - planes.offset[jj]
    return np.where(hit, np.minimum(r * r, tau * tau), tau * tau)


def local_scatter(normals: np.ndarray, neighbours: np.ndarray,
                  voxels: np.ndarray) -> np.ndarray:
    """(P, 3, 3) mean n nᵀ of the normals of each voxel in ``voxels`` and its neighbours."""
    ids = np.column_stack([voxels, neighbours[voxels]]) if neighbours.shape[1] else voxels[:, None]
    ids = np.where(ids < len(normals), ids, voxels[:, None])
    nb = normals[ids]
    return np.matmul(nb.transpose(0, 2, 1), nb) / ids.shape[1]


def calibrated(cov: np.ndarray, scatter: np.ndarray, residual_sd: np.ndarray,
               displacement: np.ndarray) -> np.ndarray:
    """The fit's (P, 3, 3) covariances with what it leaves out added (see
    :data:`RESIDUAL_FLOOR`), and :data:`FREE_VARIANCE` along the directions that the
    neighbourhood's ``scatter`` (:func:`local_scatter`) leaves free."""
    out = np.full_like(cov, np.nan)
    ok = np.isfinite(cov).all(axis=(1, 2)) & np.isfinite(displacement).all(axis=1)
    lam, V = np.linalg.eigh(cov[ok])
    q = np.einsum("nia,nia->na", V, scatter[ok] @ V)
    extra = (RESIDUAL_FLOOR * residual_sd[ok]) ** 2 \
        + (RELATIVE_ERROR * np.linalg.norm(displacement[ok], axis=1)) ** 2
    lam = np.where((lam < FREE_VARIANCE) & (q >= LOCAL_MIN_SCATTER),
                   lam + extra[:, None], FREE_VARIANCE)
    out[ok] = (V * np.minimum(lam, FREE_VARIANCE)[:, None, :]) @ V.transpose(0, 2, 1)
    return out


def round_trip(points: np.ndarray, displacement: np.ndarray, cov: np.ndarray,
               back_points: np.ndarray, back_displacement: np.ndarray, back_cov: np.ndarray,
               reach: float) -> np.ndarray:
    """The backward check: (N,) uint8, 1 where a vector's round trip closes within its 95 %
    region.

    Each point moved by its vector meets the nearest point of the backward estimate (target
    to source, within ``reach``); the round trip misses by the sum of both vectors, tested
    against the sum of both covariances (eᵀΣ⁺e ≤ χ²_r). 0 where it misses, where there is
    no vector, or no backward vector within reach.
    """
    out = np.zeros(len(points), np.uint8)
    has = np.isfinite(displacement).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
    back = np.isfinite(back_displacement).all(axis=1) & np.isfinite(back_cov).all(axis=(1, 2))
    if not has.any() or not back.any():
        return out
    idx = np.flatnonzero(back)
    origin = back_points[idx].min(axis=0)
    d, j = cKDTree(back_points[idx] - origin).query(
        points[has] + displacement[has] - origin, k=1, distance_upper_bound=reach, workers=-1)
    met = np.isfinite(d)
    jj = idx[np.where(met, j, 0)]
    miss = displacement[has] + back_displacement[jj]
    ok = met & within_95(miss, cov[has] + back_cov[jj])
    out[np.flatnonzero(has)[ok]] = 1
    return out
