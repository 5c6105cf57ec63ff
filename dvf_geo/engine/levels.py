"""One rigid motion per source patch of a partition level (the paper's per-level matching).

Coarse patch matches (3D and lifted 2D, :mod:`.coarse3d`, :mod:`.coarse2d`) are filtered by
MADD (:mod:`.refine`) and fitted by RANSAC on their point matches; with the centroid
translations of the most similar target patches, no motion and the motions of adjacent
patches they form the hypotheses that a short ICP scores (:class:`_Scorer`). Each patch's
winner gets a final ICP on all its voxels (anchored by image matches where the geometry
leaves it free, :mod:`.fine`) and the validity tests. Each patch's least translation (from no
motion, only along what its surface fixes) replaces a winner that fits no better, and is kept
as the degenerate motion of a patch that has no valid one.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..config import RunConfig
from .coarse2d import LiftedMatches, patch_votes
from .coarse3d import PointMatches, centroids, patch_candidates
from .epoch import Epoch, TileMatches
from .fine import (AMBIGUITY_FLOOR, LOCAL_MIN_SCATTER, Anchors, ambiguity, apply, icp,
                   least_translation, normal_spread, ransac)
from .groups import argmin_by, expand_groups, pair_of_matches, rank_in_group
from .refine import madd, madd_accept
from .residual import patch_adjacency

#: Per-voxel results of a level that the chosen motion carries along.
VOXEL_FIELDS = ("R", "t", "patch", "madd", "rmse", "frac", "anchored")
#: Voxels per patch (a random sample) on which its motion hypotheses are scored.
SCORE_POINTS = 24


def no_motions(n: int) -> dict[str, np.ndarray]:
    """The ``VOXEL_FIELDS`` of ``n`` voxels without an estimate."""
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


def sample_draws(lab_s: np.ndarray, lab_t: np.ndarray, focus: np.ndarray | None) -> int:
    """How many uniform numbers :func:`estimate_level` draws from its generator (the
    scorer's sample of every patch voxel), known before it runs."""
    lab = _touching(lab_s, focus)
    if lab.max() < 0 or lab_t.max() < 0:
        return 0
    return int(np.count_nonzero(lab >= 0))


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


def estimate_level(src: Epoch, tgt: Epoch, lab_s: np.ndarray, lab_t: np.ndarray, name: str,
                   matches: PointMatches, pm: TileMatches, tree: cKDTree, cfg: RunConfig,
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
    out = {"valid": np.zeros(nv, bool), **no_motions(nv), "patch": lab_s}
    st = stats.setdefault(name, {"source_patches": ns})
    if ns <= 0 or nt <= 0:
        return out
    cand = patch_candidates(lab_s, lab_t, src.ds.xyz, tgt.ds.xyz, src.kp, tgt.kp, src.feat,
                            tgt.feat, matches, cfg.max_displacement, cfg.coarse, cfg.seed) \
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
        m_val, ratio = madd(p, q, g, nc, d1, seed=cfg.seed)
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
                    AMBIGUITY_FLOOR * v)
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
    # every patch's least translation from no motion onto the target along what its
    # surface fixes (a plane, a ridge leave directions free), where it fits:
    # (estimated on at most 4 x SCORE_POINTS voxels of each patch, tested on all of them)
    few = vox[rank_in_group(lab_s[vox], np.random.default_rng(cfg.seed).random(len(vox)))
              < 4 * SCORE_POINTS]
    t0 = least_translation(src.ds.xyz[few], lab_s[few], ns, tree, tgt.ds.xyz, tgt.normals,
                           fc.icp_iterations, fc.icp_distance_factor * v, LOCAL_MIN_SCATTER)
    Rd, td, fd, rd = icp(src.ds.xyz[vox], lab_s[vox], np.tile(np.eye(3), (ns, 1, 1)), t0,
                         tree, tgt.ds.xyz, 0, *args[3:])
    least = (fd >= fc.min_inlier_fraction) & (rd <= fc.max_rmse_factor * v) \
        & (rd <= fc.max_rmse_ratio * noise) & (np.linalg.norm(t0, axis=1) <= cfg.max_displacement)
    if anchors is not None:
        # the images' motion along the surface stands where it differs from the least
        # translation by more than their poses' uncertainty allows; elsewhere the least
        # translation does (flat stable ground is not moved by a pose error)
        held = ok[anchors.group] & (anchors.residuals(Ra, ta) <= anchors.threshold)
        shows = anchors.show_motion(held, Ra, ta, Rd[flat], td[flat], scorer.centroid[flat],
                                    centroids(lab_s, src.normals, ns)[flat])
        weak = flat[ok & least[flat] & ~shows]
        anchored[weak] = valid[weak] = False
        st["anchors_within_pose_error"] = len(weak)
        held &= anchored[flat][anchors.group]
        # the anchors that hold an anchored motion inform its covariance too
        out["anchors"] = (anchors.p[held], anchors.q[held], flat[anchors.group[held]],
                          anchors.pose[held])
    # - a valid motion that fits no better than it (no smaller truncated sum of squared
    #   residuals) gives way to it: the least change the data ask for
    m = np.bincount(lab_s[vox], minlength=ns)
    tau2 = (fc.inlier_factor * v) ** 2
    with np.errstate(invalid="ignore"):
        excess = m * (fd * rd ** 2 + (1 - fd) * tau2 - np.nan_to_num(frac * rmse ** 2)
                      - (1 - frac) * tau2)
        simpler = valid & least & ~anchored & (excess <= 0.0)
    # - a patch left without a motion takes it as a vector of rank 1 or 2 for the voxels
    #   that nothing else explains (see estimate_tile)
    take = simpler | (~valid & least)
    R[take], t[take], frac[take], rmse[take] = Rd[take], td[take], fd[take], rd[take]
    out["degenerate"] = np.zeros(nv, bool)
    out["degenerate"][vox] = (~valid & least)[lab_s[vox]]
    # every patch's least translation within reach, for the voxels where it fits locally
    # although the patch as a whole fails (estimate_tile)
    reach = np.linalg.norm(t0, axis=1) <= cfg.max_displacement
    out["least"] = {**no_motions(nv), "ok": np.zeros(nv, bool)}
    lv0 = lab_s[vox]
    for f, a in (("R", Rd), ("t", td), ("rmse", rd), ("frac", fd), ("ok", reach)):
        out["least"][f][vox] = a[lv0]
    out["least"]["patch"][vox] = lv0
    st["degenerate_patches"] = int((~valid & least).sum())
    st["least_change_patches"] = int(simpler.sum())
    lv = lab_s[vox]
    out["valid"][vox] = valid[lv]
    out["R"][vox], out["t"][vox] = R[lv], t[lv]
    out["madd"][vox] = scorer.madd[lv]
    out["rmse"][vox], out["frac"][vox] = rmse[lv], frac[lv]
    out["anchored"][vox] = anchored[lv]
    st["valid_patches"] = int(valid.sum())
    st["anchored_patches"] = int((valid & anchored).sum())
    return out


class _Scorer:
    """Keeps the best motion of every source patch, scoring hypotheses by a short ICP.

    With lifted image matches, a hypothesis also scores by the share of its patch's image
    matches it agrees with, and ICP keeps them as anchors.
    """

    def __init__(self, src: Epoch, lab: np.ndarray, ns: int, tree: cKDTree,
                 tgt_xyz: np.ndarray, tgt_normals: np.ndarray, lifted: LiftedMatches | None,
                 cfg: RunConfig, rng: np.random.Generator) -> None:
        fc, voxel = cfg.fine, src.ds.size
        vox = np.flatnonzero(lab >= 0)
        rank = rank_in_group(lab[vox], rng.random(len(vox)))   # a random sample per patch
        sample = vox[rank < SCORE_POINTS]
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
            self.lifted = (lifted.p[keep], lifted.q[keep], lifted.pose[keep])
            self.aptr = np.searchsorted(la[keep], np.arange(ns + 1))

    def anchors(self, patch: np.ndarray, cap: int | None = 32) -> Anchors | None:
        """The lifted image matches of each hypothesis' patch (at most ``cap`` each)."""
        if self.lifted is None:
            return None
        h, pos = expand_groups(self.aptr, patch, cap)
        return Anchors(self.lifted[0][pos], self.lifted[1][pos], h, self.anchor_weight,
                       self.anchor_threshold, self.lifted[2][pos])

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
