"""Coarse matching from 3D: feature point matches and patch matches.

Point matches: for each source keypoint, its nearest target keypoints in descriptor space
among those within the maximum displacement (:mod:`.search`).
Patch matches: patch descriptors pooled from their keypoints, mutual nearest neighbours
among target patches whose centroid lies within the maximum displacement, found by the same
search; optionally also the target patch most voted for by the source patch's point
matches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import CoarseConfig
from .groups import argmin_by, rank_in_group
from .search import descriptor_neighbours


@dataclass
class PointMatches:
    """Point matches between source and target (indices into the voxelised clouds)."""

    src: np.ndarray
    tgt: np.ndarray
    cost: np.ndarray

    def __len__(self) -> int:
        return len(self.src)


def feature_matches(src_xyz: np.ndarray, src_f: np.ndarray, tgt_xyz: np.ndarray,
                    tgt_f: np.ndarray, radius: float, cfg: CoarseConfig,
                    seed: int = 0) -> tuple[np.ndarray, ...]:
    """Each source keypoint's ``cfg.k_point_matches`` nearest target keypoints in descriptor
    space within ``radius`` in space (:mod:`.search`).

    Returns (source index, target index, squared descriptor distance), flat.
    """
    return descriptor_neighbours(src_xyz, src_f, tgt_xyz, tgt_f, radius, cfg.k_point_matches,
                                 cfg.search, seed)


def pooled(labels: np.ndarray, feats: np.ndarray, n: int, how: str) -> np.ndarray:
    """Pool keypoint features per patch label (labels < 0 ignored); L2-normalised."""
    ok = labels >= 0
    lab, f = labels[ok], feats[ok]
    out = np.zeros((n, feats.shape[1]), dtype=np.float64)
    if how == "mean":
        np.add.at(out, lab, f)
    else:
        np.maximum.at(out, lab, f)
    return out / (np.linalg.norm(out, axis=1, keepdims=True) + 1e-12)


def centroids(labels: np.ndarray, xyz: np.ndarray, n: int) -> np.ndarray:
    """Mean position per patch label (labels < 0 ignored)."""
    ok = labels >= 0
    cnt = np.maximum(np.bincount(labels[ok], minlength=n), 1)
    return np.column_stack([np.bincount(labels[ok], xyz[ok, k], minlength=n)
                            for k in range(3)]) / cnt[:, None]


@dataclass
class PatchCandidates:
    """Source/target patch pairs of one level within the maximum displacement."""

    src: np.ndarray          # source patch
    tgt: np.ndarray          # target patch
    cost: np.ndarray         # 1 - cosine similarity of the pooled descriptors
    mutual: np.ndarray       # bool: mutual nearest neighbours in descriptor space
    voted: np.ndarray        # bool: the source patch's most voted target patch
    src_centroid: np.ndarray  # (Ns, 3)
    tgt_centroid: np.ndarray  # (Nt, 3)

    def top(self, k: int) -> np.ndarray:
        """Indices of each source patch's k cheapest candidates."""
        sel = np.flatnonzero(rank_in_group(self.src, self.cost) < k)
        return sel[np.lexsort((self.cost[sel], self.src[sel]))]


def patch_candidates(src_lab: np.ndarray, tgt_lab: np.ndarray, src_xyz: np.ndarray,
                     tgt_xyz: np.ndarray, src_kp: np.ndarray, tgt_kp: np.ndarray,
                     src_f: np.ndarray, tgt_f: np.ndarray, matches: PointMatches,
                     radius: float, cfg: CoarseConfig,
                     seed: int = 0) -> PatchCandidates | None:
    """The candidate patch pairs of one level, with their costs.

    A pair is a candidate where the centroids are within ``radius`` and the target is one of
    the source's ``cfg.top_k`` most similar, or the source the target's most similar, or
    (``cfg.votes``) the target most voted for by the source's point matches.

    Parameters
    ----------
    src_lab, tgt_lab
        Patch label of every voxel (-1: none).
    src_xyz, tgt_xyz
        Voxel positions.
    src_kp, tgt_kp
        Keypoint voxel indices; ``src_f``, ``tgt_f`` their descriptors.
    matches
        Point matches between keypoints (voxel indices), for the votes.
    radius
        Maximum displacement.
    cfg
        Coarse matching settings.
    seed
        Seed of the descriptor search.
    """
    ns, nt = int(src_lab.max() + 1), int(tgt_lab.max() + 1)
    if ns <= 0 or nt <= 0:
        return None
    fs = pooled(src_lab[src_kp], src_f, ns, cfg.pooling)
    ft = pooled(tgt_lab[tgt_kp], tgt_f, nt, cfg.pooling)
    cs, ct = centroids(src_lab, src_xyz, ns), centroids(tgt_lab, tgt_xyz, nt)
    f32s, f32t = fs.astype(np.float32), ft.astype(np.float32)
    fi, fj, _ = descriptor_neighbours(cs, f32s, ct, f32t, radius, max(cfg.top_k, 1),
                                      cfg.search, seed)
    bj, bi, _ = descriptor_neighbours(ct, f32t, cs, f32s, radius, 1, cfg.search, seed)
    vi, vj = _voted(src_lab, tgt_lab, matches, ns, nt) if cfg.votes else (fi[:0], fj[:0])
    near = np.linalg.norm(ct[vj] - cs[vi], axis=1) <= radius
    key = np.unique(np.r_[fi * nt + fj, bi * nt + bj, vi[near] * nt + vj[near]])
    if len(key) == 0:
        return None
    i, j = key // nt, key % nt
    cost = 1.0 - np.einsum("ij,ij->i", fs[i], ft[j])
    best_t = argmin_by(i, cost, ns)
    best_s = argmin_by(j, cost, nt)
    idx = np.arange(len(i))
    mutual = (best_t[i] == idx) & (best_s[j] == idx)
    voted = np.isin(key, vi * nt + vj)
    return PatchCandidates(i, j, cost, mutual, voted, cs, ct)


def _voted(src_lab: np.ndarray, tgt_lab: np.ndarray, matches: PointMatches, ns: int,
           nt: int) -> tuple[np.ndarray, np.ndarray]:
    """Each source patch's target patch holding most of its point matches (ties: lowest)."""
    ps, pt = src_lab[matches.src], tgt_lab[matches.tgt]
    ok = (ps >= 0) & (pt >= 0)
    uniq, cnt = np.unique(ps[ok] * nt + pt[ok], return_counts=True)
    win = argmin_by(uniq // nt, -cnt.astype(np.float64), ns)
    winners = uniq[win[win >= 0]]
    return winners // nt, winners % nt
