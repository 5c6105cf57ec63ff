"""The uncertainty stage: motion covariances, local determinability, normal distances."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dvf_geo.dimensions import FREE_VARIANCE, significance, uncertainty_dimensions, within_95
from dvf_geo.engine.fine import icp
from dvf_geo.engine.normal_distance import cylinder_distance, cylinder_normals
from dvf_geo.engine.partition import local_planes
from dvf_geo.engine.uncertainty import (
    MotionCovariance,
    calibrated,
    local_scatter,
    round_trip,
)


def _surface(kind: str, n: int = 40, step: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Grid points of a plane, a ridge (varies along x only) or a bumpy surface, and their
    exact unit normals."""
    u, v = np.meshgrid(np.arange(n) * step, np.arange(n) * step, indexing="ij")
    u, v = u.ravel(), v.ravel()
    a, w = 0.5, 1.3
    if kind == "plane":
        z, gx, gy = 0 * u, 0 * u, 0 * u
    elif kind == "ridge":
        z, gx, gy = a * np.sin(w * u), a * w * np.cos(w * u), 0 * u
    else:
        z = a * np.sin(w * u) * np.cos(w * v)
        gx, gy = a * w * np.cos(w * u) * np.cos(w * v), -a * w * np.sin(w * u) * np.sin(w * v)
    nrm = np.column_stack([-gx, -gy, np.ones_like(u)])
    return np.column_stack([u, v, z]), nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def _covariance(kind: str, noise: float = 0.0, rng=None):
    xyz, nrm = _surface(kind)
    tgt = xyz + (0 if rng is None else rng.normal(0, noise, xyz.shape) * nrm)
    n = len(xyz)
    motion = np.zeros(n, np.int64)
    R, t = np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3))
    if rng is not None:       # the fit to this noise draw (point-to-plane ICP from the truth)
        R1, t1, _, _ = icp(xyz, np.zeros(n, np.int64), R[:1], t[:1], cKDTree(tgt), tgt, 10,
                           0.5, 0.5, nrm)
        R, t = np.repeat(R1, n, 0), np.repeat(t1, n, 0)
    nb = cKDTree(xyz).query(xyz, k=9)[1][:, 1:]
    mc = MotionCovariance(xyz, nb, motion, R, t, cKDTree(tgt), tgt, nrm, 0.5)
    c = xyz.mean(axis=0)
    return mc, mc.at(np.arange(n), xyz, R, t), R[0] @ c + t[0] - c


@pytest.mark.parametrize("kind, rank", [("plane", 1), ("ridge", 2), ("bumps", 3)])
def test_free_directions_show_in_the_rank(kind, rank):
    _, cov, _ = _covariance(kind, 0.01, np.random.default_rng(1))
    lam = np.linalg.eigvalsh(cov)
    assert ((lam < 1e4).sum(1) == rank).all()
    assert (lam[:, -1] >= FREE_VARIANCE if rank < 3 else lam[:, -1] < 1.0).all()


def test_covariance_matches_the_spread_of_refits():
    """The covariance of the displacement at the centroid agrees with the scatter of the
    fits over independent noise draws (within the sampling error of 40 draws)."""
    rng = np.random.default_rng(2)
    fits, covs = [], []
    for _ in range(40):
        mc, cov, dc = _covariance("bumps", 0.02, rng)
        fits.append(dc)
        covs.append(mc.theta[0][3:, 3:])
    spread = np.cov(np.array(fits).T)
    model = np.mean(covs, axis=0)
    ratio = np.trace(spread) / np.trace(model)
    assert 0.5 < ratio < 2.0, ratio


def test_rotations_reach_farther_points_more():
    mc, cov, _ = _covariance("bumps", 0.02, np.random.default_rng(3))
    xyz, _ = _surface("bumps")
    far = np.linalg.norm(xyz - mc.centre[0], axis=1)
    tr = np.trace(cov, axis1=1, axis2=2)
    assert tr[far > np.percentile(far, 90)].mean() > 1.5 * tr[far < np.percentile(far, 10)].mean()


def test_a_motion_that_fits_no_better_than_another_covers_it():
    """Two patches of one still surface: one given the right motion (none), one a wrong lift
    of 0.3 m. The wrong one's own residuals cannot see that no motion fits better; the
    alternatives can: its covariance spans the lift, so the truth is inside its 95 % region
    and the lift is not significant. The right one gains nothing from the wrong motion."""
    rng = np.random.default_rng(4)
    xyz, nrm = _surface("bumps")
    tgt = xyz + rng.normal(0, 0.01, xyz.shape) * nrm
    n = len(xyz)
    motion = (xyz[:, 0] >= 4.0).astype(np.int64)          # 0: the wrong patch, 1: the right
    R, t = np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3))
    t[motion == 0] = [0.0, 0.0, 0.3]
    nb = cKDTree(xyz).query(xyz, k=9)[1][:, 1:]
    mc = MotionCovariance(xyz, nb, motion, R, t, cKDTree(tgt), tgt, nrm, 0.5)
    cov = mc.at(np.arange(n), xyz, R, t)
    wrong, right = motion == 0, motion == 1
    assert np.isfinite(mc.alt_t[0]).all(axis=1).sum() >= 1   # no motion is plausible for 0
    assert (cov[wrong, 2, 2] >= 0.5 * 0.3 ** 2).all()
    assert within_95(-t[wrong], cov[wrong]).all()
    _, _, sig = significance(t[wrong], cov[wrong])
    assert not sig.any()
    assert (cov[right, 2, 2] < 0.01 ** 2).all()


def test_a_flat_neighbourhood_frees_the_in_plane_directions():
    cov = np.tile(np.diag([1e-4, 1e-4, 1e-4]), (2, 1, 1))
    flat = np.tile(np.diag([0.0, 0.0, 1.0]), (1, 1, 1))
    rough = np.tile(np.diag([0.1, 0.1, 0.8]), (1, 1, 1))
    out = calibrated(cov, np.concatenate([flat, rough]), np.full(2, 0.01), np.zeros((2, 3)))
    assert (np.linalg.eigvalsh(out[0]) >= FREE_VARIANCE).sum() == 2
    assert (np.linalg.eigvalsh(out[1]) < 1.0).all()
    normals = np.tile([0.0, 0.0, 1.0], (5, 1))
    nb = np.tile(np.arange(5), (5, 1))
    assert np.allclose(local_scatter(normals, nb, np.arange(5))[0], np.diag([0, 0, 1.0]))


def test_significance_tests_only_the_determined_directions():
    cov = np.tile(np.diag([1e-4, 1e-4, FREE_VARIANCE]), (3, 1, 1))
    d = np.array([[0.05, 0.0, 0.0],      # 5 sigma along a determined axis
                  [0.0, 0.0, 50.0],      # only along the free axis
                  [0.01, 0.0, 0.0]])     # 1 sigma
    rank, lod, sig = significance(d, cov)
    assert rank.tolist() == [2, 2, 2] and sig.tolist() == [1, 0, 0]
    assert lod[0] == pytest.approx(np.sqrt(5.991465 * 1e-4))


def test_registration_error_is_added_in_quadrature():
    d = np.array([[0.1, 0.0, 0.0], [np.nan, np.nan, np.nan]])
    cov6 = np.array([[1e-4, 0, 0, 1e-4, 0, 1e-4], [np.nan] * 6])
    normal = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    a = uncertainty_dimensions(d, cov6, normal, np.array([0.0, 0.2]), np.array([1e-4, 4e-4]))
    b = uncertainty_dimensions(d, cov6, normal, np.array([0.0, 0.2]), np.array([1e-4, 4e-4]),
                               registration_error=0.02)
    assert b["DVFCovXX"][0] == pytest.approx(1e-4 + 4e-4) and np.isnan(b["DVFCovXX"][1])
    assert b["DVFNormalLoD95"][1] == pytest.approx(1.96 * np.sqrt(8e-4), rel=1e-6)
    assert a["DVFSignificant"][0] == 1 and b["DVFSignificant"][0] == 1
    assert a["DVFRank"].tolist() == [3, 0]


def test_cylinder_distance_of_a_plane_shifted_along_its_normal():
    rng = np.random.default_rng(4)
    xyz, nrm = _surface("plane", 30, 0.3)
    xyz = xyz + rng.normal(0, 0.01, xyz.shape) * nrm
    tgt = xyz + [0.05, -0.08, 0.3] + rng.normal(0, 0.01, xyz.shape) * nrm
    which = np.arange(len(xyz))
    d, var = cylinder_distance(xyz, nrm, which, cKDTree(xyz), cKDTree(tgt), tgt, nrm, 0.3, 5.0)
    inner = np.all((xyz[:, :2] > 2) & (xyz[:, :2] < 7), axis=1)
    assert np.allclose(d[inner], 0.3, atol=0.02)
    assert (np.sqrt(var[inner]) < 0.02).all() and (var[inner] > 0).all()
    d, _ = cylinder_distance(xyz, nrm, which, cKDTree(xyz), cKDTree(tgt), tgt, nrm, 0.3, 0.1)
    assert np.isnan(d).all()          # the target beyond reach: no answer


def test_cylinder_distance_finds_the_surface_along_the_normal_beside_a_nearer_one():
    # the target straight above lies 6 m along the normal; a nearer piece lies beside it
    # (a hole or an occlusion about the normal): M3C2's long cylinder answers, so must we
    xyz, nrm = _surface("plane", 30, 0.3)
    centre = np.flatnonzero(np.all(np.isclose(xyz[:, :2], 4.5), axis=1))
    above = xyz[np.linalg.norm(xyz[:, :2] - 4.5, axis=1) < 1.0] + [0.0, 0.0, 6.0]
    beside = xyz[xyz[:, 0] > 6.5] + [0.0, 0.0, 0.2]
    tgt = np.vstack([above, beside])
    tn = np.tile([0.0, 0.0, 1.0], (len(tgt), 1))
    d, var = cylinder_distance(xyz, nrm, centre, cKDTree(xyz), cKDTree(tgt), tgt, tn, 0.3, 8.0)
    assert d[0] == pytest.approx(6.0, abs=1e-6) and var[0] >= 0
    d, _ = cylinder_distance(xyz, nrm, centre, cKDTree(xyz), cKDTree(tgt), tgt, tn, 0.3, 4.0)
    assert np.isnan(d[0])             # the surface along the normal is beyond reach


def test_cylinder_normals_follow_the_surface_not_its_roughness():
    rng = np.random.default_rng(7)
    xy = rng.uniform(0.0, 12.0, (20_000, 2))
    z = 0.2 * xy[:, 0] + rng.normal(0.0, 0.03, len(xy))          # rough, tilted plane
    xyz = np.column_stack([xy, z])
    which = np.flatnonzero(np.all((xy > 3) & (xy < 9), axis=1))
    true = np.array([-0.2, 0.0, 1.0]) / np.hypot(0.2, 1.0)
    coarse = cylinder_normals(xyz, which, 0.1)
    fine = local_planes(xyz[which], 20, support=xyz)[1]       # the engine's own scale
    angle = [np.degrees(np.arccos(np.clip(n @ true, -1, 1))) for n in (coarse, fine)]
    assert (coarse[:, 2] > 0).all()
    assert np.median(angle[0]) < 0.5 * np.median(angle[1]) and np.median(angle[0]) < 2.0



def test_round_trip_closes_for_a_consistent_pair_only():
    pts = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
    d = np.tile([0.0, 0.0, 0.5], (5, 1))
    cov = np.tile(np.eye(3) * 1e-4, (5, 1, 1))
    back_pts = pts + d
    good = round_trip(pts, d, cov, back_pts, -d, cov, 0.2)
    bad = round_trip(pts, d, cov, back_pts, -d + [0.1, 0, 0], cov, 0.2)
    none = round_trip(pts, d, cov, back_pts + 5.0, -d, cov, 0.2)
    assert good.tolist() == [1] * 5 and bad.tolist() == [0] * 5 and none.tolist() == [0] * 5


def test_smooth_ground_gets_degenerate_vectors_not_refusals():
    """A smooth tilted meadow (2 mm roughness) lifted 4 cm along z: no patch is distinctive,
    yet every part gets a vector (its least translation) whose free in-plane directions
    show in the rank, and whose normal component is the lift's."""
    from dvf_geo.config import RunConfig
    from dvf_geo.dimensions import largest_sigma, uncertainty_dimensions
    from dvf_geo.engine.tile import estimate_tile

    rng = np.random.default_rng(3)

    def sample(n):
        xy = rng.uniform(0, 24, (n, 2))
        z = 0.3 * xy[:, 1] + 0.2 * np.sin(xy[:, 0] / 7.0) + rng.normal(0, 0.002, n)
        return np.column_stack([xy, z])

    src, tgt = sample(40_000), sample(40_000) + [0.0, 0.0, 0.04]
    est = estimate_tile(src, tgt, RunConfig(max_displacement=1.0))
    assert sum(est.stats[f"level{k}"].get("valid_patches", 0) for k in (1, 2, 3)) < 5
    has = est.level > 0
    assert has.mean() > 0.9 and est.degenerate[has].mean() > 0.9
    unc = uncertainty_dimensions(est.displacement, est.covariance, est.normal,
                                 est.normal_distance, est.normal_variance, 0.0)
    deg = has & est.degenerate
    assert np.median(unc["DVFRank"][deg]) < 3
    # a vector is written only where it determines a direction (contracts.md: rank 0, none)
    assert np.all(unc["DVFRank"][has] > 0)
    assert np.all(np.isnan(est.displacement[~has])) and np.all(est.patch[~has] == -1)
    assert (largest_sigma(unc)[deg] > 1.0).mean() > 0.9        # the free directions
    dn = np.einsum("ij,ij->i", est.displacement[deg], est.normal[deg])
    assert np.median(np.abs(dn - 0.04 * est.normal[deg, 2])) < 0.005
    assert np.median(np.linalg.norm(est.displacement[deg], axis=1)) < 0.06   # no drift


def test_image_anchors_fix_the_in_plane_directions_of_a_flat_patch():
    """A plane's fit leaves its in-plane directions free; the anchors (lifted image matches)
    of its motion fix them, with a variance from the anchors' own residuals; no motion, which
    the plane fits as well but the anchors do not, is not a plausible alternative."""
    rng = np.random.default_rng(5)
    xyz, nrm = _surface("plane")
    n = len(xyz)
    shift = np.array([0.3, 0.2, 0.0])
    tgt = xyz + shift + rng.normal(0, 0.005, xyz.shape) * nrm
    motion = np.zeros(n, np.int64)
    R, t = np.tile(np.eye(3), (n, 1, 1)), np.tile(shift, (n, 1))
    nb = cKDTree(xyz).query(xyz, k=9)[1][:, 1:]
    args = (xyz, nb, motion, R, t, cKDTree(tgt), tgt, nrm, 0.5)
    free = MotionCovariance(*args).at(np.arange(n), xyz, R, t)
    p = xyz[rng.choice(n, 40, replace=False)]
    q = p + shift + rng.normal(0, 0.02, p.shape)
    exact = np.zeros((40, 3, 3))
    held = MotionCovariance(*args, (p, q, np.zeros(40, np.int64), exact))
    cov = held.at(np.arange(n), xyz, R, t)
    assert (np.linalg.eigvalsh(free)[:, -1] >= FREE_VARIANCE).all()
    lam = np.linalg.eigvalsh(cov)
    assert (lam[:, -1] < 1e-2).all()                       # all three directions determined
    # about the anchors' own spread (2 cm per axis): they share their images' pose errors,
    # so 40 of them do not know the motion 40 times better than one
    sx = np.sqrt(cov[:, 0, 0])
    assert 0.01 < np.median(sx) < 0.05
    # what the measured pose offset leaves uncertain (here 10 cm along x on the surface)
    # adds to the in-plane variance; the normal direction keeps what the plane gives it
    pose = np.zeros((40, 3, 3))
    pose[:, 0, 0] = 0.1 ** 2
    wide = MotionCovariance(*args, (p, q, np.zeros(40, np.int64), pose)).at(
        np.arange(n), xyz, R, t)
    sd = np.sqrt(np.median(wide, axis=0).diagonal())
    sd0 = np.sqrt(np.median(cov, axis=0).diagonal())
    assert sd[0] > 0.1
    np.testing.assert_allclose(sd[1:], sd0[1:], rtol=0.15)   # y: less of the rotations' grip


def test_the_alternatives_reach_widens_where_the_voxels_lie_sparser():
    """Voxels twice and three times sparser than the tile's typical spacing test their
    alternatives with a two and three times wider truncation; the typical ones keep it."""
    from dvf_geo.engine.sampling import local_reach

    parts = []
    for x0, step, n in ((0.0, 0.2, 60), (20.0, 0.4, 12), (40.0, 0.6, 10)):
        u, v = np.meshgrid(x0 + np.arange(n) * step, np.arange(n) * step, indexing="ij")
        parts.append(np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)]))
    xyz = np.vstack(parts)
    nb = cKDTree(xyz).query(xyz, k=9)[1][:, 1:]
    reach = local_reach(xyz, nb, 0.3)
    dense, mid, sparse = reach[:3600], reach[3600:3744], reach[3744:]
    np.testing.assert_allclose(np.median(dense), 0.3)
    np.testing.assert_allclose(np.median(mid), 0.6)
    np.testing.assert_allclose(np.median(sparse), 0.9)
    assert reach.min() >= 0.3
    np.testing.assert_array_equal(local_reach(xyz, nb[:, :0], 0.3), 0.3)


def test_the_spacing_and_the_scatter_equal_their_plain_formulas():
    """The median of three neighbour distances gives exactly what ``np.median`` gives,
    the mean n nᵀ by matrix products what one einsum over all neighbours gives (ties, a
    missing neighbour, float32 normals)."""
    from dvf_geo.engine.sampling import local_reach

    rng = np.random.default_rng(5)
    xyz = np.round(rng.random((400, 3)) * 5, 1)             # many equal distances
    nb = cKDTree(xyz).query(xyz, k=6)[1][:, 1:]
    nb[::9, 2] = len(xyz)                                    # none there
    d = np.linalg.norm(xyz[np.clip(nb[:, :3], 0, len(xyz) - 1)] - xyz[:, None], axis=2)
    spacing = np.median(d, axis=1)
    expected = 0.3 * np.maximum(spacing / np.median(spacing), 1.0)
    np.testing.assert_array_equal(local_reach(xyz, nb, 0.3), expected)
    for dtype in (np.float64, np.float32):
        normals = rng.normal(size=(400, 3)).astype(dtype)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        some = np.arange(0, 400, 3)
        ids = np.column_stack([some, nb[some]])
        ids = np.where(ids < len(normals), ids, some[:, None])
        plain = np.einsum("pki,pkj->pij", normals[ids], normals[ids]) / ids.shape[1]
        got = local_scatter(normals, nb, some)
        assert got.dtype == plain.dtype
        np.testing.assert_allclose(got, plain, rtol=0, atol=4 * np.finfo(dtype).eps)


def test_a_smooth_part_of_a_rough_patch_leaves_the_in_plane_directions_free():
    """One motion over a bumpy half and a flat half: the bumps fix the whole motion, but the
    flat half's own neighbourhood verifies no shift along it, so its points keep only the
    normal direction; the bumpy half stays fully determined."""
    xyz, nrm = _surface("bumps", n=60)
    flat = xyz[:, 0] >= 6.0
    xyz[flat, 2], nrm[flat] = 0.0, [0.0, 0.0, 1.0]
    rng = np.random.default_rng(6)
    tgt = xyz + rng.normal(0, 0.005, xyz.shape) * nrm
    n = len(xyz)
    R, t = np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3))
    nb = cKDTree(xyz).query(xyz, k=9)[1][:, 1:]
    mc = MotionCovariance(xyz, nb, np.zeros(n, np.int64), R, t, cKDTree(tgt), tgt, nrm, 0.5)
    cov = mc.at(np.arange(n), xyz, R, t) + mc.free_at(np.arange(n))
    rank = (np.linalg.eigvalsh(cov) < 1e4).sum(1)
    inner = xyz[:, 0] >= 7.0                        # away from the bumps' edge
    assert (rank[inner] == 1).mean() > 0.85          # a window's noise may still exclude
    assert (rank[inner] < 3).mean() > 0.99
    assert (rank[xyz[:, 0] < 5.0] == 3).mean() > 0.95

