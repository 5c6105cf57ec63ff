"""Many-start registration of small rigid objects (boulders)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from dvf_geo.config import ConfigError, FineConfig, RunConfig, validate
from dvf_geo.engine.integrate import window_residual
from dvf_geo.engine.objects import (
    component_pairs,
    register_objects,
    rotation_grid,
    vote_translations,
    within_extent,
)
from dvf_geo.engine.partition import local_planes


def _rock(rng: np.random.Generator, n: int = 600) -> np.ndarray:
    """Points on a bumpy, flattened ball of radius ~2 m."""
    v = rng.standard_normal((n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    bump = 0.15 * np.sin(3 * v[:, 0] + 1.0) * np.cos(2 * v[:, 1]) + 0.1 * np.sin(4 * v[:, 2])
    return v * (2.0 * (1 + bump))[:, None] * [1.0, 0.9, 0.7]


def test_rotation_grid_holds_identity_and_stays_within_the_largest_turn():
    R = rotation_grid(10.0, 35.0)
    angles = np.rad2deg(np.linalg.norm(Rotation.from_matrix(R).as_rotvec(), axis=1))
    assert angles.max() <= 35.0 + 1e-6
    assert np.isclose(angles, 0).sum() == 1
    assert len(R) == 179
    assert len(rotation_grid(10.0, 0.0)) == 1


def test_component_pairs_respect_distance_and_size():
    cs = np.array([[0.0, 0, 0], [20.0, 0, 0]])
    ct = np.array([[3.0, 0, 0], [5.0, 0, 0], [1.0, 0, 0], [40.0, 0, 0]])
    ps, pt = component_pairs(cs, np.array([100.0, 100.0]), ct,
                             np.array([100.0, 120.0, 1000.0, 100.0]), 10.0, 3.0, 3)
    assert sorted(zip(ps.tolist(), pt.tolist())) == [(0, 0), (0, 1)]   # 2 too big, 3 far


def test_vote_translations_find_the_translation_of_the_right_turn():
    rng = np.random.default_rng(1)
    R = rotation_grid(10.0, 20.0)
    true_h = 7
    p = rng.uniform(-2, 2, (40, 3))
    q = p @ R[true_h].T + [2.0, -1.0, 0.5]
    q[:12] = rng.uniform(-4, 4, (12, 3))                   # 30 % wrong matches
    lab = np.zeros(40, np.int64)
    t, votes = vote_translations(np.array([0]), np.array([0]), R, p, q, lab, lab, 0.1, 32, rng)
    assert votes.shape == (1, len(R))
    assert np.argmax(votes[0]) == true_h
    np.testing.assert_allclose(t[0, true_h], [2.0, -1.0, 0.5], atol=1e-9)


def test_register_objects_recovers_a_turned_rock_beside_ground():
    """A rock turned by 22 degrees and moved 2.5 m, its source component holding ground."""
    rng = np.random.default_rng(3)
    rock = _rock(rng)
    ground = np.column_stack([rng.uniform(-3, 3, (250, 2)), np.full(250, -1.3)])
    R0 = Rotation.from_rotvec(np.deg2rad([12.0, -15.0, 10.0])).as_matrix()
    t0 = np.array([2.5, -0.8, -0.4])
    rock2 = _rock(np.random.default_rng(4))          # other points of the same rock
    src = np.vstack([rock, ground])
    tgt = rock2 @ R0.T + t0
    lab_s = np.zeros(len(src), np.int64)
    lab_t = np.zeros(len(tgt), np.int64)
    out = register_objects(src, lab_s, tgt, lab_t, 0.15, 10.0, rotation_grid(10.0, 35.0),
                           np.random.default_rng(0))
    assert out.found[0]
    moved = rock @ out.R[0].T + out.t[0]
    err = np.linalg.norm(moved - (rock @ R0.T + t0), axis=1)
    assert np.median(err) < 0.15
    assert 0.5 < out.inliers[0] <= 1.0 and out.rmse[0] < 0.15


@pytest.mark.parametrize("ring", [0.0, 2.0])
def test_register_objects_recovers_a_partly_buried_rock_beside_explained_ground(ring):
    """A rock buried to 0.3 of its height tilts by 24 degrees and moves 3 m: faces go under
    the ground and others come out; the target ground around it is in no component."""
    rng = np.random.default_rng(0)
    rock = _rock(rng, 1500)
    rock2 = _rock(np.random.default_rng(100), 1500)
    R0 = Rotation.from_rotvec(np.deg2rad([24.0, 0.0, 5.0])).as_matrix()
    t0 = np.array([0.0, -3.0, 0.0])
    src = rock[rock[:, 2] > -0.63] + [0, 0, 0.63]
    tgt = rock2 @ R0.T + [0, 0, 0.63] + t0
    tgt = tgt[tgt[:, 2] > 0]
    ground = np.column_stack([rng.uniform(-5, 5, (2000, 2)) + [0, -1.5], np.zeros(2000)])
    ground = ground[np.linalg.norm(ground[:, :2] - t0[:2], axis=1) > 1.6]
    lab_t = np.r_[np.zeros(len(tgt), np.int64), np.full(len(ground), -1)]
    out = register_objects(src, np.zeros(len(src), np.int64), np.vstack([tgt, ground]),
                           lab_t, 0.15, 10.0, rotation_grid(15.0, 35.0),
                           np.random.default_rng(0), score_ring=ring)
    truth = (src - [0, 0, 0.63]) @ R0.T + [0, 0, 0.63] + t0
    moved = src @ out.R[0].T + out.t[0]
    assert np.median(np.linalg.norm(moved - truth, axis=1)) < 0.03


def test_tight_final_correspondences_keep_a_partly_seen_rock_where_wide_ones_pull_it():
    """Each epoch sees other faces of the rock: with 1.5-resolution correspondences the
    faces seen only once find false partners and pull the motion off."""
    rock = _rock(np.random.default_rng(0), 400)
    rock2 = _rock(np.random.default_rng(50), 400)
    R0 = Rotation.from_rotvec(np.deg2rad([25.0, 0.0, 5.0])).as_matrix()
    t0 = np.array([0.0, -3.0, 0.0])
    src = rock[rock[:, 0] > -0.8]
    tgt = rock2 @ R0.T + t0
    tgt = tgt[(tgt - t0)[:, 0] > -0.2]
    err = {}
    for fd in (1.5, 0.75):
        out = register_objects(src, np.zeros(len(src), np.int64), tgt,
                               np.zeros(len(tgt), np.int64), 0.3, 10.0, R0[None],
                               np.random.default_rng(0), fine_distance=fd)
        moved = src @ out.R[0].T + out.t[0]
        err[fd] = np.median(np.linalg.norm(moved - (src @ R0.T + t0), axis=1))
    assert err[0.75] < 0.02 < 0.04 < err[1.5]


def test_point_to_plane_steps_end_within_millimetres_where_point_to_point_stays_off():
    """Two different samplings of one rock: point pairs are never the same surface point."""
    rock = _rock(np.random.default_rng(5), 2000)
    rock2 = _rock(np.random.default_rng(6), 2000)
    R0 = Rotation.from_rotvec(np.deg2rad([12.0, -15.0, 10.0])).as_matrix()
    t0 = np.array([2.5, -0.8, -0.4])
    lab = np.zeros(2000, np.int64)
    err = {}
    for plane in (0, 4):
        out = register_objects(rock, lab, rock2 @ R0.T + t0, lab, 0.15, 10.0,
                               rotation_grid(10.0, 35.0), np.random.default_rng(0),
                               plane_iterations=plane)
        moved = rock @ out.R[0].T + out.t[0]
        err[plane] = np.median(np.linalg.norm(moved - (rock @ R0.T + t0), axis=1))
    assert err[4] < 0.01 < 0.02 < err[0]


def test_local_plane_normals_of_a_plane_and_a_sphere():
    rng = np.random.default_rng(2)
    plane = np.column_stack([rng.uniform(-1, 1, (300, 2)), np.zeros(300)])
    n = local_planes(plane, 12, tree=cKDTree(plane))[1]
    np.testing.assert_allclose(np.abs(n[:, 2]), 1.0, atol=1e-9)
    ball = rng.standard_normal((3000, 3))
    ball /= np.linalg.norm(ball, axis=1, keepdims=True)
    n = local_planes(ball, 12, tree=cKDTree(ball))[1]
    assert np.median(np.abs(np.einsum("ij,ij->i", n, ball))) > 0.99


def test_trimmed_window_residual_ignores_the_worst_points():
    xyz = np.column_stack([np.arange(9.0), np.zeros(9), np.zeros(9)])
    nbr = np.tile(np.arange(1, 9), (9, 1))
    tgt = xyz[:7]                       # the last two points have no target any more
    normals = np.tile([0.0, 0.0, 1.0], (7, 1))
    args = (xyz, nbr, np.array([0]), np.eye(3)[None], np.zeros((1, 3)), cKDTree(tgt), tgt,
            normals, 0.5)
    assert np.isclose(window_residual(*args), 2 * 0.5 / 9)
    assert window_residual(*args, trim=2) == 0.0


def test_within_extent_keeps_the_unverified_faces_of_an_object_not_what_lies_beyond():
    rng = np.random.default_rng(4)
    ball = rng.standard_normal((60, 3))
    ball /= np.linalg.norm(ball, axis=1, keepdims=True)
    far = np.array([[3.0, 0, 0], [0, -2.5, 0]])         # ground beyond the object's extent
    xyz = np.vstack([ball, 0.5 * ball[:5], far, ball[:5] + 20.0])
    lab = np.r_[np.zeros(67, np.int64), np.ones(5, np.int64)]
    fits = np.r_[np.ones(40, bool), np.zeros(32, bool)]   # 20 + 5 inner + 2 far unverified
    fits[67] = True                                        # component 1: 1 fitting voxel only
    taken = np.arange(72)
    out, _ = within_extent(lab, xyz, fits, taken, 1.0)
    assert out[:40].all() and out[60:65].all() and not out[65:67].any()
    assert out[40:60].mean() > 0.5                         # most of the unverified faces
    assert not out[68:].any()                              # too few verified voxels
    np.testing.assert_array_equal(within_extent(lab, xyz, fits, taken, 0.0)[0], fits)
    np.testing.assert_array_equal(within_extent(lab, xyz, fits, taken, 1.0, min_share=0.65)[0],
                                  fits)                    # 40 of 67 fit: too few
    np.testing.assert_array_equal(within_extent(lab, xyz, fits, taken[:0], 1.0)[0], fits)


def test_within_extent_gives_voxels_that_fit_no_motion_their_objects_extent():
    # the same object, where the unverified voxels kept another motion that does not fit
    # them either: they are tested against the same extent (and its gate)
    rng = np.random.default_rng(4)
    ball = rng.standard_normal((60, 3))
    ball /= np.linalg.norm(ball, axis=1, keepdims=True)
    xyz = np.vstack([ball, [[3.0, 0, 0]], ball[:12] + 20.0])
    lab = np.r_[np.zeros(61, np.int64), np.ones(12, np.int64)]
    fits = np.r_[np.ones(30, bool), np.zeros(31, bool), np.ones(2, bool), np.zeros(10, bool)]
    taken = np.r_[np.arange(30), np.arange(61, 73)]        # component 1: 2 of 12 verify
    others = np.r_[np.arange(30, 61)]
    out, inside = within_extent(lab, xyz, fits, taken, 1.0, others=others)
    np.testing.assert_array_equal(out, fits)               # no taken voxel fails in 0
    assert 60 not in inside                                # beyond the extent
    assert len(inside) > 15 and set(inside) <= set(range(30, 60))
    assert len(within_extent(lab, xyz, fits, taken, 0.0, others=others)[1]) == 0
    few = within_extent(lab, xyz, fits, taken, 1.0, others=np.arange(63, 73))[1]
    assert len(few) == 0                                   # component 1: 2 verified voxels


def test_register_objects_without_target_components_finds_nothing():
    rng = np.random.default_rng(0)
    rock = _rock(rng, 100)
    out = register_objects(rock, np.zeros(100, np.int64), rock, np.full(100, -1, np.int64),
                           0.15, 10.0, rotation_grid(10.0, 20.0), rng)
    assert not out.found.any() and out.R.shape == (1, 3, 3)


@pytest.mark.parametrize("option", [{"object_rotation_step_deg": 0.0},
                                    {"object_score_ring": -1.0},
                                    {"object_icp_distance": 0.0},
                                    {"refit_rotation_deg": -1.0},
                                    {"fill_radius": -0.5}])
def test_object_options_are_validated(option):
    with pytest.raises(ConfigError):
        validate(RunConfig(fine=FineConfig(**option)))


def test_refit_by_turn_and_fill_switch_off_at_zero():
    validate(RunConfig(fine=FineConfig(refit_rotation_deg=0.0, fill_radius=0.0)))
