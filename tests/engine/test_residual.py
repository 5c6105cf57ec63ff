"""Patches re-cut from the unexplained voxels: components, unexplained target, engine pass."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from dvf_geo.config import FineConfig, RunConfig
from dvf_geo.engine import estimate_tile
from dvf_geo.engine.residual import components, unexplained_target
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
