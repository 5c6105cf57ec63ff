"""Coarse matching from 2D: image matches lifted to 3D and patch matches by votes.

Each predicted crop pair (:func:`dvf_geo.engine.views.crop_pairs`) is matched by the image
matcher; each pixel match is lifted to a source and a target point: the nearest visible
projected point within a pixel threshold, then the point where the pixel's ray meets that
point's tangent plane (sub-voxel, unlike the nearest point alone). Matches longer than
the maximum displacement are dropped. A source patch's 2D patch match is the target patch
that most of its lifted matches land in, with a minimum number of votes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from ..camera import pixel_to_ray, project
from ..config import RunConfig
from ..dimensions import CHI2_95
from .views import CropPair, ImageSet, View, crop_pairs, select_images

if TYPE_CHECKING:
    from .epoch import Epoch


@dataclass
class LiftedMatches:
    """Image matches lifted to 3D (indices of the voxelised clouds and surface points)."""

    src: np.ndarray    # (M,) source voxel
    tgt: np.ndarray    # (M,) target voxel
    p: np.ndarray      # (M, 3) source surface point (local frame)
    q: np.ndarray      # (M, 3) target surface point
    score: np.ndarray  # (M,) matcher confidence
    #: (M, 3, 3) covariance (m²) that the image pair's pose offset, as measured, leaves in
    #: ``q``: shared by the pair's matches (None: zero, the poses taken as exact)
    pose: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.pose is None:
            self.pose = np.zeros((len(self.src), 3, 3))

    def __len__(self) -> int:
        return len(self.src)

    def subset(self, keep: np.ndarray) -> LiftedMatches:
        """The matches selected by a mask or index array."""
        return LiftedMatches(*(getattr(self, f)[keep] for f in _FIELDS))

    @classmethod
    def empty(cls) -> LiftedMatches:
        e = np.zeros(0, np.int64)
        return cls(e, e, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))


_FIELDS = ("src", "tgt", "p", "q", "score", "pose")


class _Lifter:
    """Nearest visible projected point of a view, and the surface point of a pixel."""

    def __init__(self, view: View, xyz: np.ndarray, normals: np.ndarray, voxel: float):
        self.view, self.xyz, self.normals, self.voxel = view, xyz, normals, voxel
        self.idx = np.flatnonzero(view.visible)
        self.tree = cKDTree(view.uv[self.idx]) if len(self.idx) else None

    def __call__(self, uv: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
        """(index or -1, surface point) of each pixel."""
        out = np.full(len(uv), -1, np.int64)
        X = np.full((len(uv), 3), np.nan)
        if self.tree is None or len(uv) == 0:
            return out, X
        d, j = self.tree.query(uv, k=1, distance_upper_bound=threshold)
        ok = np.isfinite(d)
        i = self.idx[j[ok]]
        out[ok] = i
        p = self.xyz[i]
        hit, dn = self._plane_hit(uv[ok], i)
        good = (np.abs(dn) > 0.2) & np.isfinite(hit).all(axis=1) \
            & (np.linalg.norm(hit - p, axis=1) <= 2.0 * self.voxel)
        X[ok] = np.where(good[:, None], hit, p)
        return out, X

    def _plane_hit(self, uv: np.ndarray, i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where each pixel's ray meets the tangent plane of point ``i``, and the cosine
        between the ray and the plane's normal."""
        p, n = self.xyz[i], self.normals[i]
        c, r = pixel_to_ray(uv, self.view.camera, self.view.pose)
        dn = np.einsum("ij,ij->i", r, n)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.einsum("ij,ij->i", p - c, n) / dn
        return c + s[:, None] * r, dn

    def jacobian(self, uv: np.ndarray, i: np.ndarray) -> np.ndarray:
        """(M, 3, 2): how far the surface point of each pixel moves per pixel along u and
        v, on the tangent plane of its point ``i`` (the ground sampling of the view there;
        a ray that grazes the plane is taken at 0.2 of its normal, as the lift does)."""
        if len(uv) == 0:
            return np.zeros((0, 3, 2))
        hit, dn = self._plane_hit(uv, i)
        cols = [self._plane_hit(uv + e, i)[0] - hit for e in np.eye(2)]
        J = np.stack(cols, axis=-1) * np.minimum(1.0, np.abs(dn) / 0.2)[:, None, None]
        return np.where(np.isfinite(J), J, 0.0)


#: Resamples of the bootstrap that gives a pose offset's uncertainty.
BOOTSTRAP = 200
#: The most times a pose offset is measured again from the pixels it corrects.
POSE_ROUNDS = 4


def _crop(img: np.ndarray, win: tuple[int, int, int, int]) -> np.ndarray:
    x0, y0, x1, y1 = win
    return img[y0:y1, x0:x1]


@dataclass
class PoseOffset:
    """The systematic pixel offset of a target image relative to its source image (a
    small turn of either camera shifts the whole image), and its (2, 2) covariance (a
    bootstrap of its robust fit)."""

    shift: np.ndarray
    cov: np.ndarray

    def summary(self) -> dict:
        """For run.json: the offset and its standard errors."""
        return {"shift_px": np.round(self.shift, 2).tolist(),
                "shift_sd_px": np.round(np.sqrt(np.diag(self.cov)), 2).tolist()}


def _robust_offset(d: np.ndarray, rounds: int = 3) -> np.ndarray:
    """The mean of the offsets ``d`` (..., M, 2) within 3 robust standard deviations of it
    (..., 2)."""
    shift = np.median(d, axis=-2)
    for _ in range(rounds):
        r = np.linalg.norm(d - shift[..., None, :], axis=-1)
        keep = r <= 3.0 * 1.4826 * np.maximum(np.median(r, axis=-1, keepdims=True), 1e-9)
        shift = np.sum(d * keep[..., None], axis=-2) / keep.sum(axis=-1)[..., None]
    return shift


def _pose_offset(P: np.ndarray, Q: np.ndarray, uv_t: np.ndarray, view: View, geo: "_Geometry",
                 rng: np.random.Generator, max_samples: int = 1500) -> PoseOffset | None:
    """Systematic pixel offset of a target image relative to its source image.

    Camera poses off by a few pixels shift every lifted point along the surface, which
    biases the lifted motion the same way across an image pair. The geometry measures
    it: around each lifted source point, a small ICP of the source surface onto the
    target (started at the lifted motion) gives the motion the shapes agree on; where the
    surface is distinct (not flat), the target pixel of that motion differs from the
    matched pixel by the offset (:class:`PoseOffset`, from at most ``max_samples`` of the
    matches); None where fewer than 20 lifted points lie on distinct surface (the offset
    cannot be measured).
    """
    from .fine import ambiguity, apply, icp

    if len(P) < 20:
        return None
    sub = rng.choice(len(P), min(len(P), max_samples), replace=False)
    k = min(32, len(geo.src_xyz))
    _, nb = geo.src_tree.query(P[sub], k=k)
    m, v = len(sub), geo.voxel
    pts, grp = geo.src_xyz[nb].reshape(-1, 3), np.repeat(np.arange(m), k)
    R, t, frac, _ = icp(pts, grp, np.tile(np.eye(3), (m, 1, 1)), Q[sub] - P[sub], geo.tgt_tree,
                        geo.tgt_xyz, 8, 2.5 * v, 1.5 * v, geo.tgt_normals)
    amb = ambiguity(pts, grp, geo.src_normals[nb].reshape(-1, 3), R, t, geo.tgt_tree,
                    geo.tgt_xyz, geo.tgt_normals, 1.5 * v, 1.5 * v)
    good = (frac >= 0.7) & (amb >= 2.0)
    uv_geo = project(apply(R, t, np.arange(m), P[sub]), view.camera, view.pose).uv
    d = uv_t[sub] - uv_geo
    d = d[good & np.isfinite(d).all(axis=1)]
    if len(d) < 20:
        return None
    boot = _robust_offset(d[rng.integers(0, len(d), (BOOTSTRAP, len(d)))])
    return PoseOffset(_robust_offset(d), np.cov(boot, rowvar=False))


def _measure_pose(P: np.ndarray, uv_t: np.ndarray, i: np.ndarray, j: np.ndarray,
                  Q: np.ndarray, lift_t: _Lifter, view: View, geo: "_Geometry",
                  pixel_threshold: float, rng: np.random.Generator
                  ) -> tuple[PoseOffset | None, np.ndarray, np.ndarray]:
    """The target image's :class:`PoseOffset`, and the target points lifted with it.

    The short ICP that measures the offset (:func:`_pose_offset`) slides only part of the
    way along a surface that is distinct but not sharp, so one measurement falls short of
    the offset; it is measured again from the pixels it corrects while what is left lies
    outside its own 95 % region (at most :data:`POSE_ROUNDS` times). The last round's
    bootstrap is the uncertainty of the sum."""
    total = None
    for _ in range(POSE_ROUNDS):
        ok = (i >= 0) & (j >= 0)
        uv_c = uv_t if total is None else uv_t - total.shift
        step = _pose_offset(P[ok], Q[ok], uv_c[ok], view, geo, rng)
        if step is None:
            return total, j, Q
        if total is not None:
            if step.shift @ np.linalg.pinv(step.cov) @ step.shift <= CHI2_95[2]:
                return PoseOffset(total.shift, step.cov), j, Q
            step = PoseOffset(total.shift + step.shift, step.cov)
        total = step
        j, Q = lift_t(uv_t - total.shift, pixel_threshold)
    return total, j, Q


@dataclass
class _Geometry:
    """The tile's voxels, normals and trees both sides."""

    src_xyz: np.ndarray
    src_normals: np.ndarray
    tgt_xyz: np.ndarray
    tgt_normals: np.ndarray
    tgt_tree: cKDTree
    voxel: float

    def __post_init__(self) -> None:
        self.src_tree = cKDTree(self.src_xyz)


def lifted_matches(pairs: list[CropPair], src_images: ImageSet, tgt_images: ImageSet,
                   matcher, src_xyz: np.ndarray, src_normals: np.ndarray,
                   tgt_xyz: np.ndarray, tgt_normals: np.ndarray, tgt_tree: cKDTree,
                   voxel: float, pixel_threshold: float, max_displacement: float,
                   correct_poses: bool = True, consistency: float = 1.0,
                   seed: int = 0) -> tuple[LiftedMatches, dict]:
    """Match every crop pair and lift the pixel matches to 3D.

    Parameters
    ----------
    pairs
        Crop pairs to match.
    src_images, tgt_images
        The epochs' images.
    matcher
        An image matcher (:class:`dvf_geo.matchers.ImageMatcher`).
    src_xyz, src_normals, tgt_xyz, tgt_normals, tgt_tree
        Voxel positions and unit normals of the tile (the views' points), the target's
        KD-tree.
    voxel
        Voxel size (m).
    pixel_threshold
        Largest pixel distance between a match and the projected point it lifts to.
    max_displacement
        Longest kept 3D match (m).
    correct_poses
        Measure and remove each image pair's systematic offset (see :func:`_pose_offset`).
    consistency
        Keep the matches whose motion is within this many voxels of their neighbours'
        (see :func:`consistent`); 0: keep all.
    seed
        Random seed (sampling of the offset measurement).

    Returns
    -------
    (LiftedMatches, stats)
        The matches and counts (pixel matches, lifted, kept, pixel offsets) for run.json.
    """
    geo = _Geometry(src_xyz, src_normals, tgt_xyz, tgt_normals, tgt_tree, voxel)
    rng = np.random.default_rng(seed)
    lifters: dict = {}

    def lifter(view, xyz, normals):
        key = (id(xyz), view.image_id)
        if key not in lifters:
            lifters[key] = _Lifter(view, xyz, normals, voxel)
        return lifters[key]

    by_images: dict = {}          # pixel matches per (source image, target image)
    n_pix = 0
    for pr in pairs:
        m = matcher.match(_crop(src_images.image(pr.source.image_id), pr.source_window),
                          _crop(tgt_images.image(pr.target.image_id), pr.target_window),
                          ("source", str(src_images.folder), pr.source.image_id,
                           pr.source_window),
                          ("target", str(tgt_images.folder), pr.target.image_id,
                           pr.target_window))
        if len(m) == 0:
            continue
        n_pix += len(m)
        entry = by_images.setdefault((pr.source.image_id, pr.target.image_id),
                                     (pr.source, pr.target, [], [], []))
        entry[2].append(m.xy0 + np.array(pr.source_window[:2], np.float64))
        entry[3].append(m.xy1 + np.array(pr.target_window[:2], np.float64))
        entry[4].append(m.score)
    parts, n_lift, offsets = [], 0, {}
    for sv, tv, uv_s, uv_t, score in by_images.values():
        uv_s, uv_t, score = np.vstack(uv_s), np.vstack(uv_t), np.concatenate(score)
        lift_t = lifter(tv, tgt_xyz, tgt_normals)
        i, P = lifter(sv, src_xyz, src_normals)(uv_s, pixel_threshold)
        j, Q = lift_t(uv_t, pixel_threshold)
        ok = (i >= 0) & (j >= 0)
        pose = None
        if correct_poses:
            measured, j, Q = _measure_pose(P, uv_t, i, j, Q, lift_t, tv, geo, pixel_threshold,
                                           rng)
            offsets[f"{sv.name}->{tv.name}"] = None if measured is None else measured.summary()
            if measured is None:
                # an unmeasured offset of a few pixels shifts all of the pair's lifted
                # motions alike, and they would anchor flat ground with it: not used
                continue
            ok = (i >= 0) & (j >= 0)
            J = np.zeros((len(j), 3, 2))
            J[ok] = lift_t.jacobian(uv_t[ok] - measured.shift, j[ok])
            pose = J @ measured.cov @ J.transpose(0, 2, 1)
        n_lift += int(ok.sum())
        ok &= np.linalg.norm(Q - P, axis=1) <= max_displacement
        parts.append(LiftedMatches(i, j, P, Q, score, pose).subset(ok))
    stats = {"crop_pairs": len(pairs), "pixel_matches": n_pix, "lifted": n_lift,
             "pose_offsets": offsets}
    if not parts:
        stats["kept"] = 0
        return LiftedMatches.empty(), stats
    lm = LiftedMatches(*(np.concatenate([getattr(x, f) for x in parts]) for f in _FIELDS))
    if consistency > 0:
        keep = consistent(lm, consistency * voxel)
        lm = lm.subset(keep)
    stats["kept"] = len(lm)
    return lm, stats


def consistent(lm: LiftedMatches, tolerance: float, k: int = 8) -> np.ndarray:
    """Lifted matches whose motion agrees with that of their neighbours.

    A wrong image match moves its point somewhere no neighbour goes; ground moves
    coherently. Each match is compared with the component-wise median motion of its ``k``
    nearest matches (by source position); it is kept within ``tolerance`` (m), or when it
    has fewer than 3 neighbours to compare with.
    """
    n = len(lm)
    if n < 4:
        return np.ones(n, bool)
    kk = min(k + 1, n)
    _, nb = cKDTree(lm.p).query(lm.p, k=kk)
    d = lm.q - lm.p
    med = np.median(d[nb[:, 1:]], axis=1)
    return np.linalg.norm(d - med, axis=1) <= tolerance


def patch_votes(src_lab: np.ndarray, tgt_lab: np.ndarray, lm: LiftedMatches,
                min_votes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per source patch, the target patch most of its lifted matches land in.

    Returns
    -------
    (source patch, target patch, votes)
        One row per source patch with at least ``min_votes`` votes for its winner.
    """
    ps, pt = src_lab[lm.src], tgt_lab[lm.tgt]
    ok = (ps >= 0) & (pt >= 0)
    nt = int(tgt_lab.max()) + 1
    if not ok.any() or nt <= 0:
        e = np.zeros(0, np.int64)
        return e, e, e
    key, cnt = np.unique(ps[ok] * nt + pt[ok], return_counts=True)
    s, t = key // nt, key % nt
    order = np.lexsort((-cnt, s))               # per source patch, most votes first
    first = np.r_[True, s[order][1:] != s[order][:-1]]
    win = order[first]
    keep = cnt[win] >= min_votes
    return s[win][keep], t[win][keep], cnt[win][keep]


@dataclass
class Imagery:
    """What the 2D side needs: both epochs' images and the image matcher."""

    source: ImageSet
    target: ImageSet
    matcher: object


def tile_image_matches(src: Epoch, tgt: Epoch, imagery: Imagery, origin: np.ndarray,
                       tree: cKDTree, cfg: RunConfig) -> tuple[LiftedMatches, dict]:
    """Select the tile's images, pair their crops and lift the image matches."""
    ic, v = cfg.images, src.ds.size
    sv = select_images(src.ds.xyz, imagery.source, origin, v, ic.per_tile)
    tv = select_images(tgt.ds.xyz, imagery.target, origin, v, ic.per_tile)
    stats = {"source_images": [x.name for x in sv], "target_images": [x.name for x in tv]}
    if not sv or not tv:
        stats["fallback"] = "no image of an epoch sees the tile: 3D matches only"
        return LiftedMatches.empty(), stats
    pairs = crop_pairs(sv, tv, src.ds.xyz, ic.crop_size)
    lm, st = lifted_matches(pairs, imagery.source, imagery.target, imagery.matcher, src.ds.xyz,
                            src.normals, tgt.ds.xyz, tgt.normals, tree, v,
                            ic.pixel_threshold, cfg.max_displacement, ic.correct_poses,
                            ic.consistency, cfg.seed)
    return lm, stats | st
