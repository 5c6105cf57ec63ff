"""The passes after the levels: what no level's motion explains, registered anew.

Source voxels without a fitting estimate and target voxels that no estimated source voxel
explains are cut into connected components (:mod:`.residual`), matched and fitted like a
level's patches (:mod:`.levels`) and registered as rigid objects from many start rotations
(:mod:`.objects`); component voxels still without an estimate finally try the motions
estimated around them (:func:`.integrate.fill_motions`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..config import RunConfig
from .coarse3d import PointMatches, feature_matches
from .epoch import Epoch, TileMatches
from .fine import AMBIGUITY_FLOOR, ambiguity, apply, rotation_angle
from .groups import heavy_labels
from .integrate import fill_motions, motion_key, reference_residual, window_residual
from .levels import estimate_level
from .objects import adopt_object_motions, give_object_motions, register_components, within_extent
from .residual import components, unexplained_target

#: Unexplained voxels at most this many voxels apart belong to one component.
RESIDUAL_EDGE = 2.0


def unexplained_pass(src: Epoch, tgt: Epoch, estimated: np.ndarray, R: np.ndarray,
                     t: np.ndarray, pm: TileMatches, tree: cKDTree, cfg: RunConfig,
                     rng: np.random.Generator, stats: dict, focus: np.ndarray | None,
                     points: tuple) -> dict:
    """Motions of the patches cut from what the levels leave unexplained.

    Source voxels without an estimate (or whose estimate hardly meets the target, or
    turns by more than ``refit_rotation_deg``) and target voxels that no moved, estimated
    source voxel explains are grouped into connected components, matched by point
    descriptors among themselves and fitted like a level's patches (see
    :mod:`dvf_geo.engine.residual`), and registered as rigid objects from many start rotations
    (:mod:`dvf_geo.engine.objects`); a voxel takes whichever of the two motions fits it better,
    and one that fits neither takes its object's within the extent that verifies it.
    ``points`` holds both epochs' original points (local frame).
    """
    v, fc = src.ds.size, cfg.fine
    edge, inl = RESIDUAL_EDGE * v, fc.inlier_factor * v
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
                              cfg.max_displacement, cfg.coarse, cfg.seed)
    matches = PointMatches(ks[i], kt[j], c)
    lifted = pm.lifted.subset(lab_s[pm.lifted.src] >= 0) if len(pm.lifted) else None
    sub = TileMatches(src, tgt, matches, lifted)
    out, taken, unfit = _fit_components(src, tgt, lab_s, lab_t, "unexplained", points, matches,
                                        sub, tree, cfg, rng, stats, focus, limit)
    out["refit"] = refit
    out["component"] = lab_s >= 0
    out["context"] = (lab_s, lab_t, matches, sub, limit)
    stats["unexplained"].update({"source_voxels": int((lab_s >= 0).sum()),
                                 "target_voxels": int((lab_t >= 0).sum()),
                                 "point_matches": len(matches),
                                 "object_voxels": len(taken),
                                 "refit_voxels": int(refit.sum()),
                                 "refused_voxels": unfit})
    return out


def _fit_components(src: Epoch, tgt: Epoch, lab_s: np.ndarray, lab_t: np.ndarray, name: str,
                    points: tuple, matches: PointMatches, sub: TileMatches, tree: cKDTree,
                    cfg: RunConfig, rng: np.random.Generator, stats: dict,
                    focus: np.ndarray | None, limit: float) -> tuple[dict, np.ndarray, int]:
    """Fit the components ``lab_s`` (against ``lab_t``) like a level's patches and as objects.

    Returns the per-voxel result (valid only where a voxel's window fits its motion within
    ``limit``), the voxels that took an object motion and the number of voxels refused.
    """
    fc = cfg.fine
    args = (src.ds.xyz, src.neighbours)
    tgt_args = (tree, tgt.ds.xyz, tgt.normals, fc.inlier_factor * src.ds.size)
    out = estimate_level(src, tgt, lab_s, lab_t, name, matches, sub, tree, cfg, rng, stats,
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
    return out, taken, int(unfit.sum())


#: The partition level along which components that no single motion explains are cut.
SPLIT_LEVEL = 2


def cut_along(labels: np.ndarray, patches: np.ndarray, weights: np.ndarray,
              min_weight: float) -> np.ndarray:
    """Consecutive labels of the (component, patch) pieces of the labelled voxels; pieces
    outside any patch or lighter than ``min_weight`` original points are -1."""
    out = np.full(len(labels), -1, np.int64)
    sel = np.flatnonzero((labels >= 0) & (patches >= 0))
    if len(sel):
        out[sel] = heavy_labels(labels[sel] * (int(patches.max()) + 1) + patches[sel],
                                weights[sel], min_weight)
    return out


def split_components(src: Epoch, tgt: Epoch, context: tuple, explained: np.ndarray,
                     points: tuple, tree: cKDTree, cfg: RunConfig, rng: np.random.Generator,
                     stats: dict, focus: np.ndarray | None) -> dict | None:
    """Motions for the component voxels that nothing explains after the unexplained pass
    and the fill (a boulder joined to the moving ground around it: one component, no
    single rigid motion): the components are cut along the partition's patches in both
    epochs and the pieces fitted like the components (:func:`_fit_components`), a piece's
    motion kept where it is distinct and supported by point matches (:func:`_keep_verified`).

    ``context`` is the unexplained pass's ``out["context"]``, ``explained`` (V,) the voxels
    that have an estimate. Returns the pieces' per-voxel result (None: no piece).
    """
    lab_s, lab_t, matches, sub, limit = context
    min_w = cfg.partition.min_patch_points
    cut = cut_along(np.where(explained, -1, lab_s), src.levels[SPLIT_LEVEL - 1],
                    src.ds.counts, min_w)
    # a piece with fewer point matches than a kept motion needs is not fitted at all
    keep = np.flatnonzero(cut >= 0)
    at = cut[matches.src]
    held = np.bincount(at[at >= 0], minlength=int(cut.max()) + 1)
    keep = keep[held[cut[keep]] >= MIN_SUPPORT]
    if len(keep) == 0:
        return None
    pieces = np.full(len(cut), -1, np.int64)
    pieces[keep] = heavy_labels(cut[keep], src.ds.counts[keep], min_w)
    pieces_t = cut_along(lab_t, tgt.levels[SPLIT_LEVEL - 1], tgt.ds.counts, min_w)
    part, _, _ = _fit_components(src, tgt, pieces, pieces_t, "unexplained_split", points,
                                 matches, sub, tree, cfg, rng, stats, focus, limit)
    _keep_verified(src, tgt, part, matches, tree, cfg)
    stats["unexplained"]["split_voxels"] = int(part["valid"].sum())
    return part


#: Point matches a piece's motion must agree with (as a RANSAC motion of the levels).
MIN_SUPPORT = 3


def _keep_verified(src: Epoch, tgt: Epoch, part: dict, matches: PointMatches, tree: cKDTree,
                   cfg: RunConfig) -> None:
    """Drop (in place) the pieces' motions that are not distinct or not supported.

    A piece of smooth ground fits a shifted motion as well as its own, and a many-start
    registration can land it on other ground of the same shape: the voxels that took a
    motion keep it only where it is distinct (the levels' test, on those voxels) and agrees
    with at least :data:`MIN_SUPPORT` of their point matches.
    """
    got = np.flatnonzero(part["valid"])
    if len(got) == 0:
        return
    fc, v = cfg.fine, src.ds.size
    _, first, group = np.unique(np.column_stack([part["t"][got], part["R"][got, 0]]), axis=0,
                                return_index=True, return_inverse=True)
    group = group.ravel()                      # one group per distinct motion
    amb = ambiguity(src.ds.xyz[got], group, src.normals[got], part["R"][got[first]],
                    part["t"][got[first]], tree, tgt.ds.xyz, tgt.normals,
                    fc.ambiguity_shift * v, fc.inlier_factor * v, AMBIGUITY_FLOOR * v)
    slot = np.full(len(part["valid"]), -1)
    slot[got] = group
    on = slot[matches.src] >= 0
    vs, vt = matches.src[on], matches.tgt[on]
    agree = np.linalg.norm(apply(part["R"], part["t"], vs, src.ds.xyz[vs]) - tgt.ds.xyz[vt],
                           axis=1) <= fc.ransac_threshold_factor * v
    support = np.bincount(slot[vs], agree, minlength=len(first))
    part["valid"][got[(amb[group] < fc.min_distinctiveness)
                      | (support[group] < MIN_SUPPORT)]] = False


def _objects(src: Epoch, tgt: Epoch, lab_s: np.ndarray, lab_t: np.ndarray, points: tuple,
             matches: PointMatches, out: dict, resid: np.ndarray, args: tuple, tgt_args: tuple,
             cfg: RunConfig, rng: np.random.Generator) -> tuple:
    """Give component voxels the many-start object motion where it fits them better.

    Updates ``out`` and the voxels' window residuals ``resid`` in place; returns the
    object motions (None where there are none) and the voxels that took them (see
    :func:`dvf_geo.engine.objects.adopt_object_motions`).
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


def fill_components(src: Epoch, tgt: Epoch, chosen_v: np.ndarray, vox: dict,
                    eligible: np.ndarray, tree: cKDTree, cfg: RunConfig,
                    rng: np.random.Generator, stats: dict):
    """Unexplained voxels still without an estimate try the motions of the estimated
    voxels within ``fill_radius`` (see :func:`dvf_geo.engine.integrate.fill_motions`)."""
    fc = cfg.fine
    est = chosen_v > 0
    take = fill_motions(src.ds.xyz, src.neighbours, vox["R"], vox["t"],
                        motion_key(chosen_v, vox["patch"]), est,
                        eligible & ~est, tree, tgt.ds.xyz, tgt.normals,
                        fc.inlier_factor * src.ds.size, fc.fill_radius, fc.max_rmse_ratio, rng)
    stats["unexplained"]["filled_voxels"] = int((take != np.arange(len(take))).sum())
    return chosen_v[take], {f: a[take] for f, a in vox.items()}
