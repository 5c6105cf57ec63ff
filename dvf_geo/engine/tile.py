"""The estimator of one tile pair: the method's stages in order, per tile.

All coordinates are relative to a local origin of the tile (float64); float32 is used only
for descriptors and partition features, never for coordinates that carry the result.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np
from scipy.spatial import cKDTree

from ..config import RunConfig
from ..dimensions import DETERMINED_LIMIT, FREE_VARIANCE, packed_covariance
from ..parallel import by_rows
from ..progress import silent
from ..resolution import RESOLUTION_SAMPLE, mean_resolution
from ..timing import Timer
from .beside import Beside, helper
from .coarse2d import Imagery, tile_image_matches
from .coarse3d import PointMatches, feature_matches
from .descriptors import make_descriptor
from .epoch import Epoch, TileMatches, prepare_epoch
from .fine import apply
from .integrate import (LOCAL_SELECTION_ROUNDS, integrate_levels, local_least, motion_key,
                        prefer_coarser, select_locally)
from .levels import VOXEL_FIELDS, estimate_level, no_motions, sample_draws
from .normal_distance import cylinder_distance, cylinder_normals
from .uncertainty import MotionCovariance, calibrated, disagreement, local_scatter
from .unexplained import fill_components, split_components, unexplained_pass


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
    covariance: np.ndarray     # (N, 6) xx, xy, xz, yy, yz, zz of the vector (m²; NaN: none)
    normal: np.ndarray         # (N, 3) unit normal of the source surface, oriented to +z
    normal_distance: np.ndarray  # (N,) displacement along the normal (m; NaN: out of reach)
    normal_variance: np.ndarray  # (N,) its variance (m²)
    degenerate: np.ndarray     # (N,) bool, the vector is a degenerate fit's least translation
    resolution: float
    stats: dict


def estimate_tile(src_xyz: np.ndarray, tgt_xyz: np.ndarray, cfg: RunConfig,
                  src_grey: np.ndarray | None = None, tgt_grey: np.ndarray | None = None,
                  timer: Timer | None = None, progress=silent, imagery: Imagery | None = None,
                  mode: str = "3d", origin: np.ndarray | None = None,
                  core: np.ndarray | None = None, voxel: float | None = None,
                  prepare: Callable[..., Epoch] = prepare_epoch) -> TileEstimate:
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
    voxel
        Voxel edge (m; default: the source's mean resolution times the voxel factor).
        Given, the voxel grid starts at ``origin`` where no point of either epoch lies
        below it: an epoch's voxels then do not depend on the other epoch.
    prepare
        Prepares each epoch (:func:`.epoch.prepare_epoch`, or a stand-in that returns
        what it would, e.g. from a store of epochs prepared before).
    """
    timer = timer or Timer()
    helper()                                   # the helper starts while the tile is prepared
    origin = src_xyz.min(axis=0) if origin is None else np.asarray(origin, np.float64)
    s_local, t_local = src_xyz - origin, tgt_xyz - origin
    use2d = imagery is not None and mode in ("2d", "fusion")
    with timer.stage("resolution"):
        res = mean_resolution(s_local, RESOLUTION_SAMPLE, cfg.seed)
    if voxel is None:
        voxel = cfg.sampling.voxel_factor * res
        grid0 = np.minimum(s_local.min(axis=0), t_local.min(axis=0))
    else:                  # at the origin, unless a point lies below it
        voxel = float(voxel)
        grid0 = np.minimum(np.minimum(s_local.min(axis=0), t_local.min(axis=0)), 0.0)
    descriptor = None if use2d and mode == "2d" else make_descriptor(cfg.descriptor)
    progress("partition and descriptors", 0.05)
    with timer.stage("partition_descriptors"):
        # the target epoch in the helper beside the source's (a store of prepared epochs
        # counts its own hits here, so it prepares both here)
        target = Beside(prepare, t_local, tgt_grey, voxel, grid0, cfg, descriptor) \
            if prepare is prepare_epoch else None
        src = prepare(s_local, src_grey, voxel, grid0, cfg, descriptor)
        tgt = target.result() if target is not None else \
            prepare(t_local, tgt_grey, voxel, grid0, cfg, descriptor)
    progress("point matches", 0.4)
    with timer.stage("point_matches"):
        i, j, c = feature_matches(src.ds.xyz[src.kp], src.feat, tgt.ds.xyz[tgt.kp], tgt.feat,
                                  cfg.max_displacement, cfg.coarse, cfg.seed)
        matches = PointMatches(src.kp[i], tgt.kp[j], c)
        tree = cKDTree(tgt.ds.xyz)
    stats = {"mode": mode if use2d else "3d", "resolution": res,
             "voxel": voxel, "source_voxels": len(src.ds), "target_voxels": len(tgt.ds),
             "keypoints": [len(src.kp), len(tgt.kp)], "point_matches": len(matches)}
    lifted = None
    if use2d:
        progress("image matching", 0.45)
        with timer.stage("image_matching"):
            lifted, stats["images"] = tile_image_matches(src, tgt, imagery, origin, tree, cfg)
    pm = TileMatches(src, tgt, matches, lifted)
    focus = None
    if core is not None and len(core) < len(s_local):
        focus = np.zeros(len(src.ds), bool)
        focus[src.ds.point_voxel[core]] = True
    # the finest level here, the coarser ones beside it; each level draws from the run's
    # generator where the levels one after another would (they draw known amounts)
    progress("levels", 0.5)
    skip = np.cumsum([0] + [sample_draws(src.levels[lev - 1], tgt.levels[lev - 1], focus)
                            for lev in cfg.levels])
    plan = [(lev, int(k)) for lev, k in zip(cfg.levels, skip)]
    rng = _generator(cfg.seed, int(skip[-1]))
    later = Beside(_levels, src, tgt, plan[1:], matches, pm, None, cfg, focus) \
        if len(plan) > 1 else None
    per_level, level_stats, times = _levels(src, tgt, plan[:1], matches, pm, tree, cfg, focus)
    if later is not None:
        with timer.stage("levels_wait"):
            more = later.result()
        per_level += more[0]
        level_stats.update(more[1])
        times.update(more[2])
    stats.update(level_stats)
    for name, seconds in times.items():
        timer.add(name, seconds)
    chosen_v = integrate_levels([r["valid"] for r in per_level], tuple(cfg.levels))
    chosen_v = prefer_coarser(chosen_v, per_level, tuple(cfg.levels), src.ds.xyz,
                              src.neighbours, tree, tgt.ds.xyz, tgt.normals,
                              cfg.fine.inlier_factor * voxel)
    nv = len(src.ds)
    # the chosen motion of every voxel and what supports it (the keys of a level's result)
    vox = no_motions(nv)
    for k, lev in enumerate(cfg.levels):
        sel = chosen_v == lev
        _copy(vox, per_level[k], sel)
    if cfg.fine.local_selection and src.neighbours.shape[1]:
        with timer.stage("local_selection"):
            chosen_v, vox, stats["local_selection_changed"] = select_locally(
                src.ds.xyz, src.neighbours, chosen_v, vox, tree, tgt.ds.xyz, tgt.normals,
                cfg.fine.inlier_factor * voxel, cfg.fine.max_rmse_ratio,
                LOCAL_SELECTION_ROUNDS, voxel)
    eligible = None
    if cfg.fine.unexplained_patches and len(src.kp) and len(tgt.kp):
        with timer.stage("unexplained"):
            r = unexplained_pass(src, tgt, chosen_v > 0, vox["R"], vox["t"], pm, tree, cfg,
                                 rng, stats, focus, (s_local, t_local))
            _adopt(chosen_v, vox, r, ((chosen_v == 0) | r["refit"]) & r["valid"])
            eligible = r["component"]
    if eligible is not None and cfg.fine.fill_radius > 0:
        with timer.stage("fill"):
            chosen_v, vox = fill_components(src, tgt, chosen_v, vox, eligible, tree, cfg, rng,
                                            stats)
    if eligible is not None:
        with timer.stage("unexplained"):
            part = split_components(src, tgt, r["context"], chosen_v > 0,
                                    (s_local, t_local), tree, cfg, rng,
                                    stats, focus)
            if part is not None:
                _adopt(chosen_v, vox, part, (chosen_v == 0) & part["valid"])
    # what nothing else explains takes a level's degenerate motion (finest level first):
    # the surface fixes its normal component, its covariance shows the free directions
    degenerate = np.zeros(nv, bool)
    for k, lev in enumerate(cfg.levels):
        sel = (chosen_v == 0) & per_level[k].get("degenerate", np.zeros(nv, bool))
        degenerate |= sel
        _copy(vox, per_level[k], sel)
        chosen_v[sel] = lev
        stats[f"level{lev}"]["degenerate_voxels"] = int(sel.sum())
    # what is still left takes a level's least translation of its patch voxel by voxel,
    # where the voxel's window fits it (the patch as a whole failed): never less than M3C2
    with timer.stage("local_least"):
        pick = local_least(src.ds.xyz, src.neighbours, chosen_v, vox["R"], vox["t"],
                           [r.get("least") for r in per_level], tree, tgt.ds.xyz, tgt.normals,
                           cfg.fine.inlier_factor * voxel, cfg.fine.max_rmse_ratio, rng)
        offset = int(vox["patch"].max()) + 1          # motions apart from the patches'
        for k, lev in enumerate(cfg.levels):
            sel = pick == k
            if not sel.any():
                continue
            _copy(vox, per_level[k]["least"], sel)
            vox["patch"][sel] += offset
            chosen_v[sel] = lev
            degenerate |= sel
            stats[f"level{lev}"]["local_least_voxels"] = int(sel.sum())
    # every original point takes the motion of its voxel
    pv = src.ds.point_voxel
    chosen = chosen_v[pv]
    disp = apply(vox["R"], vox["t"], pv, s_local) - s_local
    disp[chosen == 0] = np.nan
    patch = np.where(chosen > 0, vox["patch"][pv], -1)
    with timer.stage("uncertainty"):
        cov, normal, nd, nvar = _uncertainty(src, tgt, chosen_v, vox, pv, s_local, disp, tree,
                                             cfg, stats, _anchors(per_level, cfg.levels),
                                             degenerate[pv] & (chosen > 0),
                                             [(r["R"], r["t"], r["valid"]) for r in per_level])
    chosen[~np.isfinite(disp).all(axis=1)] = 0          # no determined direction: none
    on = chosen > 0
    progress("tile done", 1.0)
    stats["estimated_points"] = int(on.sum())
    return TileEstimate(disp, chosen.astype(np.uint8), np.where(on, patch, -1),
                        np.where(on, vox["madd"][pv], np.nan),
                        np.where(on, vox["rmse"][pv], np.nan), np.where(on, vox["frac"][pv], 0.0),
                        (vox["anchored"][pv] & on).astype(np.uint8), cov, normal, nd, nvar,
                        degenerate[pv] & on, res, stats)


def _generator(seed: int, skip: int) -> np.random.Generator:
    """``np.random.default_rng(seed)`` after ``skip`` uniform draws (one step each)."""
    bits = np.random.PCG64(seed)
    bits.advance(skip)
    return np.random.Generator(bits)


def _levels(src, tgt, plan: list[tuple[int, int]], matches: PointMatches, pm: TileMatches,
            tree: cKDTree | None, cfg: RunConfig, focus: np.ndarray | None
            ) -> tuple[list[dict], dict, dict]:
    """One motion per patch of each level of ``plan`` (level, draws before it): the
    results, their statistics and their wall times (``tree``: the target voxels' KD-tree,
    built here if None)."""
    tree = cKDTree(tgt.ds.xyz) if tree is None else tree
    out, stats, timer = [], {}, Timer()
    for lev, skip in plan:
        rng = _generator(cfg.seed, skip)
        with timer.stage(f"level{lev}"):
            out.append(estimate_level(src, tgt, src.levels[lev - 1], tgt.levels[lev - 1],
                                      f"level{lev}", matches, pm, tree, cfg, rng, stats,
                                      focus))
    return out, stats, timer.stages


def _copy(vox: dict, result: dict, sel: np.ndarray) -> None:
    """The ``sel`` voxels take ``result``'s motion and what supports it (in place)."""
    for f in VOXEL_FIELDS:
        vox[f][sel] = result[f][sel]


def _adopt(chosen_v: np.ndarray, vox: dict, result: dict, sel: np.ndarray) -> None:
    """The ``sel`` voxels take ``result``'s motions (in place), their patch ids apart from
    those already given, at level 1 (finer than any level's patches)."""
    offset = int(vox["patch"].max()) + 1
    _copy(vox, result, sel)
    vox["patch"][sel] += offset
    chosen_v[sel] = 1


def _anchors(per_level: list[dict], levels) -> tuple[np.ndarray, ...] | None:
    """The anchors that hold the levels' anchored motions: source and target points, level
    and patch of their motion, and the covariance their images' poses leave in them."""
    parts = [(r["anchors"], lev) for r, lev in zip(per_level, levels) if "anchors" in r]
    if not parts:
        return None
    return (np.concatenate([a[0] for a, _ in parts]), np.concatenate([a[1] for a, _ in parts]),
            np.concatenate([np.full(len(a[2]), lev) for a, lev in parts]),
            np.concatenate([a[2] for a, _ in parts]), np.concatenate([a[3] for a, _ in parts]))


def _uncertainty(src, tgt, chosen_v: np.ndarray, vox: dict, pv: np.ndarray,
                 s_local: np.ndarray, disp: np.ndarray, tree: cKDTree, cfg: RunConfig,
                 stats: dict, anchors: tuple[np.ndarray, ...] | None = None,
                 degenerate: np.ndarray | None = None,
                 levels: list | None = None) -> tuple[np.ndarray, ...]:
    """Per point: the vector's covariance (N, 6), the normal, the normal distance and its
    variance (see :mod:`.uncertainty`); ``disp`` of the ``degenerate`` points (least
    translations) loses its components along their free directions, in place."""
    v = src.ds.size
    keys = motion_key(np.r_[chosen_v, anchors[2] if anchors else []].astype(np.int64),
                      np.r_[vox["patch"], anchors[3] if anchors else []].astype(np.int64))
    motion = np.where(chosen_v > 0, keys[:len(chosen_v)], -1)
    held = (anchors[0], anchors[1], keys[len(chosen_v):], anchors[4]) if anchors else None
    mc = MotionCovariance(src.ds.xyz, src.neighbours, motion, vox["R"], vox["t"], tree,
                          tgt.ds.xyz, tgt.normals, cfg.fine.inlier_factor * v, held)
    # per point (row by row: on two threads where two cores are free)
    full = by_rows(mc.at, pv, s_local, vox["R"][pv], vox["t"][pv])
    if levels:
        full += by_rows(partial(disagreement, motions=levels), s_local, s_local + disp, pv)
    has = np.isfinite(disp).all(axis=1)
    scatter = np.zeros((len(chosen_v), 3, 3))
    est_v = np.flatnonzero(chosen_v > 0)
    scatter[est_v] = by_rows(partial(local_scatter, src.normals, src.neighbours), est_v)
    scatter[vox["anchored"] & (chosen_v > 0)] = np.eye(3)    # the images fix the rest
    sd = np.where(mc.group >= 0, mc.residual_sd[np.maximum(mc.group, 0)], np.nan)
    # the fit alone speaks for the normal component (of the vector and of a least
    # translation); a direction that the neighbourhood leaves free is free for the vector
    fit = by_rows(calibrated, full, scatter[pv], sd[pv], disp)
    normal = src.normals[pv]
    nvar = np.full(len(pv), np.nan)
    nvar[has] = np.einsum("ni,nij,nj->n", normal[has], fit[has], normal[has])
    least = degenerate is not None and bool(degenerate.any())
    if least:
        n = src.normals[pv[degenerate]].astype(np.float64)
        n /= np.linalg.norm(n, axis=1, keepdims=True)      # exactly: I - n nᵀ stays PSD
        # a slip along what the fit leaves free reaches the point's normal where the point
        # tilts from the patch; no slip is larger than the maximum displacement
        lam, U = by_rows(np.linalg.eigh, fit[degenerate])
        var = np.einsum("nk,nk->n", np.minimum(lam, cfg.max_displacement ** 2),
                        np.einsum("ni,nik->nk", n, U) ** 2)
    loose = np.flatnonzero(mc.loose.any(axis=(1, 2))[pv])
    fit[loose] = by_rows(calibrated, full[loose] + mc.free_at(pv[loose]), scatter[pv[loose]],
                         sd[pv[loose]], disp[loose])
    full = fit
    if least:
        # a least translation is a distance along the point's normal, and only that: it
        # starts from no motion and never searched along the surface, so a shift along it
        # beyond the relief's reach goes unseen (the development scenes: its in-plane parts
        # were more often wrong than right); where even that is undetermined, the rank-0
        # rule below removes it
        along = np.einsum("ni,nj->nij", n, n)
        full[degenerate] = var[:, None, None] * along + FREE_VARIANCE * (np.eye(3) - along)
        disp[degenerate] = np.einsum("nij,nj->ni", along, disp[degenerate])
    # a vector that determines no direction at all is no vector (contracts.md: rank 0)
    some = np.flatnonzero(has & (np.diagonal(full, axis1=1, axis2=2).min(axis=1)
                                 >= DETERMINED_LIMIT))
    none = some[by_rows(np.linalg.eigvalsh, full[some])[:, 0] >= DETERMINED_LIMIT]
    disp[none], full[none] = np.nan, np.nan
    has[none] = False
    cov = packed_covariance(full)
    # the vector's normal component where the vector determines it (within a voxel), else
    # the M3C2-like cylinder: a vector free along the surface says little about the normal
    # of a point whose normal leans into the free directions
    use_vector = has & (nvar <= v * v)
    cyl = np.zeros(len(chosen_v), bool)
    cyl[pv[~use_vector]] = True
    free = np.flatnonzero(cyl)
    axis = src.normals.copy()
    axis[free] = cylinder_normals(src.ds.xyz, free, v)
    cd, cv = cylinder_distance(src.ds.xyz, axis, free, cKDTree(src.ds.xyz), tree,
                               tgt.ds.xyz, tgt.normals, v, cfg.max_displacement)
    vd, vv = np.full(len(chosen_v), np.nan), np.full(len(chosen_v), np.nan)
    vd[free], vv[free] = cd, cv
    # where the cylinder finds no surface, a vector still answers with its own normal
    # component, however loosely it determines it: never less than M3C2
    use_vector |= has & ~np.isfinite(vd[pv])
    nd = np.where(use_vector, np.einsum("ij,ij->i", np.nan_to_num(disp), normal), vd[pv])
    normal = np.where(use_vector[:, None], normal, axis[pv])
    nvar = np.where(use_vector, nvar, vv[pv])
    stats["uncertainty"] = {"motions": int(len(mc.ids)),
                            "inflation_median": float(np.median(mc.inflation))
                            if len(mc.ids) else None,
                            "normal_only_voxels": int(np.isfinite(cd).sum())}
    return cov, normal, nd, nvar
