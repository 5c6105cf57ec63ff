"""Coarse matching from 3D: feature point matches and patch matches.

Point matches: for each source keypoint, its nearest target keypoints in descriptor space
among those within the maximum displacement (exact search, block-wise by spatial cell).
Patch matches: patch descriptors pooled from their keypoints, mutual nearest neighbours
among target patches whose centroid lies within the maximum displacement; optionally also
the target patch most voted for by the source patch's point matches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..config import CoarseConfig
from .groups import argmin_by, rank_in_group

_CELLS_PER_RADIUS = 2


@dataclass
class PointMatches:
    """Point matches between source and target (indices into the voxelised clouds)."""

    src: np.ndarray
    tgt: np.ndarray
    cost: np.ndarray

    def __len__(self) -> int:
        return len(self.src)


def feature_matches(src_xyz: np.ndarray, src_f: np.ndarray, tgt_xyz: np.ndarray,
                    tgt_f: np.ndarray, radius: float, k: int = 1) -> tuple[np.ndarray, ...]:
    """k nearest neighbours in feature space, restricted to within ``radius`` in space.

    Returns (source index, target index, squared feature distance), flat.
    """
    if len(src_xyz) == 0 or len(tgt_xyz) == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0, np.float32)
    # cells of half the radius: the 5x5x5 cells around a source cell hold every target
    # within the radius, and 2.4 times fewer others than 3x3x3 cells of the radius
    origin = np.minimum(src_xyz.min(axis=0), tgt_xyz.min(axis=0))
    cell_size = radius / _CELLS_PER_RADIUS
    cs = np.floor((src_xyz - origin) / cell_size).astype(np.int64)
    ct = np.floor((tgt_xyz - origin) / cell_size).astype(np.int64)
    m = _CELLS_PER_RADIUS
    dims = np.maximum(cs.max(axis=0), ct.max(axis=0)) + 2 * m + 1
    lin = lambda c: ((c[:, 0] + m) * dims[1] + c[:, 1] + m) * dims[2] + c[:, 2] + m  # noqa
    ls, lt = lin(cs), lin(ct)
    t_order = np.argsort(lt, kind="stable")
    lt_sorted = lt[t_order]
    span = range(-m, m + 1)
    offsets = np.array([(dx * dims[1] + dy) * dims[2] + dz for dx in span for dy in span
                        for dz in span])
    t_sq = (tgt_xyz ** 2).sum(axis=1)
    out_s, out_t, out_c = [], [], []
    s_order = np.argsort(ls, kind="stable")
    cells, starts = np.unique(ls[s_order], return_index=True)
    ends = np.r_[starts[1:], len(s_order)]
    for cell, a, b in zip(cells, starts, ends):       # loop over spatial cells
        si = s_order[a:b]
        lo = np.searchsorted(lt_sorted, cell + offsets, "left")
        hi = np.searchsorted(lt_sorted, cell + offsets, "right")
        ti = np.concatenate([t_order[x:y] for x, y in zip(lo, hi)])
        if len(ti) == 0:
            continue
        cost = 2.0 - 2.0 * (src_f[si] @ tgt_f[ti].T)
        p = src_xyz[si]
        d2 = (p ** 2).sum(axis=1)[:, None] + t_sq[ti][None, :] - 2.0 * (p @ tgt_xyz[ti].T)
        cost[d2 > radius * radius] = np.inf
        kk = min(k, len(ti))
        part = np.argpartition(cost, kk - 1, axis=1)[:, :kk]
        c = np.take_along_axis(cost, part, axis=1)
        ok = np.isfinite(c)
        out_s.append(np.repeat(si, kk)[ok.ravel()])
        out_t.append(ti[part][ok])
        out_c.append(c[ok])
    if not out_s:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0, np.float32)
    return np.concatenate(out_s), np.concatenate(out_t), np.concatenate(out_c)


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
                     radius: float, cfg: CoarseConfig) -> PatchCandidates | None:
    """All patch pairs of one level whose centroids are within ``radius``, with their costs.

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
    """
    ns, nt = int(src_lab.max() + 1), int(tgt_lab.max() + 1)
    if ns <= 0 or nt <= 0:
        return None
    fs = pooled(src_lab[src_kp], src_f, ns, cfg.pooling)
    ft = pooled(tgt_lab[tgt_kp], tgt_f, nt, cfg.pooling)
    cs, ct = centroids(src_lab, src_xyz, ns), centroids(tgt_lab, tgt_xyz, nt)
    coo = cKDTree(cs).sparse_distance_matrix(cKDTree(ct), radius, output_type="ndarray")
    if len(coo) == 0:
        return None
    i, j = coo["i"].astype(np.int64), coo["j"].astype(np.int64)
    cost = 1.0 - np.einsum("ij,ij->i", fs[i], ft[j])
    best_t = argmin_by(i, cost, ns)
    best_s = argmin_by(j, cost, nt)
    idx = np.arange(len(i))
    mutual = (best_t[i] == idx) & (best_s[j] == idx)
    voted = np.zeros(len(i), bool)
    if cfg.votes and len(matches):
        ps, pt = src_lab[matches.src], tgt_lab[matches.tgt]
        ok = (ps >= 0) & (pt >= 0)
        uniq, cnt = np.unique(ps[ok] * nt + pt[ok], return_counts=True)
        win = argmin_by(uniq // nt, -cnt.astype(np.float64), ns)
        winners = uniq[win[win >= 0]]
        voted = np.isin(i * nt + j, winners)
    return PatchCandidates(i, j, cost, mutual, voted, cs, ct)
