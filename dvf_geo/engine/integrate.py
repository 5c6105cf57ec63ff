"""Integration of the partition levels: level 1 where valid, else level 2, else level 3,
and the coarsest valid level where its motion explains the finer patch as well as the finer
patch's own motion (:func:`prefer_coarser`); then every voxel near a boundary of motions
takes the neighbouring motion that fits it best;
at the end, a voxel that nothing explains takes its patch's least translation where its own
window fits it (:func:`local_least`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..dimensions import CHI2_6_95
from .fine import apply
from .groups import argmin_by, rank_in_group, window_inflation, window_sums
from .sampling import local_reach

#: Rounds of :func:`select_locally`: each reaches one neighbourhood further (a round after
#: the first tests only the motions that changed in the round before, at their neighbours).
LOCAL_SELECTION_ROUNDS = 4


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


def _plane_residuals(x: np.ndarray, tree, tgt: np.ndarray, tgt_normals: np.ndarray,
                     inlier_distance: float) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance of each moved point to the tangent plane of its nearest target
    point, and whether that point lies within ``inlier_distance`` (else the distance is 0)."""
    d, j = tree.query(x, k=1, distance_upper_bound=inlier_distance, workers=-1)
    ok = np.isfinite(d)
    jj = np.where(ok, j, 0)
    return np.where(ok, np.einsum("ij,ij->i", x - tgt[jj], tgt_normals[jj]), 0.0), ok


def prefer_coarser(chosen: np.ndarray, per_level: list[dict], levels: tuple[int, ...],
                   xyz: np.ndarray, neighbours: np.ndarray, tree, tgt: np.ndarray,
                   tgt_normals: np.ndarray, inlier_distance: float) -> np.ndarray:
    """The chosen level of every voxel, moved to the coarsest valid level whose motion
    explains the voxel's finer patch as well as that patch's own motion does.

    A finer patch's motion is fitted to fewer points, so it is noisier, and it always fits
    them at least as well as a coarser patch's motion. The coarser one (coarsest first) is
    taken where the data do not ask for the finer: where it raises the finer patch's
    truncated sum of squared point-to-plane residuals (misfits beyond ``inlier_distance``
    count as that distance) by no more than fitting six parameters lowers it by chance
    95 % of the time: χ²₆(0.95) times the finer fit's residual variance, widened by the
    correlation of neighbouring residuals (:func:`.groups.window_inflation`). Finer
    motions anchored by image matches keep them (the residuals do not see what the
    images fix). ``per_level``: the levels' results (``valid``, ``patch``, ``R``, ``t``,
    ``anchored`` per voxel) in the order of ``levels``, finest first, their patches nested.
    """
    out = chosen.copy()
    tau2 = inlier_distance ** 2
    row = np.full(len(xyz) + 1, -1)
    for a, lev in enumerate(levels):
        fine = per_level[a]
        left = (chosen == lev) & ~fine["anchored"]
        if not left.any() or not any(c["valid"].any() for c in per_level[a + 1:]):
            continue
        own = np.flatnonzero(left)                 # each voxel moved by its own motion
        r_own, ok_own = np.zeros(len(xyz)), np.zeros(len(xyz), bool)
        r_own[own], ok_own[own] = _plane_residuals(
            np.einsum("nij,nj->ni", fine["R"][own], xyz[own]) + fine["t"][own], tree, tgt,
            tgt_normals, inlier_distance)
        for b in range(len(levels) - 1, a, -1):          # the coarsest first
            coarse = per_level[b]
            v = np.flatnonzero(left & coarse["valid"])
            if len(v) == 0:
                continue
            key = fine["patch"][v] * (int(coarse["patch"].max()) + 2) + coarse["patch"][v]
            _, first, g = np.unique(key, return_index=True, return_inverse=True)
            g, n = g.ravel(), len(first)
            r_c, ok_c = _plane_residuals(apply(coarse["R"][v[first]], coarse["t"][v[first]], g,
                                               xyz[v]), tree, tgt, tgt_normals, inlier_distance)
            r_f, ok_f = r_own[v], ok_own[v]
            excess = np.bincount(g, np.where(ok_c, r_c * r_c, tau2)
                                 - np.where(ok_f, r_f * r_f, tau2), minlength=n)
            # the finer fit's residual variance (none left to it at six inliers or fewer:
            # then nothing asks for it)
            m = np.bincount(g, ok_f, minlength=n)
            var = np.full(n, np.inf)
            var[m > 6] = np.bincount(g, r_f * r_f, minlength=n)[m > 6] / (m[m > 6] - 6)
            row[v] = np.arange(len(v))
            near = neighbours[v]
            nb = row[np.where((near >= 0) & (near < len(xyz)), near, len(xyz))]
            row[v] = -1
            at = np.maximum(nb, 0)
            inflation = window_inflation(
                g, *window_sums(r_f, r_f[at], (nb >= 0) & ok_f[:, None] & ok_f[at]
                                & (g[at] == g[:, None])), nb.shape[1], var, n)
            with np.errstate(invalid="ignore"):
                same = excess <= CHI2_6_95 * var * inflation
            take = v[same[g]]
            out[take] = levels[b]
            left[take] = False
    return out


def local_motion_selection(xyz: np.ndarray, neighbours: np.ndarray, R: np.ndarray,
                           t: np.ndarray, motion_key: np.ndarray, valid: np.ndarray, tree,
                           tgt: np.ndarray, tgt_normals: np.ndarray, inlier_distance: float,
                           n_candidates: int = 10, window: int = 8,
                           max_ratio: float = 2.0, active: np.ndarray | None = None,
                           reference: float | None = None) -> tuple[np.ndarray, float]:
    """Let every voxel take the best-fitting motion among those of its neighbours.

    Patches that straddle two motions (a block's edge on the ground, the rim of a slide)
    are either invalid or right for only part of their voxels. Each voxel near such a
    boundary (its own motion invalid, or several distinct motions among its neighbours)
    tries the valid motions of its ``n_candidates`` nearest voxels on a window of its
    ``window`` nearest voxels, scored by the mean distance to the target's tangent planes.
    A candidate is accepted if that residual is at most ``max_ratio`` times the median
    residual of the voxels that keep their own motion.

    Parameters
    ----------
    xyz
        (V, 3) source voxels; ``neighbours`` (V, k) their nearest voxels.
    R, t, motion_key, valid
        Per voxel: its motion, an id of that motion (level and patch) and its validity.
    tree, tgt, tgt_normals
        The target voxels, their KD-tree and unit normals.
    inlier_distance
        Nearest-target distance beyond which a window point counts as a misfit.
    active
        (V,) bool: the voxels whose motion changed in the round before (default: all, a
        first round). A repeated round needs only their neighbours, and only their motions
        as candidates: every other candidate already lost to the voxel's own motion.
    reference
        The reference residual (default: measured on this round's voxels).

    Returns
    -------
    adopt
        (V,) index of the voxel whose motion each voxel takes (-1: none).
    reference
        The reference residual used.
    """

    n = len(xyz)
    k = min(n_candidates, neighbours.shape[1])
    w = min(window, neighbours.shape[1])
    adopt = np.where(valid, np.arange(n), -1)
    if n == 0 or k == 0:
        return adopt, reference or 0.0
    cand = np.column_stack([np.arange(n), neighbours[:, :k]])           # (V, k+1)
    ok = valid[cand]
    key = np.where(ok, motion_key[cand], -1)
    distinct = (np.where(ok, key, key.max() + 1).min(axis=1)
                != np.where(ok, key, -1).max(axis=1))
    need = ok.any(axis=1) & (~valid | distinct)
    if active is not None:
        need &= active[cand[:, 1:]].any(axis=1)
    need = np.flatnonzero(need)
    if len(need) == 0:
        return adopt, reference or 0.0
    # unique (voxel, motion) pairs to test
    vi = np.repeat(need, k + 1)
    cj = cand[need].ravel()
    kk = key[need].ravel()
    use = kk >= 0
    if active is not None:
        use &= (cj == vi) | active[cj]
    vi, cj, kk = vi[use], cj[use], kk[use]
    order = np.lexsort((kk, vi))
    vi, cj, kk = vi[order], cj[order], kk[order]
    first = np.r_[True, (vi[1:] != vi[:-1]) | (kk[1:] != kk[:-1])]
    vi, cj, kk = vi[first], cj[first], kk[first]
    score = window_residual(xyz, neighbours, vi, R[cj], t[cj], tree, tgt, tgt_normals,
                            inlier_distance, w, motion=kk)
    # the reference residual: voxels that test only their own motion
    own = cj == vi
    ref = reference if reference is not None else \
        float(np.median(score[own])) if own.any() else float(np.median(score))
    top = argmin_by(vi, score, n)
    top = top[top >= 0]
    good = score[top] <= max_ratio * max(ref, 1e-6)
    adopt[vi[top]] = np.where(good, cj[top], np.where(valid[vi[top]], vi[top], -1))
    return adopt, ref


def motion_key(level: np.ndarray, patch: np.ndarray) -> np.ndarray:
    """One id per distinct motion of the voxels: their level and patch."""
    return level.astype(np.int64) * (int(patch.max()) + 2) + patch + 1


def select_locally(xyz: np.ndarray, neighbours: np.ndarray, chosen: np.ndarray, vox: dict,
                   tree, tgt: np.ndarray, tgt_normals: np.ndarray, inlier_distance: float,
                   max_ratio: float, rounds: int, voxel: float) -> tuple[np.ndarray, dict, int]:
    """Repeat :func:`local_motion_selection` until no motion changes, at most ``rounds`` times.

    Each round reaches one neighbourhood further. ``chosen``: (V,) level of every voxel's
    motion (0: none); ``vox``: its per-voxel fields (``R``, ``t``, ``patch``, ...). Returns
    both as updated, and how many voxels took another voxel's motion.
    """
    n = len(xyz)
    changed, active, ref = 0, None, None
    for _ in range(rounds):
        adopt, ref = local_motion_selection(
            xyz, neighbours, vox["R"], vox["t"], motion_key(chosen, vox["patch"]), chosen > 0,
            tree, tgt, tgt_normals, inlier_distance, max_ratio=max_ratio, active=active,
            reference=ref)
        take = np.maximum(adopt, 0)
        moved = (adopt >= 0) & (adopt != np.arange(n))
        changed += int(moved.sum())
        # the next round tests only the motions that changed (by more than a tenth of a
        # voxel at the voxel), at their neighbours
        x, Rv, tv = xyz[moved], vox["R"], vox["t"]
        step = np.einsum("nij,nj->ni", Rv[take[moved]] - Rv[moved], x) \
            + tv[take[moved]] - tv[moved]
        moved[np.flatnonzero(moved)[np.linalg.norm(step, axis=1) <= 0.1 * voxel]] = False
        active = moved
        chosen = np.where(adopt >= 0, chosen[take], 0).astype(np.uint8)
        vox = {f: a[take] for f, a in vox.items()}
        if not moved.any():
            break
    return chosen, vox, changed


def window_residual(xyz: np.ndarray, neighbours: np.ndarray, centre: np.ndarray,
                    R: np.ndarray, t: np.ndarray, tree, tgt: np.ndarray,
                    tgt_normals: np.ndarray, inlier_distance: float,
                    window: int = 8, trim: int = 0,
                    motion: np.ndarray | None = None) -> np.ndarray:
    """Mean distance to the target's tangent planes of a voxel and its nearest voxels.

    Each ``centre`` voxel's window (itself and its ``window`` nearest voxels) is moved by
    the motion (``R``, ``t``) of that row; a point farther than ``inlier_distance`` from
    every target voxel counts as that distance. ``trim``: the window's that many worst
    points are left out of the mean. ``motion``: an id of each row's motion (rows with one
    id have one motion); each voxel is then moved and searched once per motion, however
    many windows of that motion hold it (neighbouring voxels testing the same motions).

    Returns
    -------
    np.ndarray
        (len(centre),) mean residual (m).
    """
    w = min(window, neighbours.shape[1])
    win = np.column_stack([centre, neighbours[centre, :w]])               # (P, w+1)
    if motion is None:
        rows, pts, back = np.repeat(np.arange(len(centre)), w + 1), win.ravel(), None
    else:                            # one (motion, voxel) pair once
        ids = (motion.astype(np.int64)[:, None] * len(xyz) + win).ravel()
        order = np.argsort(ids)
        s = ids[order]
        first = np.r_[True, s[1:] != s[:-1]]
        back = np.empty(len(ids), np.int64)
        back[order] = np.cumsum(first) - 1
        rows, pts = order[first] // (w + 1), win.ravel()[order[first]]
    moved = np.einsum("nij,nj->ni", R[rows], xyz[pts]) + t[rows]
    # a bounded search is faster; what lies beyond the bound counts as the bound anyway
    bound = float(np.max(inlier_distance, initial=0.0))
    d, j = tree.query(moved, k=1, distance_upper_bound=bound * (1 + 1e-9), workers=-1)
    j = np.where(np.isfinite(d), j, 0)
    res = np.abs(np.einsum("ij,ij->i", moved - tgt[j], tgt_normals[j]))
    if back is not None:
        d, res = d[back], res[back]
    reach = np.repeat(np.broadcast_to(np.asarray(inlier_distance, np.float64),
                                      (len(centre),)), w + 1)
    res = np.where(d <= reach, res, reach).reshape(len(centre), w + 1)
    if trim > 0:
        res = np.sort(res, axis=1)[:, :max(w + 1 - trim, 1)]
    return res.mean(axis=1)


def reference_residual(xyz: np.ndarray, neighbours: np.ndarray, voxels: np.ndarray,
                       R: np.ndarray, t: np.ndarray, tree, tgt: np.ndarray,
                       tgt_normals: np.ndarray, inlier_distance: float,
                       rng: np.random.Generator, sample: int = 20_000) -> float:
    """Median window residual (:func:`window_residual`) of about ``sample`` of ``voxels``
    under their own motions (``R``, ``t`` indexed by voxel): the fit tests' scale (0 when
    there are no voxels)."""
    own = voxels[rng.random(len(voxels)) < sample / max(len(voxels), 1)]
    if len(own) == 0:
        own = voxels[:1]
    if len(own) == 0:
        return 0.0
    return float(np.median(window_residual(xyz, neighbours, own, R[own], t[own], tree, tgt,
                                           tgt_normals, inlier_distance)))


def fill_motions(xyz: np.ndarray, neighbours: np.ndarray, R: np.ndarray, t: np.ndarray,
                 motion_key: np.ndarray, valid: np.ndarray, free: np.ndarray, tree,
                 tgt: np.ndarray, tgt_normals: np.ndarray, inlier_distance: float,
                 radius: float, max_ratio: float, rng: np.random.Generator,
                 k: int = 48, per_voxel: int = 12) -> np.ndarray:
    """Let voxels without an estimate take the best-fitting motion estimated nearby.

    Local motion selection reaches only a voxel's nearest voxels; the rest of a boulder
    whose patches the levels fitted can lie farther away. Each ``free`` voxel tries the
    distinct motions (by ``motion_key``) of the nearest ``per_voxel`` of its ``k``
    nearest valid voxels within ``radius`` on its window (:func:`window_residual`), and
    takes the best if that residual is at most ``max_ratio`` times the median residual
    of (a sample of) the valid voxels under their own motions.

    Returns
    -------
    np.ndarray
        (V,) index of the voxel whose motion each voxel takes (itself where none).
    """

    n = len(xyz)
    take = np.arange(n)
    ev, fv = np.flatnonzero(valid), np.flatnonzero(free)
    if len(ev) == 0 or len(fv) == 0 or neighbours.shape[1] == 0:
        return take
    args = (xyz, neighbours)
    tgt_args = (tree, tgt, tgt_normals, inlier_distance)
    limit = max_ratio * reference_residual(*args, ev, R, t, *tgt_args, rng)
    kk = min(k, len(ev))
    d, j = cKDTree(xyz[ev]).query(xyz[fv], k=kk, distance_upper_bound=radius, workers=-1)
    d, j = d.reshape(len(fv), kk), j.reshape(len(fv), kk)
    ok = np.isfinite(d.ravel())
    vi = np.repeat(fv, kk)[ok]
    cj = ev[j.ravel()[ok]]
    near = d.ravel()[ok]
    if len(vi) == 0:                 # no estimated voxel within the radius of any free one
        return take
    # each distinct motion once per voxel, from its nearest voxel with that motion
    order = np.lexsort((near, motion_key[cj], vi))
    vi, cj, near = vi[order], cj[order], near[order]
    key = motion_key[cj]
    first = np.r_[True, (vi[1:] != vi[:-1]) | (key[1:] != key[:-1])]
    vi, cj, near = vi[first], cj[first], near[first]
    keep = rank_in_group(vi, near) < per_voxel
    vi, cj = vi[keep], cj[keep]
    score = window_residual(*args, vi, R[cj], t[cj], *tgt_args)
    top = argmin_by(vi, score, n)
    top = top[top >= 0]
    good = top[score[top] <= limit]
    take[vi[good]] = cj[good]
    return take


def local_least(xyz: np.ndarray, neighbours: np.ndarray, chosen: np.ndarray, R: np.ndarray,
                t: np.ndarray, candidates: list[dict], tree, tgt: np.ndarray,
                tgt_normals: np.ndarray, inlier_distance: float, max_ratio: float,
                rng: np.random.Generator) -> np.ndarray:
    """(V,) which of ``candidates`` each voxel without a motion takes (-1: none).

    ``candidates``: per level (in priority order) the least translation of every voxel's
    patch (``R``, ``t``, ``ok``, see :func:`.levels.estimate_level`; None: none). A patch's
    least translation is tested on the patch as a whole; where that fails (a part of the
    patch shadowed in the target, a part that moved, sparse far-range ground whose target
    voxels lie beyond the inlier distance), a voxel still takes it if its window fits it
    within ``max_ratio`` times the window residual of the voxels that have a motion
    (``chosen`` > 0, under ``R``, ``t``), the test of local motion selection. Where the
    voxels lie sparser than the tile's typical spacing, the inlier distance and the limit
    widen by the same ratio (:func:`.sampling.local_reach`): the scan's own scale there.
    """
    take = np.full(len(xyz), -1, np.int64)
    est = np.flatnonzero(chosen > 0)
    left = np.flatnonzero(chosen == 0)
    if len(est) == 0 or len(left) == 0 or neighbours.shape[1] == 0:
        return take
    limit = max_ratio * reference_residual(xyz, neighbours, est, R, t, tree, tgt, tgt_normals,
                                           inlier_distance, rng)
    reach = local_reach(xyz, neighbours, inlier_distance)
    for k, c in enumerate(candidates):
        if c is None:
            continue
        test = left[c["ok"][left]]
        if len(test) == 0:
            continue
        fits = window_residual(xyz, neighbours, test, c["R"][test], c["t"][test], tree, tgt,
                               tgt_normals, reach[test]) <= limit * reach[test] / inlier_distance
        take[test[fits]] = k
        left = left[take[left] < 0]
    return take
