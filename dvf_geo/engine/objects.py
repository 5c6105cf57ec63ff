"""Small rigid objects (boulders): many-start registration of unexplained components.

A boulder that rolls turns by tens of degrees, and at a scan resolution of decimetres it
holds a few hundred points: point descriptors on it are too few and too alike for RANSAC
to find its turn, and ICP from a wrong start slides over its rounded surface. A source
component (see :mod:`dvf_geo.engine.residual`) is therefore registered onto each nearby target
component of similar size from a grid of start rotations (``rotation_grid``), each start
refined by point-to-point ICP at full resolution. Points match by position only: a turned
boulder is lit differently, and the grey of its true matches agrees less than that of a
wrong motion that turns it less. A start scores by how closely its points meet the target's
tangent planes, against the target components and the target points around them (a
boulder's foot meets the ground there); the best few of each component are refined further
with tighter correspondences, ending with point-to-plane steps (point-to-point ICP between
two samplings of a surface stays off by a fraction of the point spacing), and the best one
kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .coarse3d import centroids
from .fine import kabsch, plane_step
from .groups import argmin_by, expand_groups, pair_of_matches, rank_in_group
from .partition import local_planes


@dataclass
class ObjectMotions:
    """Per source component: the best motion found, its score and whether one was found."""

    R: np.ndarray       # (n, 3, 3)
    t: np.ndarray       # (n, 3)
    score: np.ndarray   # (n,) mean Gaussian closeness of its points to the target, in [0, 2]
    inliers: np.ndarray  # (n,) share of its points within 1.5 resolutions of the target
    rmse: np.ndarray    # (n,) RMS distance of those points (m)
    found: np.ndarray   # (n,) bool


def rotation_grid(step_deg: float, max_deg: float) -> np.ndarray:
    """Rotations whose rotation vectors lie on a cubic grid of ``step_deg`` within ``max_deg``.

    The grid holds the identity (the rotation vector 0).
    """
    g = step_deg * np.arange(-np.floor(max_deg / step_deg), np.floor(max_deg / step_deg) + 1)
    vec = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    vec = vec[np.linalg.norm(vec, axis=1) <= max_deg + 1e-9]
    return Rotation.from_rotvec(np.deg2rad(vec)).as_matrix()


def _centres(lab: np.ndarray, xyz: np.ndarray, n: int):
    """Per component: centre, number of points and RMS distance of its points to the centre."""
    inside = np.flatnonzero(lab >= 0)
    g = lab[inside]
    w = np.bincount(g, minlength=n).astype(np.float64)
    c = centroids(lab, xyz, n)
    spread = np.bincount(g, np.sum((xyz[inside] - c[g]) ** 2, axis=1), minlength=n)
    return c, w, np.sqrt(spread / np.maximum(w, 1))


def component_pairs(cs: np.ndarray, ws: np.ndarray, ct: np.ndarray, wt: np.ndarray,
                    max_distance: float, size_ratio: float, per_source: int):
    """Source-target component pairs: centres within ``max_distance``, sizes within a ratio.

    Each source component keeps its ``per_source`` nearest such target components.
    """
    if len(cs) == 0 or len(ct) == 0:
        e = np.zeros(0, np.int64)
        return e, e
    k = min(per_source * 4, len(ct))
    d, j = cKDTree(ct).query(cs, k=k, distance_upper_bound=max_distance)
    d, j = d.reshape(len(cs), k), j.reshape(len(cs), k)
    ps = np.repeat(np.arange(len(cs)), k)
    d, j = d.ravel(), j.ravel()
    ok = np.isfinite(d)
    ps, pt, d = ps[ok], j[ok], d[ok]
    ratio = ws[ps] / wt[pt]
    ok = (ratio <= size_ratio) & (ratio >= 1.0 / size_ratio)
    ps, pt, d = ps[ok], pt[ok], d[ok]
    keep = rank_in_group(ps, d) < per_source
    return ps[keep], pt[keep]


class _Target:
    """Target points of the components, searchable by position, with their normals."""

    def __init__(self, xyz: np.ndarray) -> None:
        self.xyz = xyz
        self.tree3 = cKDTree(xyz)
        self.normals = local_planes(xyz, 12, tree=self.tree3)[1]

    def query(self, x: np.ndarray, bound: float):
        """Nearest target point of each row within ``bound``."""
        d, j = self.tree3.query(x, distance_upper_bound=bound, workers=-1)
        return d, np.minimum(j, len(self.xyz) - 1)

    def score(self, x: np.ndarray, row: np.ndarray, n: int,
              sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per row: mean closeness to the tangent plane of the nearest target point within
        1.5 ``sigma`` (at the scale ``sigma / 2``), the share of points within 1.5 ``sigma``
        and their RMS distance."""
        d, j = self.tree3.query(x, distance_upper_bound=4 * sigma, workers=-1)
        near = d <= 1.5 * sigma
        j = np.minimum(j, len(self.xyz) - 1)
        plane = np.abs(np.einsum("ij,ij->i", x - self.xyz[j], self.normals[j]))
        s = np.where(near, np.exp(-(2 * plane / sigma) ** 2), 0.0)
        count = np.maximum(np.bincount(row, minlength=n), 1)
        n_near = np.bincount(row, near, minlength=n)
        rms = np.sqrt(np.bincount(row, np.where(near, d, 0.0) ** 2, minlength=n)
                      / np.maximum(n_near, 1))
        return np.bincount(row, s, minlength=n) / count, n_near / count, rms


def vote_translations(ps: np.ndarray, pt: np.ndarray, rotations: np.ndarray,
                      match_s: np.ndarray, match_t: np.ndarray, ms: np.ndarray,
                      mt: np.ndarray, tolerance: float, cap: int,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Per pair and start rotation, the translation most point matches agree on.

    Under a rotation R every point match (p, q) of a pair's components proposes the
    translation q - R p; the proposal with most others within ``tolerance`` wins, refined
    to their mean (a one-point RANSAC over at most ``cap`` matches per pair).

    Parameters
    ----------
    ps, pt
        (P,) component pairs; ``rotations`` (H, 3, 3).
    match_s, match_t, ms, mt
        Point matches: (M, 3) source and target positions and their component labels.

    Returns
    -------
    t, votes
        (P, H, 3) translations and (P, H) the number of matches agreeing (0: no matches).
    """
    P, H = len(ps), len(rotations)
    t, votes = np.zeros((P, H, 3)), np.zeros((P, H), np.int64)
    nt = int(max(pt.max(initial=-1), mt.max(initial=-1))) + 1
    m_pair, m_idx = pair_of_matches(ps, pt, ms, mt, nt)
    rank = rank_in_group(m_pair, rng.random(len(m_pair)))
    m_idx, m_pair, rank = m_idx[rank < cap], m_pair[rank < cap], rank[rank < cap]
    if len(m_idx) == 0:
        return t, votes
    M = int(rank.max()) + 1
    have = np.zeros((P, M), bool)
    have[m_pair, rank] = True
    p, q = np.zeros((P, M, 3)), np.zeros((P, M, 3))
    p[m_pair, rank], q[m_pair, rank] = match_s[m_idx], match_t[m_idx]
    step = max(1, 2_000_000 // (H * M * M))               # pairs per block: bounded memory
    for a in range(0, P, step):
        b = slice(a, a + step)
        prop = q[b, None] - np.einsum("hij,pmj->phmi", rotations, p[b])      # (p, H, M, 3)
        close = np.linalg.norm(prop[:, :, :, None] - prop[:, :, None], axis=-1) <= tolerance
        close &= have[b, None, :, None] & have[b, None, None, :]
        best = np.argmax(close.sum(axis=-1), axis=-1)                        # (p, H)
        agree = np.take_along_axis(close, best[..., None, None], axis=2)[:, :, 0]
        votes[b] = agree.sum(axis=-1)
        t[b] = (agree[..., None] * prop).sum(axis=2) / np.maximum(votes[b], 1)[..., None]
    return t, votes


def _icp(p: np.ndarray, row: np.ndarray, R: np.ndarray, t: np.ndarray, target: _Target,
         distances: list[float], plane: int = 0):
    """ICP of many rows at once (``row`` maps points to rows), one iteration per
    correspondence distance: point-to-point, the last ``plane`` ones point-to-plane."""
    n = len(R)
    for it, dist in enumerate(distances):
        x = np.einsum("nij,nj->ni", R[row], p) + t[row]
        d, j = target.query(x, dist)
        w = np.isfinite(d).astype(np.float64)
        if it >= len(distances) - plane:
            dR, dt, ok = plane_step(x, target.xyz[j], target.normals[j], row, n, w)
        else:
            dR, dt, ok = kabsch(x, target.xyz[j], row, n, w)
        dR[~ok], dt[~ok] = np.eye(3), 0.0
        R, t = np.einsum("nij,njk->nik", dR, R), np.einsum("nij,nj->ni", dR, t) + dt
    return R, t


def _rows(lab: np.ndarray, starts: np.ndarray, cap: int, rng: np.random.Generator):
    """A sample of at most ``cap`` points per component, repeated for each start row.

    Returns the sampled point indices and their row, for rows ``starts`` (component ids).
    """
    inside = np.flatnonzero(lab >= 0)
    pick = inside[rank_in_group(lab[inside], rng.random(len(inside))) < cap]
    pick = pick[np.argsort(lab[pick], kind="stable")]
    row, pos = expand_groups(np.searchsorted(lab[pick], np.arange(lab.max() + 2)), starts)
    return pick[pos], row


def register_objects(src_xyz: np.ndarray, src_lab: np.ndarray, tgt_xyz: np.ndarray,
                     tgt_lab: np.ndarray, resolution: float, max_displacement: float,
                     rotations: np.ndarray, rng: np.random.Generator, matches=None,
                     max_radius: float = 4.0, per_source: int = 3,
                     size_ratio: float = 3.0, coarse_points: int = 64,
                     fine_points: int = 512, keep: int = 16,
                     plane_iterations: int = 4, score_ring: float = 2.0,
                     fine_distance: float = 0.75) -> ObjectMotions:
    """Register every source component onto nearby target components from many starts.

    Parameters
    ----------
    src_xyz, src_lab
        Source points (local frame) and their component label (-1: none).
    tgt_xyz, tgt_lab
        The same for the target.
    resolution
        Mean scan resolution (m): ICP distances and the score's scale derive from it.
    max_displacement
        Largest motion of a component centre (m).
    rotations
        (H, 3, 3) start rotations (:func:`rotation_grid`).
    max_radius
        Source components whose points lie farther than this from their centre (RMS, m)
        are not objects and are left out.
    per_source, size_ratio
        Target components tried per source component, and their largest size ratio.
    matches
        Optional point matches (source positions, target positions, source and target
        component labels): a start's translation is then the one most matches agree on
        under its rotation (:func:`vote_translations`) where at least 3 do, else the one
        that maps the component centres onto each other.
    coarse_points, fine_points, keep
        Points per component in the first ICP of all starts and in the second ICP of the
        ``keep`` best starts per source component.
    plane_iterations
        The second ICP's last iterations that are point-to-plane steps.
    score_ring
        Starts score against the target components' points and the other target points
        within this many resolutions of them (0: the components' points only); ICP
        matches only the components' points.
    fine_distance
        The second ICP matches within 1.5 resolutions for 2 iterations, then within
        ``fine_distance`` resolutions: points of a face that turned out of sight then find
        no false partner, and the true motion stays where it is.
    """
    ns = int(src_lab.max()) + 1 if len(src_lab) else 0
    nt = int(tgt_lab.max()) + 1 if len(tgt_lab) else 0
    out = ObjectMotions(np.tile(np.eye(3), (ns, 1, 1)), np.zeros((ns, 3)), np.zeros(ns),
                        np.zeros(ns), np.full(ns, np.nan), np.zeros(ns, bool))
    cs, ws, rs = _centres(src_lab, src_xyz, ns)
    ct, wt, _ = _centres(tgt_lab, tgt_xyz, nt)
    ps, pt = component_pairs(cs, ws, ct, wt, max_displacement, size_ratio, per_source)
    small = rs[ps] <= max_radius         # objects, not hillsides (a target component may
    ps, pt = ps[small], pt[small]        # hold its object and ground it left uncovered)
    if len(ps) == 0:
        return out
    inside = tgt_lab >= 0
    target = _Target(tgt_xyz[inside])
    # starts score against the target components and the target points around them: the
    # ground at the foot of a moved boulder is explained, and without it the points of
    # the boulder's foot score only where a motion lifts them onto its flanks
    judge = target                       # the same points: no second tree
    if score_ring > 0:
        near = np.isfinite(target.tree3.query(tgt_xyz, distance_upper_bound=score_ring
                                              * resolution, workers=-1)[0])
        judge = _Target(tgt_xyz[near])
    # every pair starts from every rotation about the source centre onto the target centre
    H = len(rotations)
    pair = np.repeat(np.arange(len(ps)), H)
    R = np.tile(rotations, (len(ps), 1, 1))
    t = ct[pt[pair]] - np.einsum("nij,nj->ni", R, cs[ps[pair]])
    if matches is not None:
        tv, votes = vote_translations(ps, pt, rotations, *matches, 2 * resolution, 32, rng)
        h = np.tile(np.arange(H), len(ps))
        voted = votes[pair, h] >= 3
        t[voted] = tv[pair[voted], h[voted]]
    sigma = resolution
    stages = ((coarse_points, [3 * sigma] * 3 + [1.5 * sigma] * 3, 0),
              (fine_points, [1.5 * sigma] * 2 + [fine_distance * sigma] * 6, plane_iterations))
    for k, (cap, distances, plane) in enumerate(stages):
        idx, row = _rows(src_lab, ps[pair], cap, rng)
        p = src_xyz[idx]
        R, t = _icp(p, row, R, t, target, distances, plane)
        x = np.einsum("nij,nj->ni", R[row], p) + t[row]
        score, share, rms = judge.score(x, row, len(R), sigma)
        if k == len(stages) - 1:
            break
        best = rank_in_group(ps[pair], -score) < keep
        pair, R, t = pair[best], R[best], t[best]
    top = argmin_by(ps[pair], -score, ns)
    has = top >= 0
    best = top[has]
    out.R[has], out.t[has], out.score[has] = R[best], t[best], score[best]
    out.inliers[has], out.rmse[has] = share[best], rms[best]
    out.found[has] = True
    return out


def register_components(points: tuple, labels: tuple, matches: tuple, resolution: float,
                        max_displacement: float, fc, rng: np.random.Generator) -> ObjectMotions:
    """:func:`register_objects` with the options of a :class:`dvf_geo.config.FineConfig`.

    ``points`` holds (source xyz, target xyz), ``labels`` the component label of every
    source and target point.
    """
    s_xyz, t_xyz = points
    return register_objects(
        s_xyz, labels[0], t_xyz, labels[1], resolution, max_displacement,
        rotation_grid(fc.object_rotation_step_deg, fc.object_max_rotation_deg), rng, matches,
        fc.object_max_radius, score_ring=fc.object_score_ring,
        fine_distance=fc.object_icp_distance)


def adopt_object_motions(obj: ObjectMotions, lab: np.ndarray, out: dict, resid: np.ndarray,
                         residual) -> np.ndarray:
    """Give each component voxel its component's object motion where that fits it better.

    Parameters
    ----------
    obj
        Per component motions; ``lab`` (V,) the component of each voxel (-1: none).
    out
        Per-voxel motions (``R``, ``t``, ``patch``, ``madd``, ``rmse``, ``frac``,
        ``anchored``, ``valid``), updated in place.
    resid
        (V,) window residual of each voxel under its motion in ``out`` (inf: none), updated.
    residual
        ``residual(voxels, R, t)``: window residuals of voxels under motions.

    Returns
    -------
    np.ndarray
        The voxels that took the object motion.
    """
    cand = np.flatnonzero(lab >= 0)
    cand = cand[obj.found[lab[cand]]]
    r_obj = residual(cand, obj.R[lab[cand]], obj.t[lab[cand]])
    better = r_obj < resid[cand]
    cand = cand[better]
    give_object_motions(obj, lab, out, cand)
    resid[cand] = r_obj[better]
    return cand


def give_object_motions(obj: ObjectMotions, lab: np.ndarray, out: dict,
                        voxels: np.ndarray) -> None:
    """Set ``voxels``' motions in ``out`` to their component's object motion (in place)."""
    c = lab[voxels]
    out["R"][voxels], out["t"][voxels], out["patch"][voxels] = obj.R[c], obj.t[c], c
    out["madd"][voxels], out["rmse"][voxels] = np.nan, obj.rmse[c]
    out["frac"][voxels], out["anchored"][voxels] = obj.inliers[c], False
    out["valid"][voxels] = True


def within_extent(lab: np.ndarray, xyz: np.ndarray, fits: np.ndarray, taken: np.ndarray,
                  factor: float, min_verified: int = 10, min_share: float = 0.4,
                  others: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which object voxels lie within the extent of the voxels that verify their motion.

    A rigid object moves as a whole, but the faces it turned out of sight cannot verify
    its motion. A voxel that took an object motion (``taken``) but does not fit it
    counts as fitting if it lies within ``factor`` times the largest distance of its
    component's fitting object voxels from their centre, in a component where at least
    ``min_verified`` object voxels, and at least ``min_share`` of them, fit (a wrong
    motion that slides over a boulder fits fewer of its voxels). The same extents decide
    which ``others`` (component voxels that fit neither their component's motion nor
    their object's) take their object's motion.

    Parameters
    ----------
    lab
        (V,) component of each voxel (-1: none); ``xyz`` (V, 3) the voxels.
    fits
        (V,) bool: the voxel fits its motion.
    taken
        The voxels that took their component's object motion.
    others
        Further component voxels (fitting no motion) to test against the same extents.

    Returns
    -------
    fits : np.ndarray
        (V,) bool: ``fits``, plus the taken voxels within their object's extent.
    inside : np.ndarray
        The voxels of ``others`` within their object's extent.
    """
    out = fits.copy()
    others = np.zeros(0, np.int64) if others is None else others
    if factor <= 0 or len(taken) == 0:
        return out, others[:0]
    n = int(lab.max()) + 1
    ver = taken[fits[taken]]
    own = np.full(len(lab), -1)
    own[ver] = lab[ver]
    centre = centroids(own, xyz, n)
    radius = np.zeros(n)
    np.maximum.at(radius, lab[ver], np.linalg.norm(xyz[ver] - centre[lab[ver]], axis=1))
    count = np.bincount(lab[ver], minlength=n)
    count[count < min_share * np.bincount(lab[taken], minlength=n)] = 0

    def inside(v: np.ndarray) -> np.ndarray:
        c = lab[v]
        return v[(count[c] >= min_verified)
                 & (np.linalg.norm(xyz[v] - centre[c], axis=1) <= factor * radius[c])]

    out[inside(taken[~fits[taken]])] = True
    return out, inside(others)
