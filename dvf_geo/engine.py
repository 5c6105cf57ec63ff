"""The 3D engine for one tile pair: partition, coarse matching, MADD, Kabsch + ICP, levels.

All coordinates are relative to a local origin of the tile (float64); float32 is used only
for descriptors and partition features, never for coordinates that carry the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .coarse3d import PointMatches, centroids, feature_matches, patch_candidates
from .config import RunConfig
from .descriptors import keypoints, make_descriptor
from .fine import ambiguity, apply, icp, ransac
from .groups import argmin_by, rank_in_group
from .integrate import integrate_levels, local_motion_selection
from .partition import partition
from .progress import silent
from .refine import madd, madd_accept
from .resolution import mean_resolution
from .runinfo import Timer
from .sampling import Downsampled, voxel_downsample


@dataclass
class TileEstimate:
    """Per source point of a tile: the estimate and what supports it."""

    displacement: np.ndarray   # (N, 3), NaN where none
    level: np.ndarray          # (N,) uint8, 0: none
    patch: np.ndarray          # (N,) int64 patch id at the chosen level (-1: none)
    madd: np.ndarray           # (N,) MADD of the patch match (NaN if not from matches)
    residual: np.ndarray       # (N,) ICP RMS distance of the patch (m)
    inliers: np.ndarray        # (N,) share of the patch's points fitting the target
    resolution: float
    stats: dict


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
    kp = keypoints(ds.xyz, cfg.descriptor.keypoint_factor * voxel)
    feat = descriptor.compute(ds.xyz, kp, voxel) if len(kp) else np.zeros((0, 33), np.float32)
    return _Epoch(ds, levels, normals, nbr, kp, feat)


def _patch_adjacency(labels: np.ndarray, neighbours: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique pairs (a, b) of adjacent patches (both directions)."""
    if neighbours.shape[1] == 0:
        e = np.zeros(0, np.int64)
        return e, e
    a = np.repeat(labels, neighbours.shape[1])
    b = labels[neighbours.ravel()]
    ok = (a >= 0) & (b >= 0) & (a != b)
    n = labels.max() + 1
    key = np.unique(a[ok] * n + b[ok])
    return key // n, key % n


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


def _matches_of_candidates(cand, sel: np.ndarray, lab_s, lab_t, matches: PointMatches):
    """Point matches lying in the selected candidate patch pairs: (candidate, src, tgt)."""
    nt = int(lab_t.max() + 1)
    ckey = cand.src[sel] * nt + cand.tgt[sel]
    order = np.argsort(ckey)
    ms, mt = lab_s[matches.src], lab_t[matches.tgt]
    mkey = ms * nt + mt
    pos = np.minimum(np.searchsorted(ckey[order], mkey), max(len(order) - 1, 0))
    inside = (ms >= 0) & (mt >= 0) & (ckey[order][pos] == mkey) if len(order) else ms < -1
    return order[pos[inside]], matches.src[inside], matches.tgt[inside]


def _level(src: _Epoch, tgt: _Epoch, lev: int, matches: PointMatches, tree: cKDTree,
           cfg: RunConfig, rng: np.random.Generator, stats: dict) -> dict:
    """Estimate one rigid motion per source patch of one partition level."""
    fc = cfg.fine
    v = src.ds.size
    lab_s, lab_t = src.levels[lev], tgt.levels[lev]
    ns, nv = int(lab_s.max() + 1), len(src.ds)
    out = {"valid": np.zeros(nv, bool), "R": np.tile(np.eye(3), (nv, 1, 1)),
           "t": np.zeros((nv, 3)), "patch": lab_s, "madd": np.full(nv, np.nan),
           "rmse": np.full(nv, np.nan), "frac": np.zeros(nv)}
    cand = patch_candidates(lab_s, lab_t, src.ds.xyz, tgt.ds.xyz, src.kp, tgt.kp, src.feat,
                            tgt.feat, matches, cfg.max_displacement, cfg.coarse)
    st = stats.setdefault(f"level{lev + 1}", {"source_patches": ns})
    if cand is None:
        return out
    hyp = _Hypotheses()
    # 1. the paper's coarse matches (mutual NN of pooled descriptors, votes) -> MADD ->
    #    robust Kabsch on their point matches
    coarse = np.flatnonzero(cand.mutual | cand.voted)
    g, mi, mj = _matches_of_candidates(cand, coarse, lab_s, lab_t, matches)
    p, q = src.ds.xyz[mi], tgt.ds.xyz[mj]
    nc = len(coarse)
    enough = np.bincount(g, minlength=nc) >= fc.min_matches
    m_val = np.full(nc, np.nan)
    keep = enough
    if cfg.refinement.enabled and len(g):
        d1, d2 = cfg.refinement.deltas()
        m_val, ratio = madd(p, q, g, nc, d1, cfg.refinement.max_pairs, cfg.seed)
        keep = enough & madd_accept(m_val, ratio, d1, d2)
    if "matches" in fc.hypotheses and keep.any():
        sel = keep[g]
        R, t, inl = ransac(p[sel], q[sel], g[sel], nc, fc.ransac_iterations,
                           fc.ransac_threshold_factor * v, cfg.seed)
        good = keep & (inl >= 3)
        hyp.add(cand.src[coarse[good]], R[good], t[good], m_val[good])
    # 2. the translation between the centroids of the k most similar target patches
    top = cand.top(cfg.coarse.top_k)
    hyp.add(cand.src[top], np.tile(np.eye(3), (len(top), 1, 1)),
            cand.tgt_centroid[cand.tgt[top]] - cand.src_centroid[cand.src[top]])
    # 3. no motion
    if "identity" in fc.hypotheses:
        hyp.add(np.arange(ns), np.tile(np.eye(3), (ns, 1, 1)), np.zeros((ns, 3)))
    st.update({"target_patches": int(lab_t.max() + 1), "coarse_matches": int(nc),
               "madd_accepted": int(keep.sum())})

    scorer = _Scorer(src, lab_s, ns, tree, tgt.ds.xyz, tgt.normals, fc, v, rng)
    scorer.score(*hyp.arrays())
    if "neighbours" in fc.hypotheses:
        pa, pb = _patch_adjacency(lab_s, src.neighbours)
        for _ in range(fc.propagation_rounds):    # spread good motions to adjacent patches
            use = (scorer.best_score[pb] > scorer.best_score[pa]) & scorer.plausible[pb]
            if not use.any():
                break
            scorer.score(pa[use], scorer.R[pb[use]], scorer.t[pb[use]],
                         np.full(int(use.sum()), np.nan))
    # final ICP of each patch's winning motion on all its voxels, then the validity tests
    vox = np.flatnonzero(lab_s >= 0)
    R, t, frac, rmse = icp(src.ds.xyz[vox], lab_s[vox], scorer.R, scorer.t, tree, tgt.ds.xyz,
                           fc.icp_iterations, fc.icp_distance_factor * v, fc.inlier_factor * v,
                           scorer.normals)
    amb = ambiguity(src.ds.xyz[vox], lab_s[vox], src.normals[vox], R, t, tree, tgt.ds.xyz,
                    tgt.normals, fc.ambiguity_shift * v, fc.inlier_factor * v)
    st["distinctiveness_quartiles"] = np.round(np.percentile(amb, [25, 50, 75]), 3).tolist()
    moved = np.linalg.norm(apply(R, t, np.arange(ns), scorer.centroid) - scorer.centroid, axis=1)
    fits = (frac >= fc.min_inlier_fraction) & (rmse <= fc.max_rmse_factor * v)
    # the typical residual of this level's fits is the noise scale of the data
    noise = float(np.nanmedian(rmse[fits])) if fits.any() else np.inf
    valid = (fits & (rmse <= fc.max_rmse_ratio * noise) & (amb >= fc.min_distinctiveness)
             & (moved <= cfg.max_displacement))
    st["residual_median"] = noise
    lv = lab_s[vox]
    out["valid"][vox] = valid[lv]
    out["R"][vox], out["t"][vox] = R[lv], t[lv]
    out["madd"][vox] = scorer.madd[lv]
    out["rmse"][vox], out["frac"][vox] = rmse[lv], frac[lv]
    st["valid_patches"] = int(valid.sum())
    return out


class _Scorer:
    """Keeps the best motion of every source patch, scoring hypotheses by a short ICP."""

    def __init__(self, src: _Epoch, lab: np.ndarray, ns: int, tree: cKDTree,
                 tgt_xyz: np.ndarray, tgt_normals: np.ndarray, fc, voxel: float,
                 rng: np.random.Generator) -> None:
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
        self.madd = np.full(ns, np.nan)
        self.plausible = np.zeros(ns, bool)

    def score(self, patch, R, t, madd_values) -> None:
        """Refine hypotheses (patch, R, t) by 5 ICP iterations; keep the best per patch."""
        size = self.ptr[patch + 1] - self.ptr[patch]
        h = np.repeat(np.arange(len(patch)), size)
        start = np.repeat(np.cumsum(size) - size, size)
        pts = self.sample[np.repeat(self.ptr[patch], size) + np.arange(len(h)) - start]
        R2, t2, frac, rmse = icp(self.xyz[pts], h, R, t, self.tree, self.tgt, 5, self.dist,
                                 self.inl, self.normals)
        sc = frac - 0.5 * np.nan_to_num(rmse, nan=self.inl) / self.inl
        win = argmin_by(patch, -sc, len(self.best_score))
        win = win[win >= 0]
        better = sc[win] > self.best_score[patch[win]]
        w, pw = win[better], patch[win[better]]
        self.R[pw], self.t[pw], self.best_score[pw] = R2[w], t2[w], sc[w]
        self.madd[pw] = madd_values[w]
        self.plausible[pw] = (frac[w] >= self.min_frac) & (np.nan_to_num(rmse[w], nan=np.inf)
                                                            <= self.max_rmse)


def estimate_tile(src_xyz: np.ndarray, tgt_xyz: np.ndarray, cfg: RunConfig,
                  src_grey: np.ndarray | None = None, tgt_grey: np.ndarray | None = None,
                  timer: Timer | None = None, progress=silent) -> TileEstimate:
    """Estimate the displacement of every source point of a tile pair (3D mode).

    Parameters
    ----------
    src_xyz, tgt_xyz
        (N, 3), (M, 3) float64 points of the tile (any frame; a local origin is taken).
    cfg
        Run configuration.
    src_grey, tgt_grey
        Optional grey values in [0, 1] (used by the partition).
    timer
        Collects time per stage.
    progress
        ``progress(stage, fraction)`` callback (fractions of this tile).
    """
    timer = timer or Timer()
    rng = np.random.default_rng(cfg.seed)
    origin = src_xyz.min(axis=0)
    s_local, t_local = src_xyz - origin, tgt_xyz - origin
    with timer.stage("resolution"):
        res = mean_resolution(s_local, cfg.sampling.resolution_sample, cfg.seed)
    voxel = cfg.sampling.voxel_factor * res
    grid0 = np.minimum(s_local.min(axis=0), t_local.min(axis=0))
    descriptor = make_descriptor(cfg.descriptor)
    progress("partition and descriptors", 0.05)
    with timer.stage("partition_descriptors"):
        src = _prepare(s_local, src_grey, voxel, grid0, cfg, descriptor)
        tgt = _prepare(t_local, tgt_grey, voxel, grid0, cfg, descriptor)
    progress("point matches", 0.45)
    with timer.stage("point_matches"):
        i, j, c = feature_matches(src.ds.xyz[src.kp], src.feat, tgt.ds.xyz[tgt.kp], tgt.feat,
                                  cfg.max_displacement, cfg.coarse.k_point_matches)
        matches = PointMatches(src.kp[i], tgt.kp[j], c)
        tree = cKDTree(tgt.ds.xyz)
    stats = {"resolution": res, "voxel": voxel, "source_voxels": len(src.ds),
             "target_voxels": len(tgt.ds), "keypoints": [len(src.kp), len(tgt.kp)],
             "point_matches": len(matches)}
    per_level = []
    for n, lev in enumerate(cfg.levels):
        progress(f"level {lev}", 0.5 + 0.45 * n / len(cfg.levels))
        with timer.stage(f"level{lev}"):
            per_level.append(_level(src, tgt, lev - 1, matches, tree, cfg, rng, stats))
    chosen_v = integrate_levels([r["valid"] for r in per_level], tuple(cfg.levels))
    nv = len(src.ds)
    Rv, tv = np.tile(np.eye(3), (nv, 1, 1)), np.zeros((nv, 3))
    patch_v, madd_v = np.full(nv, -1, np.int64), np.full(nv, np.nan)
    rmse_v, frac_v = np.full(nv, np.nan), np.zeros(nv)
    for k, lev in enumerate(cfg.levels):
        sel = chosen_v == lev
        r = per_level[k]
        Rv[sel], tv[sel], patch_v[sel] = r["R"][sel], r["t"][sel], r["patch"][sel]
        madd_v[sel], rmse_v[sel], frac_v[sel] = r["madd"][sel], r["rmse"][sel], r["frac"][sel]
    if cfg.fine.local_selection and src.neighbours.shape[1]:
        with timer.stage("local_selection"):
            changed = 0
            for _ in range(cfg.fine.local_selection_rounds):   # each round reaches one
                key = chosen_v.astype(np.int64) * (int(patch_v.max()) + 2) + patch_v + 1
                adopt = local_motion_selection(              # neighbourhood further
                    src.ds.xyz, src.neighbours, Rv, tv, key, chosen_v > 0, tree, tgt.ds.xyz,
                    tgt.normals, cfg.fine.inlier_factor * voxel,
                    max_ratio=cfg.fine.max_rmse_ratio)
                take = np.maximum(adopt, 0)
                moved = (adopt >= 0) & (adopt != np.arange(nv))
                changed += int(moved.sum())
                chosen_v = np.where(adopt >= 0, chosen_v[take], 0).astype(np.uint8)
                Rv, tv, patch_v = Rv[take], tv[take], patch_v[take]
                madd_v, rmse_v, frac_v = madd_v[take], rmse_v[take], frac_v[take]
                if not moved.any():
                    break
        stats["local_selection_changed"] = changed
    # every original point takes the motion of its voxel
    pv = src.ds.point_voxel
    chosen = chosen_v[pv]
    disp = apply(Rv, tv, pv, s_local) - s_local
    disp[chosen == 0] = np.nan
    patch = np.where(chosen > 0, patch_v[pv], -1)
    madd_p, rmse_p, frac_p = madd_v[pv], rmse_v[pv], frac_v[pv]
    progress("tile done", 1.0)
    stats["estimated_points"] = int((chosen > 0).sum())
    return TileEstimate(disp, chosen.astype(np.uint8), patch, madd_p, rmse_p, frac_p, res, stats)
