"""The M3C2-like distance along the source surface's normal, where no vector answers it.

A short cylinder about the normal of each source voxel, centred on the source side at the
voxel and on the target side on the target surface nearest along the normal: the distance
is the difference of the mean positions along the axis of both sides' voxels in it, its
variance both means' variances and the spread that the two sides' difference in tilt makes
across the cylinder. The axis is the surface's normal at the cylinder's scale. A vector's
own normal component answers instead wherever the vector fixes it (``tile``).
``docs/uncertainty.md``, "The normal distance", states the rules and their figures.
"""

from __future__ import annotations

from functools import partial

import numpy as np
from scipy.spatial import cKDTree

from ..parallel import by_rows
from .partition import local_planes
from .sampling import voxel_downsample

#: Cylinder of the M3C2-like normal distance, in voxels: radius and half-length.
CYLINDER_RADIUS, CYLINDER_HALF_LENGTH = 2.5, 5.0
_CYLINDER_VOXELS = 32          # nearest voxels searched for each cylinder
_MIN_CYLINDER_VOXELS = 2
_NORMAL_VOXELS = 24            # coarse voxels of the cylinder's normal


def _cylinder_side(x: np.ndarray, axes: np.ndarray, shift: np.ndarray, tree: cKDTree,
                   pts: np.ndarray, r: float, h: float, limit: float = np.inf,
                   chunk: int = 32_768):
    """One side of the cylinders about ``x`` along ``axes[:, 0]`` (centred ``shift`` along
    it, no farther than ``limit`` from ``x``): the voxels' mean position along the axis,
    the variance of that mean, their count and the side's slope along the two tangents
    ``axes[:, 1:]``."""
    mean, var, cnt = np.full(len(x), np.nan), np.full(len(x), np.nan), np.zeros(len(x), int)
    slope = np.full((len(x), 2), np.nan)
    k = min(_CYLINDER_VOXELS, len(pts))
    for s in range(0, len(x), chunk):
        sl = slice(s, s + chunk)
        c = x[sl] + shift[sl, None] * axes[sl, 0].astype(np.float64)
        dd, idx = tree.query(c, k=k, distance_upper_bound=np.hypot(r, h), workers=-1)
        dd, idx = dd.reshape(len(c), -1), idx.reshape(len(c), -1)
        found = np.isfinite(dd)
        rel = (pts[np.where(found, idx, 0)] - x[sl, None, :]).astype(np.float32)
        local = rel @ axes[sl].transpose(0, 2, 1)           # along, tangent 1, tangent 2
        along = local[:, :, 0]
        inside = found & (local[:, :, 1] ** 2 + local[:, :, 2] ** 2 <= r * r) \
            & (np.abs(along - shift[sl, None]) <= h) & (np.abs(along) <= limit)
        n_in = inside.sum(1)
        w = inside.astype(np.float32)
        with np.errstate(invalid="ignore", divide="ignore"):
            centre = (w[:, None, :] @ local)[:, 0] / n_in[:, None]
            dev = (local - centre[:, None, :]) * w[:, :, None]
            mean[sl], cnt[sl] = centre[:, 0], n_in
            var[sl] = np.sum(dev[:, :, 0] ** 2, axis=1) / (n_in - 1) / n_in
            slope[sl] = (dev[:, None, :, 0] @ dev[:, :, 1:])[:, 0] \
                / np.sum(dev[:, :, 1:] ** 2, axis=1)
    return mean, var, cnt, slope


def cylinder_normals(xyz: np.ndarray, which: np.ndarray, voxel: float) -> np.ndarray:
    """The source surface's unit normal (+z) at ``xyz[which]`` at the cylinder's scale.

    The plane of the :data:`_NORMAL_VOXELS` nearest voxels of a grid twice as coarse (a
    radius of about twice the cylinder's): M3C2's normal scale is twice its projection
    scale (normal radius 10, cylinder radius 5 resolutions). A normal tilted by θ from the
    mean surface turns a slip D along it into D sin θ along the normal, which the cylinder
    does not see: the cylinder's axis wants the surface that slides, not its roughness.
    """
    if len(which) == 0:
        return np.zeros((0, 3))
    coarse = voxel_downsample(xyz, 2.0 * voxel).xyz
    if len(coarse) < 3:
        return np.tile([0.0, 0.0, 1.0], (len(which), 1))
    return local_planes(xyz[which], _NORMAL_VOXELS, support=coarse)[1]


def _cylinder_axes(n: np.ndarray) -> np.ndarray:
    """(N, 3, 3) float32 frames: the axis ``n`` and two tangents."""
    helper = np.where(np.abs(n[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return np.stack([n, t1, np.cross(n, t1)], axis=1).astype(np.float32)


def _along_axis(x: np.ndarray, axes: np.ndarray, tree: cKDTree, pts: np.ndarray, r: float,
                h: float, reach: float) -> tuple[np.ndarray, ...]:
    """The target side of the first cylinder along the axis (both ways, nearest first,
    cylinders of half-length ``h`` end to end up to ``reach``) that holds 2 voxels: M3C2's
    cylinder, which runs the whole search length, without mixing surfaces."""
    steps = np.arange(0.0, reach + h, 2.0 * h)          # the last one reaches ``reach``
    shifts = np.r_[steps, -steps[1:]]
    order = np.argsort(np.abs(shifts), kind="stable")
    shifts = shifts[order]
    m = len(x)
    side = by_rows(partial(_cylinder_side, tree=tree, pts=pts, r=r, h=h, limit=reach),
                   np.tile(x, (len(shifts), 1)), np.tile(axes, (len(shifts), 1, 1)),
                   np.repeat(shifts, m))
    # the first cylinder that holds enough; where none does, the first (too few: no answer)
    first = np.argmax(side[2].reshape(len(shifts), m) >= _MIN_CYLINDER_VOXELS, axis=0)
    pick = first * m + np.arange(m)
    return tuple(v[pick] for v in side)


def cylinder_distance(xyz: np.ndarray, normals: np.ndarray, which: np.ndarray,
                      src_tree: cKDTree, tree: cKDTree, tgt: np.ndarray,
                      tgt_normals: np.ndarray, voxel: float, reach: float,
                      widen: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """M3C2-like distance along each voxel's normal ``normals[which]``, and its variance.

    The cylinder (radius :data:`CYLINDER_RADIUS` voxels, half-length
    :data:`CYLINDER_HALF_LENGTH`) is centred at the voxel on the source side and on the
    target surface nearest along the normal (found from the nearest target voxel within
    ``reach``); the distance is the difference of the mean positions along the normal of
    both sides' voxels in it, its variance the sum of both means' variances and of the
    spread that the two sides' difference in tilt makes across the cylinder. Where a
    side has fewer than 2 voxels in it, a cylinder twice as wide and long is tried
    (``widen``), and then the first such cylinder along the normal within ``reach`` (where
    the nearest target voxel lies beside the normal, not on it: a hole, an occlusion); NaN
    where the target is out of reach or that fails too.
    """
    dist, var = np.full(len(which), np.nan), np.full(len(which), np.nan)
    if len(which) == 0 or len(tgt) == 0:
        return dist, var
    x, n = xyz[which], normals[which]
    d0, j = tree.query(x, k=1, distance_upper_bound=reach, workers=-1)
    reached = np.isfinite(d0)
    jj = np.where(reached, j, 0)
    nq = tgt_normals[jj]
    cosang = np.einsum("ij,ij->i", n, nq)
    off = tgt[jj] - x
    # where the nearest target voxel's tangent plane meets the normal line
    s0 = np.where(np.abs(cosang) > 0.3, np.einsum("ij,ij->i", off, nq)
                  / np.where(np.abs(cosang) > 0.3, cosang, 1.0),
                  np.einsum("ij,ij->i", off, n))
    s0 = np.clip(s0, -reach, reach)
    r, h = CYLINDER_RADIUS * voxel, CYLINDER_HALF_LENGTH * voxel
    axes = _cylinder_axes(n)
    # row by row: on two threads where two cores are free
    source = by_rows(partial(_cylinder_side, tree=src_tree, pts=xyz, r=r, h=h), x, axes,
                     np.zeros(len(x)))
    target = by_rows(partial(_cylinder_side, tree=tree, pts=tgt, r=r, h=h), x, axes, s0)
    if not widen:                 # the last try: the first target surface along the axis
        lost = np.flatnonzero(reached & (target[2] < _MIN_CYLINDER_VOXELS))
        if len(lost):
            far = _along_axis(x[lost], axes[lost], tree, tgt, r, h, reach)
            for side, v in zip(target, far):
                side[lost] = v
    (ms, vs, cs, gs), (mt, vt, ct, gt) = source, target
    ok = reached & (cs >= _MIN_CYLINDER_VOXELS) & (ct >= _MIN_CYLINDER_VOXELS)
    # surfaces that are not parallel within the cylinder are apart by different amounts
    # across it: their tilt difference over the radius counts as a uniform error
    shape = np.nan_to_num(np.sum((gt - gs) ** 2, axis=1)) * r * r / 3.0
    dist[ok] = (mt - ms)[ok]
    var[ok] = (vs + vt + shape)[ok]
    redo = np.flatnonzero(reached & ~ok)
    if widen and len(redo):
        dist[redo], var[redo] = cylinder_distance(xyz, normals, which[redo], src_tree, tree, tgt,
                                                  tgt_normals, 2.0 * voxel, reach, False)
    return dist, var
