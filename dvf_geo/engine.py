"""The 3D engine for one tile pair: partition, coarse matching, MADD, Kabsch + ICP, levels.

All coordinates are relative to a local origin of the tile (float64); float32 is used only
for descriptors and partition features, never for coordinates that carry the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .coarse2d import LiftedMatches, lifted_matches, patch_votes
from .coarse3d import PointMatches, centroids, feature_matches, patch_candidates
from .config import RunConfig
from .descriptors import keypoints, make_descriptor
from .fine import Anchors, ambiguity, apply, icp, normal_spread, ransac, rotation_angle
from .groups import argmin_by, expand_groups, pair_of_matches, rank_in_group
from .integrate import (fill_motions, integrate_levels, local_motion_selection,
                        reference_residual, window_residual)
from .objects import (adopt_object_motions, give_object_motions, register_components,
                      within_extent)
from .partition import partition
from .progress import silent
from .refine import madd, madd_accept
from .residual import components, patch_adjacency, unexplained_target
from .resolution import mean_resolution
from .runinfo import Timer
from .sampling import Downsampled, voxel_downsample
from .views import ImageSet, crop_pairs, select_images


@dataclass
class TileEstimate:
    """Per source point of a tile: the estimate and what supports it."""

    displacement: np.ndarray   # (N, 3), NaN where none
    level: np.ndarray          # (N,) uint8, 0: none
    patch: np.ndarray          # (N,) int64 patch id at the chosen level (-1: none)
    madd: np.ndarray           # (N,) MADD of the patch match (NaN if not from matches)
    residual: np.ndarray       # (N,) ICP RMS distance of the patch (m)
    inliers: np.ndarray        # (N,) share of the patch's points fitting the target
    image: np.ndarray          # (N,) uint8, 1: the motion is anchored by image matches
    resolution: float
    stats: dict


@dataclass
class Imagery:
    """What the 2D side needs: both epochs' images and the image matcher."""

    source: ImageSet
    target: ImageSet
    matcher: object


@dataclass
class _Epoch:
    ds: Downsampled
    levels: list[np.ndarray]
    normals: np.ndarray
    neighbours: np.ndarray
    kp: np.ndarray
    feat: np.ndarray


def _prepare(xyz: np.ndarray, grey, voxel: float, origin: np.ndarray, cfg: RunConfig,
             descriptor) -> _Epoch:
    ds = voxel_downsample(xyz, voxel, grey, origin)
    levels, normals, nbr = partition(ds.xyz, voxel, cfg.partition, ds.grey, ds.counts, threads=0)
    kp = np.zeros(0, np.int64) if descriptor is None else \
        keypoints(ds.xyz, cfg.descriptor.keypoint_factor * voxel)
    feat = descriptor.compute(ds.xyz, kp, voxel) if len(kp) else np.zeros((0, 33), np.float32)
    return _Epoch(ds, levels, normals, nbr, kp, feat)


class _Hypotheses:
    """Motion hypotheses (patch, R, t, MADD) scored by a short ICP on sampled points."""

    def __init__(self) -> None:
        self.patch, self.R, self.t, self.madd = [], [], [], []

    def add(self, patch, R, t, madd_values=None) -> None:
        if len(patch) == 0:
            return
        self.patch.append(np.asarray(patch, np.int64))
        self.R.append(R)
        self.t.append(t)
        self.madd.append(np.full(len(patch), np.nan) if madd_values is None else madd_values)

    def arrays(self):
        return (np.concatenate(self.patch), np.concatenate(self.R), np.concatenate(self.t),
                np.concatenate(self.madd))


class _Matches:
    """The tile's point matches of both sources as positions, with their origin."""

    def __init__(self, src: _Epoch, tgt: _Epoch, matches: PointMatches,
                 lifted: LiftedMatches | None) -> None:
        lifted = lifted if lifted is not None else LiftedMatches.empty()
        self.src = np.r_[matches.src, lifted.src]
        self.tgt = np.r_[matches.tgt, lifted.tgt]
        self.p = np.vstack([src.ds.xyz[matches.src], lifted.p])
        self.q = np.vstack([tgt.ds.xyz[matches.tgt], lifted.q])
        self.lifted = lifted


def _coarse_pairs(cand, lab_s, lab_t, lifted: LiftedMatches | None, cfg: RunConfig,
                  st: dict) -> tuple[np.ndarray, np.ndarray]:
    """The coarse patch matches of one level: 3D (mutual NN, votes) and 2D (votes), fused."""
    e = np.zeros(0, np.int64)
    s3, t3 = (cand.src[cand.mutual | cand.voted], cand.tgt[cand.mutual | cand.voted]) \
        if cand is not None else (e, e)
    s2, t2 = e, e
    if lifted is not None and len(lifted):
        s2, t2, _ = patch_votes(lab_s, lab_t, lifted, cfg.images.min_votes)
        if cfg.images.fusion_rule == "prefer-2d":
            drop = np.isin(s3, s2)
            s3, t3 = s3[~drop], t3[~drop]
    st.update({"coarse_3d": int(len(s3)), "coarse_2d": int(len(s2))})
    nt = int(lab_t.max()) + 1
    key = np.unique(np.r_[s3 * nt + t3, s2 * nt + t2])
    return key // nt, key % nt


#: Per-voxel results of a level that the chosen motion carries along.
_VOXEL_FIELDS = ("R", "t", "patch", "madd", "rmse", "frac", "anchored")


def _no_motions(n: int) -> dict[str, np.ndarray]:
    """The ``_VOXEL_FIELDS`` of ``n`` voxels without an estimate."""
    return {"R": np.tile(np.eye(3), (n, 1, 1)), "t": np.zeros((n, 3)),
            "patch": np.full(n, -1, np.int64), "madd": np.full(n, np.nan),
            "rmse": np.full(n, np.nan), "frac": np.zeros(n), "anchored": np.zeros(n, bool)}


def _touching(labels: np.ndarray, focus: np.ndarray | None) -> np.ndarray:
    """The labels with every patch that has no voxel in ``focus`` set to -1."""
    if focus is None:
        return labels
    keep = np.zeros(int(labels.max()) + 2, bool)
    keep[labels[focus] + 1] = True
    keep[0] = False                                   # label -1
    return np.where(keep[labels + 1], labels, -1)


def _level(src: _Epoch, tgt: _Epoch, lab_s: np.ndarray, lab_t: np.ndarray, name: str,
           matches: PointMatches, pm: _Matches, tree: cKDTree, cfg: RunConfig,
           rng: np.random.Generator, stats: dict, focus: np.ndarray | None = None,
           refine: bool = True) -> dict:
    """Estimate one rigid motion per source patch of one partition level.

    ``lab_s``, ``lab_t``: the patch of every source and target voxel (-1: none); ``name``
    keys the level's statistics. Only the patches with a voxel in ``focus`` (default: all)
    are estimated. ``refine``: MADD filters the patch matches (else RANSAC alone copes
    with their wrong point matches).
    """
    fc = cfg.fine
    v = src.ds.size
    lab_s = _touching(lab_s, focus)
    ns, nt, nv = int(lab_s.max() + 1), int(lab_t.max() + 1), len(src.ds)
    out = {"valid": np.zeros(nv, bool), **_no_motions(nv), "patch": lab_s}
    st = stats.setdefault(name, {"source_patches": ns})
    if ns <= 0 or nt <= 0:
        return out
    cand = patch_candidates(lab_s, lab_t, src.ds.xyz, tgt.ds.xyz, src.kp, tgt.kp, src.feat,
                            tgt.feat, matches, cfg.max_displacement, cfg.coarse) \
        if len(src.kp) and len(tgt.kp) else None
    hyp = _Hypotheses()
    # 1. the paper's coarse matches (3D and 2D patch matches) -> MADD -> robust Kabsch on
    #    the point matches of both sources inside them
    pair_s, pair_t = _coarse_pairs(cand, lab_s, lab_t, pm.lifted, cfg, st)
    nc = len(pair_s)
    g, mi = pair_of_matches(pair_s, pair_t, lab_s[pm.src], lab_t[pm.tgt], nt)
    p, q = pm.p[mi], pm.q[mi]
    enough = np.bincount(g, minlength=nc) >= fc.min_matches
    m_val = np.full(nc, np.nan)
    keep = enough
    if refine and cfg.refinement.enabled and len(g):
        d1, d2 = cfg.refinement.deltas()
        m_val, ratio = madd(p, q, g, nc, d1, cfg.refinement.max_pairs, cfg.seed)
        keep = enough & madd_accept(m_val, ratio, d1, d2)
    if "matches" in fc.hypotheses and keep.any():
        sel = keep[g]
        R, t, inl = ransac(p[sel], q[sel], g[sel], nc, fc.ransac_iterations,
                           fc.ransac_threshold_factor * v, cfg.seed)
        good = keep & (inl >= 3)
        hyp.add(pair_s[good], R[good], t[good], m_val[good])
    # 2. the translation between the centroids of the k most similar target patches
    if cand is not None:
        top = cand.top(cfg.coarse.top_k)
        hyp.add(cand.src[top], np.tile(np.eye(3), (len(top), 1, 1)),
                cand.tgt_centroid[cand.tgt[top]] - cand.src_centroid[cand.src[top]])
    # 3. no motion
    if "identity" in fc.hypotheses:
        hyp.add(np.arange(ns), np.tile(np.eye(3), (ns, 1, 1)), np.zeros((ns, 3)))
    st.update({"target_patches": nt, "coarse_matches": int(nc),
               "madd_accepted": int(keep.sum())})
    if not hyp.patch:
        return out
    # the images fix what the geometry leaves free: their matches steer only the patches
    # whose normals hardly vary (flat or ridge-like: a shift along them fits as well)
    vox = np.flatnonzero(lab_s >= 0)
    lifted = None
    if len(pm.lifted):
        flat_own = normal_spread(lab_s, src.normals, ns) < cfg.images.flat_spread
        keep = lab_s[pm.lifted.src] >= 0
        keep[keep] = flat_own[lab_s[pm.lifted.src[keep]]]
        lifted = pm.lifted.subset(keep)
        st["flat_patches"] = int(flat_own.sum())
    scorer = _Scorer(src, lab_s, ns, tree, tgt.ds.xyz, tgt.normals, lifted, cfg, rng)
    scorer.score(*hyp.arrays())
    if "neighbours" in fc.hypotheses:
        pa, pb = patch_adjacency(lab_s, src.neighbours)
        for _ in range(fc.propagation_rounds):    # spread good motions to adjacent patches
            use = (scorer.fit[pb] > scorer.fit[pa]) & scorer.plausible[pb]
            if not use.any():
                break
            scorer.score(pa[use], scorer.R[pb[use]], scorer.t[pb[use]],
                         np.full(int(use.sum()), np.nan))
    # final ICP of each patch's winning motion on all its voxels, then the validity tests
    args = (tree, tgt.ds.xyz, fc.icp_iterations, fc.icp_distance_factor * v,
            fc.inlier_factor * v, scorer.normals)
    R, t, frac, rmse = icp(src.ds.xyz[vox], lab_s[vox], scorer.R, scorer.t, *args)
    amb = ambiguity(src.ds.xyz[vox], lab_s[vox], src.normals[vox], R, t, tree, tgt.ds.xyz,
                    tgt.normals, fc.ambiguity_shift * v, fc.inlier_factor * v,
                    fc.ambiguity_floor * v)
    st["distinctiveness_quartiles"] = np.round(np.percentile(amb, [25, 50, 75]), 3).tolist()
    anchored = np.zeros(ns, bool)
    flat = np.flatnonzero(amb < fc.min_distinctiveness)
    anchors = scorer.anchors(flat, cap=None) if len(flat) else None
    if anchors is not None:          # what the geometry leaves free, the images fix
        sub = np.flatnonzero(np.isin(lab_s[vox], flat))
        slot = np.searchsorted(flat, lab_s[vox][sub])
        Ra, ta, fa, ra = icp(src.ds.xyz[vox][sub], slot, scorer.R[flat], scorer.t[flat], *args,
                             anchors)
        agree, total = anchors.agreement(Ra, ta)
        ok = (agree >= cfg.images.min_anchors) & (agree >= 0.5 * total)
        f = flat[ok]
        R[f], t[f], frac[f], rmse[f] = Ra[ok], ta[ok], fa[ok], ra[ok]
        anchored[f] = True
    moved = np.linalg.norm(apply(R, t, np.arange(ns), scorer.centroid) - scorer.centroid, axis=1)
    fits = (frac >= fc.min_inlier_fraction) & (rmse <= fc.max_rmse_factor * v)
    # the typical residual of this level's fits is the noise scale of the data
    noise = float(np.nanmedian(rmse[fits])) if fits.any() else np.inf
    valid = (fits & (rmse <= fc.max_rmse_ratio * noise)
             & ((amb >= fc.min_distinctiveness) | anchored) & (moved <= cfg.max_displacement))
    st["residual_median"] = noise
    lv = lab_s[vox]
    out["valid"][vox] = valid[lv]
    out["R"][vox], out["t"][vox] = R[lv], t[lv]
    out["madd"][vox] = scorer.madd[lv]
    out["rmse"][vox], out["frac"][vox] = rmse[lv], frac[lv]
    out["anchored"][vox] = anchored[lv]
    st["valid_patches"] = int(valid.sum())
    st["anchored_patches"] = int((valid & anchored).sum())
    return out


def _unexplained(src: _Epoch, tgt: _Epoch, estimated: np.ndarray, R: np.ndarray,
                 t: np.ndarray, pm: _Matches, tree: cKDTree, cfg: RunConfig,
                 rng: np.random.Generator, stats: dict, focus: np.ndarray | None,
                 points: tuple) -> dict:
    """Motions of the patches cut from what the levels leave unexplained.

    Source voxels without an estimate (or whose estimate hardly meets the target, or
    turns by more than ``refit_rotation_deg``) and target voxels that no moved, estimated
    source voxel explains are grouped into connected components, matched by point
    descriptors among themselves and fitted like a level's patches (see
    :mod:`dvf_geo.residual`), and registered as rigid objects from many start rotations
    (:mod:`dvf_geo.objects`); a voxel takes whichever of the two motions fits it better,
    and one that fits neither takes its object's within the extent that verifies it.
    ``points`` holds both epochs' original points and grey values (local frame).
    """
    v, fc = src.ds.size, cfg.fine
    edge, inl = fc.residual_edge_factor * v, fc.inlier_factor * v
    # voxels without an estimate that fit the target where they are (the ground around a
    # boulder, in patches the boulder spoilt) are not unexplained: no motion is needed
    args = (src.ds.xyz, src.neighbours)
    tgt_args = (tree, tgt.ds.xyz, tgt.normals, inl)
    # a voxel fits a motion if its window's residual is at most max_rmse_ratio times that
    # of the estimated voxels under their own motions (as in local motion selection)
    limit = fc.max_rmse_ratio * reference_residual(*args, np.flatnonzero(estimated), R, t,
                                                   *tgt_args, rng)
    # estimated voxels whose window hardly meets the target under their motion (a boulder
    # inside a patch of ground that kept its place) are unexplained too; a motion of this
    # pass replaces theirs where it fits
    refit = np.zeros(len(estimated), bool)
    if fc.refit_ratio > 0:
        e = np.flatnonzero(estimated)
        bound = fc.refit_ratio * limit       # the voxel alone first (cheaper), then its window
        e = e[window_residual(*args, e, R[e], t[e], *tgt_args, window=0) > bound]
        refit[e[window_residual(*args, e, R[e], t[e], *tgt_args) > bound]] = True
    if fc.refit_rotation_deg > 0:     # a patch of a rounded boulder fits a wrong turn
        refit |= estimated & (rotation_angle(R) > fc.refit_rotation_deg)
    estimated = estimated & ~refit
    free = np.flatnonzero(~estimated)
    still = window_residual(*args, free, np.tile(np.eye(3), (len(free), 1, 1)),
                            np.zeros((len(free), 3)), *tgt_args) <= limit
    explained = estimated.copy()
    explained[free[still]] = True
    R, t = R.copy(), t.copy()
    R[free[still]], t[free[still]] = np.eye(3), 0.0
    lab_s = components(~explained, src.ds.xyz, src.neighbours, src.ds.counts, edge,
                       cfg.partition.min_patch_points)
    free_t = unexplained_target(src.ds.xyz, R, t, explained, tgt.ds.xyz, inl)
    lab_t = components(free_t, tgt.ds.xyz, tgt.neighbours, tgt.ds.counts, edge,
                       cfg.partition.min_patch_points)
    in_s, in_t = lab_s[src.kp] >= 0, lab_t[tgt.kp] >= 0     # keypoints in the components
    ks, kt = src.kp[in_s], tgt.kp[in_t]
    i, j, c = feature_matches(src.ds.xyz[ks], src.feat[in_s], tgt.ds.xyz[kt], tgt.feat[in_t],
                              cfg.max_displacement, cfg.coarse.k_point_matches)
    matches = PointMatches(ks[i], kt[j], c)
    lifted = pm.lifted.subset(lab_s[pm.lifted.src] >= 0) if len(pm.lifted) else None
    sub = _Matches(src, tgt, matches, lifted)
    out = _level(src, tgt, lab_s, lab_t, "unexplained", matches, sub, tree, cfg, rng, stats,
                 focus, refine=False)
    # a component may still hold the object and ground its new place hides: its motion
    # goes only to the voxels it fits
    resid = np.full(len(lab_s), np.inf)
    got = np.flatnonzero(out["valid"])
    resid[got] = window_residual(*args, got, out["R"][got], out["t"][got], *tgt_args)
    obj, taken = _objects(src, tgt, lab_s, lab_t, points, matches, out, resid, args,
                          tgt_args, cfg, rng)
    fits = resid <= limit
    # component voxels that fit neither motion take their object's where the voxels
    # around them verify it
    others = np.flatnonzero((lab_s >= 0) & ~fits)
    others = np.setdiff1d(others[obj.found[lab_s[others]]], taken) if obj is not None \
        else others[:0]
    fits, inside = within_extent(lab_s, src.ds.xyz, fits, taken, fc.object_extent_factor,
                                 others=others)
    if len(inside):
        give_object_motions(obj, lab_s, out, inside)
        fits[inside] = True
    got = np.flatnonzero(out["valid"])
    unfit = ~fits[got]
    out["valid"][got[unfit]] = False
    out["refit"] = refit
    out["component"] = lab_s >= 0
    stats["unexplained"].update({"source_voxels": int((lab_s >= 0).sum()),
                                 "target_voxels": int((lab_t >= 0).sum()),
                                 "point_matches": len(matches),
                                 "object_voxels": len(taken),
                                 "refit_voxels": int(refit.sum()),
                                 "refused_voxels": int(unfit.sum())})
    return out


def _objects(src: _Epoch, tgt: _Epoch, lab_s: np.ndarray, lab_t: np.ndarray, points: tuple,
             matches: PointMatches, out: dict, resid: np.ndarray, args: tuple, tgt_args: tuple,
             cfg: RunConfig, rng: np.random.Generator) -> tuple:
    """Give component voxels the many-start object motion where it fits them better.

    Updates ``out`` and the voxels' window residuals ``resid`` in place; returns the
    object motions (None where there are none) and the voxels that took them (see
    :func:`dvf_geo.objects.adopt_object_motions`).
    An object voxel's residual leaves out its window's ``object_window_trim`` worst
    points: where the object turned, some of them turned out of sight.
    """
    if cfg.fine.object_max_rotation_deg <= 0 or not (lab_s >= 0).any() \
            or not (lab_t >= 0).any():
        return None, np.zeros(0, np.int64)
    obj = register_components(
        points, (lab_s[src.ds.point_voxel], lab_t[tgt.ds.point_voxel]),
        (src.ds.xyz[matches.src], tgt.ds.xyz[matches.tgt], lab_s[matches.src],
         lab_t[matches.tgt]), src.ds.size / cfg.sampling.voxel_factor, cfg.max_displacement,
        cfg.fine, rng)
    return obj, adopt_object_motions(obj, lab_s, out, resid,
                                     lambda c, R, t: window_residual(
                                         *args, c, R, t, *tgt_args,
                                         trim=cfg.fine.object_window_trim))


def _motion_key(level: np.ndarray, patch: np.ndarray) -> np.ndarray:
    """One id per distinct motion of the voxels: their level and patch."""
    return level.astype(np.int64) * (int(patch.max()) + 2) + patch + 1


def _fill(src: _Epoch, tgt: _Epoch, chosen_v: np.ndarray, vox: dict, eligible: np.ndarray,
          tree: cKDTree, cfg: RunConfig, rng: np.random.Generator, stats: dict):
    """Unexplained voxels still without an estimate try the motions of the estimated
    voxels within ``fill_radius`` (see :func:`dvf_geo.integrate.fill_motions`)."""
    fc = cfg.fine
    est = chosen_v > 0
    take = fill_motions(src.ds.xyz, src.neighbours, vox["R"], vox["t"],
                        _motion_key(chosen_v, vox["patch"]), est,
                        eligible & ~est, tree, tgt.ds.xyz, tgt.normals,
                        fc.inlier_factor * src.ds.size, fc.fill_radius, fc.max_rmse_ratio, rng)
    stats["unexplained"]["filled_voxels"] = int((take != np.arange(len(take))).sum())
    return chosen_v[take], {f: a[take] for f, a in vox.items()}


class _Scorer:
    """Keeps the best motion of every source patch, scoring hypotheses by a short ICP.

    With lifted image matches, a hypothesis also scores by the share of its patch's image
    matches it agrees with, and ICP keeps them as anchors.
    """

    def __init__(self, src: _Epoch, lab: np.ndarray, ns: int, tree: cKDTree,
                 tgt_xyz: np.ndarray, tgt_normals: np.ndarray, lifted: LiftedMatches | None,
                 cfg: RunConfig, rng: np.random.Generator) -> None:
        fc, voxel = cfg.fine, src.ds.size
        vox = np.flatnonzero(lab >= 0)
        rank = rank_in_group(lab[vox], rng.random(len(vox)))   # a random sample per patch
        sample = vox[rank < fc.score_points]
        order = np.argsort(lab[sample], kind="stable")
        self.sample = sample[order]
        self.ptr = np.searchsorted(lab[self.sample], np.arange(ns + 1))
        self.xyz, self.tree, self.tgt = src.ds.xyz, tree, tgt_xyz
        self.normals = tgt_normals if fc.icp == "point_to_plane" else None
        self.centroid = centroids(lab, src.ds.xyz, ns)
        self.dist, self.inl = fc.icp_distance_factor * voxel, fc.inlier_factor * voxel
        self.max_rmse = fc.max_rmse_factor * voxel
        self.min_frac = fc.min_inlier_fraction
        self.R, self.t = np.tile(np.eye(3), (ns, 1, 1)), np.zeros((ns, 3))
        self.best_score = np.full(ns, -np.inf)
        self.fit = np.full(ns, -np.inf)          # the geometric part of the best score
        self.madd = np.full(ns, np.nan)
        self.plausible = np.zeros(ns, bool)
        self.anchor_weight, self.min_anchors = cfg.images.anchor_weight, cfg.images.min_anchors
        self.agreement_weight = cfg.images.agreement_weight
        self.anchor_threshold = fc.ransac_threshold_factor * voxel
        self.lifted = None
        if lifted is not None and len(lifted):
            la = lab[lifted.src]
            keep = np.flatnonzero(la >= 0)
            keep = keep[np.argsort(la[keep], kind="stable")]
            self.lifted = (lifted.p[keep], lifted.q[keep])
            self.aptr = np.searchsorted(la[keep], np.arange(ns + 1))

    def anchors(self, patch: np.ndarray, cap: int | None = 32) -> Anchors | None:
        """The lifted image matches of each hypothesis' patch (at most ``cap`` each)."""
        if self.lifted is None:
            return None
        h, pos = expand_groups(self.aptr, patch, cap)
        return Anchors(self.lifted[0][pos], self.lifted[1][pos], h, self.anchor_weight,
                       self.anchor_threshold)

    def score(self, patch, R, t, madd_values) -> None:
        """Refine hypotheses (patch, R, t) by 5 ICP iterations; keep the best per patch."""
        h, pos = expand_groups(self.ptr, patch)
        pts = self.sample[pos]
        anchors = self.anchors(patch)
        R2, t2, frac, rmse = icp(self.xyz[pts], h, R, t, self.tree, self.tgt, 5, self.dist,
                                 self.inl, self.normals, anchors)
        sc = fit = frac - 0.5 * np.nan_to_num(rmse, nan=self.inl) / self.inl
        if anchors is not None:
            agree, total = anchors.agreement(R2, t2)
            sc = sc + self.agreement_weight * agree / np.maximum(total, self.min_anchors)
        win = argmin_by(patch, -sc, len(self.best_score))
        win = win[win >= 0]
        better = sc[win] > self.best_score[patch[win]]
        w, pw = win[better], patch[win[better]]
        self.R[pw], self.t[pw], self.best_score[pw] = R2[w], t2[w], sc[w]
        self.fit[pw] = fit[w]
        self.madd[pw] = madd_values[w]
        self.plausible[pw] = (frac[w] >= self.min_frac) & (np.nan_to_num(rmse[w], nan=np.inf)
                                                            <= self.max_rmse)


def _image_matches(src: _Epoch, tgt: _Epoch, imagery: Imagery, origin: np.ndarray,
                   tree: cKDTree, cfg: RunConfig) -> tuple[LiftedMatches, dict]:
    """Select the tile's images, pair their crops and lift the image matches."""
    ic, v = cfg.images, src.ds.size
    sv = select_images(src.ds.xyz, imagery.source, origin, v, ic.per_tile, ic.min_new_share)
    tv = select_images(tgt.ds.xyz, imagery.target, origin, v, ic.per_tile, ic.min_new_share)
    stats = {"source_images": [x.name for x in sv], "target_images": [x.name for x in tv]}
    if not sv or not tv:
        stats["fallback"] = "no image of an epoch sees the tile: 3D matches only"
        return LiftedMatches.empty(), stats
    pairs = crop_pairs(sv, tv, src.ds.xyz, ic.crop_size, ic.crop_overlap, ic.min_crop_share)
    lm, st = lifted_matches(pairs, imagery.source, imagery.target, imagery.matcher, src.ds.xyz,
                            src.normals, tgt.ds.xyz, tgt.normals, tree, v,
                            ic.pixel_threshold, cfg.max_displacement, ic.correct_poses,
                            ic.consistency, cfg.seed)
    return lm, stats | st


def estimate_tile(src_xyz: np.ndarray, tgt_xyz: np.ndarray, cfg: RunConfig,
                  src_grey: np.ndarray | None = None, tgt_grey: np.ndarray | None = None,
                  timer: Timer | None = None, progress=silent, imagery: Imagery | None = None,
                  mode: str = "3d", origin: np.ndarray | None = None,
                  core: np.ndarray | None = None) -> TileEstimate:
    """Estimate the displacement of every source point of a tile pair.

    Parameters
    ----------
    src_xyz, tgt_xyz
        (N, 3), (M, 3) float64 points of the tile in the epochs' (world) frame.
    cfg
        Run configuration.
    src_grey, tgt_grey
        Optional grey values in [0, 1] (used by the partition).
    timer
        Collects time per stage.
    progress
        ``progress(stage, fraction)`` callback (fractions of this tile).
    imagery
        Both epochs' images and the matcher (modes ``2d`` and ``fusion``).
    mode
        ``3d`` (point descriptors), ``2d`` (lifted image matches) or ``fusion`` (both).
    origin
        Local origin to subtract (default: the smallest source coordinates).
    core
        Indices of the source points whose motion is wanted (default: all); the others
        (a tile's context) still shape the partition, but only patches that reach a core
        point are estimated.
    """
    timer = timer or Timer()
    rng = np.random.default_rng(cfg.seed)
    origin = src_xyz.min(axis=0) if origin is None else np.asarray(origin, np.float64)
    s_local, t_local = src_xyz - origin, tgt_xyz - origin
    use2d = imagery is not None and mode in ("2d", "fusion")
    with timer.stage("resolution"):
        res = mean_resolution(s_local, cfg.sampling.resolution_sample, cfg.seed)
    voxel = cfg.sampling.voxel_factor * res
    grid0 = np.minimum(s_local.min(axis=0), t_local.min(axis=0))
    descriptor = None if use2d and mode == "2d" else make_descriptor(cfg.descriptor)
    progress("partition and descriptors", 0.05)
    with timer.stage("partition_descriptors"):
        src = _prepare(s_local, src_grey, voxel, grid0, cfg, descriptor)
        tgt = _prepare(t_local, tgt_grey, voxel, grid0, cfg, descriptor)
    progress("point matches", 0.4)
    with timer.stage("point_matches"):
        i, j, c = feature_matches(src.ds.xyz[src.kp], src.feat, tgt.ds.xyz[tgt.kp], tgt.feat,
                                  cfg.max_displacement, cfg.coarse.k_point_matches)
        matches = PointMatches(src.kp[i], tgt.kp[j], c)
        tree = cKDTree(tgt.ds.xyz)
    stats = {"mode": mode if use2d else "3d", "resolution": res,
             "voxel": voxel, "source_voxels": len(src.ds), "target_voxels": len(tgt.ds),
             "keypoints": [len(src.kp), len(tgt.kp)], "point_matches": len(matches)}
    lifted = None
    if use2d:
        progress("image matching", 0.45)
        with timer.stage("image_matching"):
            lifted, stats["images"] = _image_matches(src, tgt, imagery, origin, tree, cfg)
    pm = _Matches(src, tgt, matches, lifted)
    focus = None
    if core is not None and len(core) < len(s_local):
        focus = np.zeros(len(src.ds), bool)
        focus[src.ds.point_voxel[core]] = True
    per_level = []
    for n, lev in enumerate(cfg.levels):
        progress(f"level {lev}", 0.5 + 0.45 * n / len(cfg.levels))
        with timer.stage(f"level{lev}"):
            per_level.append(_level(src, tgt, src.levels[lev - 1], tgt.levels[lev - 1],
                                    f"level{lev}", matches, pm, tree, cfg, rng, stats, focus))
    chosen_v = integrate_levels([r["valid"] for r in per_level], tuple(cfg.levels))
    nv = len(src.ds)
    # the chosen motion of every voxel and what supports it (the keys of a level's result)
    vox = _no_motions(nv)
    for k, lev in enumerate(cfg.levels):
        sel = chosen_v == lev
        for f in _VOXEL_FIELDS:
            vox[f][sel] = per_level[k][f][sel]
    if cfg.fine.local_selection and src.neighbours.shape[1]:
        with timer.stage("local_selection"):
            changed, active, ref = 0, None, None
            for _ in range(cfg.fine.local_selection_rounds):   # each round reaches one
                adopt, ref = local_motion_selection(         # neighbourhood further
                    src.ds.xyz, src.neighbours, vox["R"], vox["t"],
                    _motion_key(chosen_v, vox["patch"]), chosen_v > 0, tree,
                    tgt.ds.xyz, tgt.normals, cfg.fine.inlier_factor * voxel,
                    max_ratio=cfg.fine.max_rmse_ratio, active=active, reference=ref)
                take = np.maximum(adopt, 0)
                moved = (adopt >= 0) & (adopt != np.arange(nv))
                changed += int(moved.sum())
                # the next round tests only the motions that changed (by more than a
                # tenth of a voxel at the voxel), at their neighbours
                x, Rv, tv = src.ds.xyz[moved], vox["R"], vox["t"]
                step = np.einsum("nij,nj->ni", Rv[take[moved]] - Rv[moved], x) \
                    + tv[take[moved]] - tv[moved]
                moved[np.flatnonzero(moved)[np.linalg.norm(step, axis=1) <= 0.1 * voxel]] = False
                active = moved
                chosen_v = np.where(adopt >= 0, chosen_v[take], 0).astype(np.uint8)
                vox = {f: a[take] for f, a in vox.items()}
                if not moved.any():
                    break
        stats["local_selection_changed"] = changed
    eligible = None
    if cfg.fine.unexplained_patches and len(src.kp) and len(tgt.kp):
        with timer.stage("unexplained"):
            r = _unexplained(src, tgt, chosen_v > 0, vox["R"], vox["t"], pm, tree, cfg, rng,
                             stats, focus, (s_local, src_grey, t_local, tgt_grey))
            sel = ((chosen_v == 0) | r["refit"]) & r["valid"]
            offset = int(vox["patch"].max()) + 1          # patch ids apart from the levels'
            for f in _VOXEL_FIELDS:
                vox[f][sel] = r[f][sel]
            vox["patch"][sel] += offset
            chosen_v[sel] = 1                 # finer than any level's patches
            eligible = r["component"]
    if eligible is not None and cfg.fine.fill_radius > 0:
        with timer.stage("fill"):
            chosen_v, vox = _fill(src, tgt, chosen_v, vox, eligible, tree, cfg, rng, stats)
    # every original point takes the motion of its voxel
    pv = src.ds.point_voxel
    chosen = chosen_v[pv]
    disp = apply(vox["R"], vox["t"], pv, s_local) - s_local
    disp[chosen == 0] = np.nan
    patch = np.where(chosen > 0, vox["patch"][pv], -1)
    progress("tile done", 1.0)
    stats["estimated_points"] = int((chosen > 0).sum())
    return TileEstimate(disp, chosen.astype(np.uint8), patch, vox["madd"][pv], vox["rmse"][pv],
                        vox["frac"][pv], (vox["anchored"][pv] & (chosen > 0)).astype(np.uint8),
                        res, stats)
