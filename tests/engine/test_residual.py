"""Patches re-cut from the unexplained voxels: components, unexplained target, engine pass,
components cut along the partition."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from dvf_geo.config import FineConfig, RunConfig
from dvf_geo.engine import estimate_tile
from dvf_geo.engine.coarse3d import PointMatches, feature_matches
from dvf_geo.engine.descriptors import make_descriptor
from dvf_geo.engine.epoch import TileMatches, prepare_epoch
from dvf_geo.engine.fine import apply
from dvf_geo.engine.residual import components, unexplained_target
from dvf_geo.engine.unexplained import _fit_components, cut_along, split_components
from dvf_geo.io import read_points


def _grid(n: int, x0: float) -> np.ndarray:
    g = np.stack(np.meshgrid(np.arange(n), np.arange(n)), axis=-1).reshape(-1, 2) * 0.1
    return np.column_stack([g[:, 0] + x0, g[:, 1], np.zeros(len(g))])


def test_components_split_by_gaps_and_drop_light_ones():
    xyz = np.vstack([_grid(6, 0.0), _grid(6, 5.0), _grid(2, 10.0)])     # 36, 36, 4 voxels
    _, nbr = cKDTree(xyz).query(xyz, k=5)
    mask = np.ones(len(xyz), bool)
    mask[:3] = False                               # left out: stays -1
    lab = components(mask, xyz, nbr[:, 1:], np.ones(len(xyz)), max_edge=0.15, min_weight=10)
    assert (lab[:3] == -1).all()
    assert len(np.unique(lab[3:36])) == 1 and len(np.unique(lab[36:72])) == 1
    assert lab[3] != lab[36] and lab[3] >= 0 and lab[36] >= 0
    assert (lab[72:] == -1).all()                  # 4 points < min_weight
    # voxel weights count original points: the small group survives when heavy enough
    w = np.ones(len(xyz))
    w[72:] = 5.0
    lab = components(mask, xyz, nbr[:, 1:], w, max_edge=0.15, min_weight=10)
    assert (lab[72:] >= 0).all() and lab.max() == 2


def test_unexplained_target_is_what_no_moved_estimate_reaches():
    src = _grid(10, 0.0)
    tgt = np.vstack([src + [0.0, 0.0, 0.5], _grid(5, 3.0)])            # raised, plus new
    R, t = np.tile(np.eye(3), (len(src), 1, 1)), np.tile([0.0, 0.0, 0.5], (len(src), 1))
    free = unexplained_target(src, R, t, np.ones(len(src), bool), tgt, 0.05)
    assert not free[:100].any() and free[100:].all()
    free = unexplained_target(src, R, t, np.zeros(len(src), bool), tgt, 0.05)
    assert free.all()                              # nothing estimated explains nothing


def test_unexplained_patches_only_add_estimates(tiny_scene):
    """Without refits (by residual or by turn), the pass fills voxels the levels left empty
    (or held only as a degenerate fit's least translation) and changes no other estimate;
    with them, it changes only a few estimates, to its own (level 1) motions. (No fill: it
    spreads the neighbours' motions, of any level, into what the pass leaves.)"""
    src, tgt = read_points(tiny_scene / "source.laz"), read_points(tiny_scene / "target.laz")
    runs = [estimate_tile(src.xyz, tgt.xyz,
                          RunConfig(fine=FineConfig(unexplained_patches=u, refit_ratio=r,
                                                    refit_rotation_deg=a, fill_radius=0.0)),
                          src.grey, tgt.grey)
            for u, r, a in ((False, 0.0, 0.0), (True, 0.0, 0.0), (True, 8.0, 6.0))]
    off, on, refit = runs
    assert "unexplained" not in off.stats
    st = on.stats["unexplained"]
    assert st["source_voxels"] > 0 and st["target_voxels"] > 0 and st["source_patches"] > 0
    assert st["refit_voxels"] == 0
    had = (off.level > 0) & ~off.degenerate
    np.testing.assert_array_equal(on.displacement[had], off.displacement[had])
    np.testing.assert_array_equal(on.level[had], off.level[had])
    added = (on.level > 0) & ~had & ~on.degenerate
    assert set(np.unique(on.level[added])) <= {1}
    assert np.isfinite(on.displacement[added]).all() and np.isfinite(on.residual[added]).all()
    assert "refused_voxels" in st and "point_matches" in st
    changed = had & np.any(refit.displacement != off.displacement, axis=1)
    assert changed.mean() < 0.02
    assert set(np.unique(refit.level[changed])) <= {1}
    assert not changed.any() or refit.stats["unexplained"]["refit_voxels"] > 0


def test_cut_along_pieces_are_components_times_patches():
    labels = np.array([0, 0, 0, 1, 1, -1, 1, 2])
    patches = np.array([5, 5, 6, 5, 5, 5, -1, 7])
    w = np.array([1, 1, 1, 1, 1, 1, 1, 0.5])
    out = cut_along(labels, patches, w, 1.0)
    assert out[0] == out[1] and out[2] != out[0] and out[3] == out[4] != out[0]
    assert out[5] == -1 and out[6] == -1          # outside a component, outside a patch
    assert out[7] == -1                           # lighter than one point
    assert sorted(set(out[out >= 0])) == [0, 1, 2]


def _surface(rng, n, x0, y0, size):
    xy = rng.uniform(0, size, (n, 2)) + [x0, y0]
    z = 0.15 * np.sin(1.7 * xy[:, 0]) * np.cos(1.3 * xy[:, 1]) + 0.1 * np.sin(2.9 * xy[:, 1])
    return np.column_stack([xy, z])


def _rock(rng, n, centre):
    v = rng.standard_normal((n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = v[v[:, 2] > -0.2]
    bump = 0.12 * np.sin(3 * v[:, 0] + 1.0) * np.cos(2 * v[:, 1]) + 0.08 * np.sin(4 * v[:, 2])
    return v * (1.2 * (1 + bump))[:, None] * [1.0, 0.8, 0.7] + centre


def test_split_components_gives_a_boulder_and_its_ground_their_own_motions():
    """One component holds moving ground and a boulder that turns on it: the pieces along
    the partition's patches recover the boulder's motion where the component's fails."""
    rng = np.random.default_rng(5)
    ground = _surface(rng, 12_000, 0, 0, 10.0)
    centre = np.array([5.0, 5.0, 0.6])
    ground = ground[np.linalg.norm(ground[:, :2] - centre[:2], axis=1) > 1.1]
    rock = _rock(rng, 5_000, centre)
    src = np.vstack([ground, rock])
    g_move = np.array([0.4, 0.0, 0.0])
    R_rock = Rotation.from_rotvec(np.deg2rad([0.0, 14.0, 6.0])).as_matrix()
    t_rock = centre + [1.6, 0.5, 0.0] - R_rock @ centre
    ground2 = _surface(rng, 12_000, 0, 0, 10.0)
    ground2 = ground2[np.linalg.norm(ground2[:, :2] - centre[:2], axis=1) > 1.1] + g_move
    rock2 = _rock(np.random.default_rng(6), 5_000, centre) @ R_rock.T + t_rock
    tgt = np.vstack([ground2, rock2])
    cfg = RunConfig(max_displacement=4.0)
    voxel = 0.12
    desc = make_descriptor(cfg.descriptor)
    s = prepare_epoch(src, None, voxel, np.zeros(3) - 1, cfg, desc)
    t = prepare_epoch(tgt, None, voxel, np.zeros(3) - 1, cfg, desc)
    tree = cKDTree(t.ds.xyz)
    lab_s = np.zeros(len(s.ds), np.int64)
    lab_t = np.zeros(len(t.ds), np.int64)
    i, j, c = feature_matches(s.ds.xyz[s.kp], s.feat, t.ds.xyz[t.kp], t.feat, 4.0, cfg.coarse,
                              cfg.seed)
    m = PointMatches(s.kp[i], t.kp[j], c)
    stats = {"unexplained": {}}
    on_rock = np.linalg.norm(s.ds.xyz - centre, axis=1) < 1.5
    on_rock &= s.ds.xyz[:, 2] > 0.35
    points = (src + 1, tgt + 1)
    part = split_components(s, t, (lab_s, lab_t, m, TileMatches(s, t, m, None), 0.05),
                            np.zeros(len(s.ds), bool), points, tree, cfg,
                            np.random.default_rng(0), stats, None)
    assert part is not None
    got = part["valid"]
    truth = np.where(on_rock[:, None], s.ds.xyz @ R_rock.T + t_rock, s.ds.xyz + g_move)
    moved = apply(part["R"], part["t"], np.arange(len(s.ds)), s.ds.xyz)
    err = np.linalg.norm(moved - truth, axis=1)
    # the component as a whole explains the boulder nowhere
    whole, _, _ = _fit_components(s, t, lab_s, lab_t, "whole", points, m,
                                  TileMatches(s, t, m, None), tree, cfg,
                                  np.random.default_rng(0), stats, None, 0.05)
    w_err = np.linalg.norm(apply(whole["R"], whole["t"], np.arange(len(s.ds)), s.ds.xyz)
                           - truth, axis=1)
    assert (whole["valid"] & on_rock & (w_err < voxel)).sum() < 0.1 * on_rock.sum()
    assert stats["unexplained"]["split_voxels"] == int(got.sum()) > 0
    # (about half the boulder: 49 % with the nested partition, 55 % with independent levels)
    assert got[on_rock].mean() > 0.4
    assert np.median(err[got & on_rock]) < voxel
    assert np.median(err[got & ~on_rock]) < voxel
