"""Engine building blocks: tiling, downsampling, partition, MADD, Kabsch/RANSAC/ICP, levels."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dvf_geo.config import PartitionConfig, RunConfig, load_config
from dvf_geo.engine.fine import (
    LOCAL_MIN_SCATTER,
    ambiguity,
    apply,
    det3,
    icp,
    kabsch,
    least_translation,
    ransac,
)
from dvf_geo.engine.integrate import integrate_levels
from dvf_geo.engine.partition import partition
from dvf_geo.engine.refine import madd, madd_accept
from dvf_geo.engine.sampling import voxel_downsample
from dvf_geo.errors import ConfigError
from dvf_geo.workflow.tiling import plan_tiles, projection_axes


def _rot(axis, angle):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_tiles_cover_every_point_exactly_once():
    rng = np.random.default_rng(0)
    src = rng.uniform(0, [300, 200, 30], (50_000, 3)) + [2.6e6, 1.2e6, 500]
    tgt = src + rng.normal(0, 0.5, src.shape)
    tiles = plan_tiles(src, tgt, 8_000)
    assert len(tiles) >= 8
    owner = np.zeros(len(src), int)
    for t in tiles:
        owner += t.core_mask(src)
        assert t.core_mask(src).sum() < 8_000
    assert (owner == 1).all()
    assert tiles[0].axes == (0, 1)               # the x-y face is the largest
    assert projection_axes(np.zeros(3), np.array([1.0, 50.0, 40.0])) == (1, 2)
    # the context grows the core by the margin
    t = tiles[0]
    assert t.context_mask(src, 10.0).sum() > t.core_mask(src).sum()


def test_voxel_downsample_links_points():
    rng = np.random.default_rng(1)
    xyz = rng.uniform(0, 10, (5000, 3))
    ds = voxel_downsample(xyz, 1.0, grey=np.full(5000, 0.5))
    assert ds.counts.sum() == 5000 and len(ds) <= 1000
    np.testing.assert_allclose(ds.grey, 0.5)
    # each voxel centroid is the mean of its points
    k = 7
    np.testing.assert_allclose(ds.xyz[k], xyz[ds.point_voxel == k].mean(axis=0))


def test_partition_levels_get_coarser_and_drop_small():
    rng = np.random.default_rng(2)
    x, y = np.meshgrid(np.arange(0, 40, 0.25), np.arange(0, 30, 0.25))
    z = 0.3 * np.sin(x / 2) + 0.2 * np.cos(y / 1.5) + rng.normal(0, 0.01, x.shape)
    xyz = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    levels, normals, nbr = partition(xyz, 0.25, PartitionConfig())
    sizes = [np.bincount(lv[lv >= 0]).mean() for lv in levels]
    assert sizes[0] < sizes[1] < sizes[2]
    for lv in levels:
        counts = np.bincount(lv[lv >= 0])
        assert counts.min() >= 10
    assert normals.shape == xyz.shape and nbr.shape[0] == len(xyz)
    # hierarchical levels: every patch lies inside one patch of the next coarser level
    for a, b in zip(levels[:-1], levels[1:]):
        ok = (a >= 0) & (b >= 0)
        pairs = np.unique(np.column_stack([a[ok], b[ok]]), axis=0)
        assert len(np.unique(pairs[:, 0])) == len(pairs)


def test_partition_graph_holds_each_undirected_edge_once_in_order():
    """The k-NN graph's edges (duplicated points, hence self-loops, included) against a
    plain set of the undirected pairs."""
    from dvf_geo.engine.partition import _graph

    rng = np.random.default_rng(5)
    xyz = rng.random((400, 3))
    xyz = np.vstack([xyz, xyz[:30]])                     # duplicates
    dist, idx = cKDTree(xyz).query(xyz, k=9)
    nbr, dist = idx[:, 1:], dist[:, 1:]
    a, b, w = _graph(nbr, dist, 6, len(xyz))
    want = sorted({(min(i, j), max(i, j)) for i in range(len(xyz)) for j in nbr[i, :6]})
    assert list(zip(a.tolist(), b.tolist())) == want
    d = {(min(i, j), max(i, j)): dist[i, c] for i in range(len(xyz))
         for c, j in enumerate(nbr[i, :6])}
    dd = np.array([d[e] for e in want])
    assert np.allclose(w, 1.0 / (1.0 + dd / dd.mean()))


_PARTITION_SCRIPT = """
import sys, numpy as np
from dvf_geo.config import PartitionConfig
from dvf_geo.engine.partition import partition
rng = np.random.default_rng(5)
x, y = np.meshgrid(np.arange(0, 60, 0.2), np.arange(0, 40, 0.2))
z = 0.4 * np.sin(x / 3) * np.cos(y / 2) + rng.normal(0, 0.02, x.shape)
xyz = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
levels, _, _ = partition(xyz, 0.2, PartitionConfig(), threads=int(sys.argv[1]))
np.save(sys.argv[2], np.stack(levels))
"""


def test_partition_does_not_depend_on_the_openmp_threads(tmp_path):
    """Cut pursuit partitions differently on one thread; the partition runs on >= 2."""
    import os
    import subprocess
    import sys

    def run(env_threads: str, threads: int) -> np.ndarray:
        out = tmp_path / f"levels-{env_threads}-{threads}.npy"
        subprocess.run([sys.executable, "-c", _PARTITION_SCRIPT, str(threads), str(out)],
                       check=True, env={**os.environ, "OMP_NUM_THREADS": env_threads})
        return np.load(out)

    reference = run("2", 0)
    np.testing.assert_array_equal(run("1", 0), reference)     # a batch job's OMP_NUM_THREADS
    np.testing.assert_array_equal(run("3", 1), reference)     # one thread asked for


def test_madd_exact_and_sampled_agree_with_brute_force():
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 5, (300, 3))
    R = _rot([0.2, 0.5, 1.0], 0.4)
    q = p @ R.T + [1.0, 2.0, 0.5]
    q[:100] += rng.normal(0, 1.0, (100, 3))        # a third are wrong matches
    group = np.repeat([0, 1], 150)
    m, r = madd(p, q, group, 2, 0.5, max_pairs=20_000)
    for g in (0, 1):
        pg, qg = p[group == g], q[group == g]
        e = np.abs(np.linalg.norm(pg[:, None] - pg[None], axis=2)
                   - np.linalg.norm(qg[:, None] - qg[None], axis=2))
        iu = np.triu_indices(len(pg), 1)
        assert m[g] == pytest.approx(e[iu].mean())
        assert r[g] == pytest.approx((e[iu] <= 0.5).mean())
    ms, rs = madd(p, q, group, 2, 0.5, max_pairs=3000)   # sampled: close to exact
    np.testing.assert_allclose(ms, m, rtol=0.1)
    np.testing.assert_allclose(rs, r, atol=0.05)
    assert madd_accept(m, r, 0.5, 0.15).tolist() == [False, True]   # reference thresholds


def test_kabsch_ransac_icp_recover_motions():
    rng = np.random.default_rng(4)
    G, n = 40, 80
    p = rng.uniform(0, 3, (G * n, 3))
    g = np.repeat(np.arange(G), n)
    R = np.stack([_rot(rng.normal(size=3), rng.uniform(0, 0.6)) for _ in range(G)])
    t = rng.uniform(-3, 3, (G, 3))
    q = apply(R, t, g, p)
    R1, t1, ok = kabsch(p, q, g, G)
    assert ok.all() and np.abs(R1 - R).max() < 1e-10 and np.abs(t1 - t).max() < 1e-9
    flat = p * [1.0, 1.0, 0.0]          # coplanar: the SVD alone may give a reflection
    Rf, _, _ = kabsch(flat, apply(R, t, g, flat), g, G)
    assert np.abs(Rf - R).max() < 1e-9 and np.allclose(det3(Rf), 1.0)
    assert np.allclose(det3(R1), np.linalg.det(R1))
    noisy = q.copy()
    bad = rng.random(len(q)) < 0.6
    noisy[bad] = rng.uniform(-6, 6, (bad.sum(), 3))
    R2, t2, inl = ransac(p, noisy, g, G, 200, 0.05, seed=1)
    assert np.mean(np.abs(t2 - t).max(axis=1) < 1e-6) > 0.9
    # ICP of a rough surface from a 0.3 m offset back onto itself
    def height(x, y):
        return 0.3 * np.sin(x * 1.3) * np.cos(y * 0.9)

    def sample(n, seed):
        xy = np.random.default_rng(seed).uniform(0, 20, (n, 2))
        return np.column_stack([xy, height(xy[:, 0], xy[:, 1])])

    surf = sample(60_000, 5)
    patch = surf[(surf[:, 0] > 8) & (surf[:, 0] < 11) & (surf[:, 1] > 8) & (surf[:, 1] < 11)]
    grp = np.zeros(len(patch), int)
    true_t = np.array([[0.25, -0.2, 0.05]])
    target = sample(240_000, 6) + true_t           # another, denser sampling, moved
    tree = cKDTree(target)
    start = (np.eye(3)[None], np.zeros((1, 3)))
    g = np.column_stack([0.39 * np.cos((target[:, 0] - 0.25) * 1.3)
                         * np.cos((target[:, 1] + 0.2) * 0.9),
                         -0.27 * np.sin((target[:, 0] - 0.25) * 1.3)
                         * np.sin((target[:, 1] + 0.2) * 0.9)])
    normals = np.column_stack([-g, np.ones(len(g))])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    c = patch.mean(axis=0, keepdims=True)
    moved = {}
    for name, nrm in (("point", None), ("plane", normals)):
        Rf, tf, frac, rmse = icp(patch, grp, *start, tree, target, 10, 0.6, 0.05, nrm)
        moved[name] = (apply(Rf, tf, np.zeros(1, int), c) - c)[0]
    # point-to-plane converges in a few iterations; point-to-point creeps the right way
    assert np.abs(moved["plane"] - true_t[0]).max() < 0.005
    assert np.dot(moved["point"], true_t[0]) > 0
    amb = ambiguity(patch, grp, np.tile([0, 0, 1.0], (len(patch), 1)), Rf, tf, tree, target,
                    np.tile([0, 0, 1.0], (len(target), 1)), 0.3, 0.5)
    assert amb[0] > 2                                        # rough: distinct
    flat = target.copy()
    flat[:, 2] = 0
    ftree = cKDTree(flat)
    fpatch = patch.copy()
    fpatch[:, 2] = 0
    amb_flat = ambiguity(fpatch, grp, np.tile([0, 0, 1.0], (len(patch), 1)), np.eye(3)[None],
                         np.zeros((1, 3)), ftree, flat, np.tile([0, 0, 1.0], (len(flat), 1)),
                         0.3, 0.5)
    assert amb_flat[0] < 1.3                                 # flat: ambiguous


@pytest.mark.parametrize("kind", ["plane", "ridge"])
def test_least_translation_moves_only_along_what_the_surface_fixes(kind):
    """Two samplings of a plane (or a ridge along y) shifted by (0.3, 0.2, 0.05): the
    translation is the shift's part that the surface fixes (z; x and z for the ridge), and
    nothing along the free directions, where ICP drifts with the sampling."""
    rng = np.random.default_rng(0)

    def sample(n):
        xy = rng.uniform(0, 6, (n, 2))
        z = 0.3 * np.sin(1.5 * xy[:, 0]) if kind == "ridge" else 0.0 * xy[:, 0]
        return np.column_stack([xy, z + rng.normal(0, 0.003, n)])

    src, tgt = sample(3000), sample(3000) + [0.3, 0.2, 0.05]
    slope = 0.45 * np.cos(1.5 * tgt[:, 0]) if kind == "ridge" else 0.0 * tgt[:, 0]
    nrm = np.column_stack([-slope, np.zeros(len(tgt)), np.ones(len(tgt))])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    tree = cKDTree(tgt)
    inner = np.all((src[:, :2] > 1) & (src[:, :2] < 5), axis=1)
    group = np.zeros(int(inner.sum()), np.int64)
    t = least_translation(src[inner], group, 1, tree, tgt, nrm, 8, 0.6, LOCAL_MIN_SCATTER)[0]
    if kind == "plane":
        assert abs(t[2] - 0.05) < 0.005 and np.hypot(t[0], t[1]) < 1e-6
    else:
        assert abs(t[2] - 0.05) < 0.01 and abs(t[0] - 0.3) < 0.03 and abs(t[1]) < 1e-6
    R, t6, _, _ = icp(src[inner], group, np.eye(3)[None], np.zeros((1, 3)), tree, tgt, 8,
                      0.6, 0.1, nrm)
    assert kind == "ridge" or np.hypot(t6[0, 0], t6[0, 1]) > np.hypot(t[0], t[1])


def test_level_integration_priority():
    v1 = np.array([True, False, False, False])
    v2 = np.array([True, True, False, False])
    v3 = np.array([False, True, True, False])
    assert integrate_levels([v1, v2, v3], (1, 2, 3)).tolist() == [1, 2, 3, 0]


def _two_level_scene(rng, step: float):
    """A bumpy surface whose right half moves ``step`` farther than its left, both halves
    a level-1 patch, the whole a level-2 patch, each motion fitted by ICP to its points."""
    from dvf_geo.engine.partition import local_planes

    gx, gy = np.meshgrid(np.arange(60) * 0.1, np.arange(30) * 0.1)
    z = 0.15 * np.sin(gx * 2.1) * np.cos(gy * 1.7) + 0.05 * np.sin(gx * gy)
    src = np.column_stack([gx.ravel(), gy.ravel(), z.ravel()])
    right = src[:, 0] >= 3.0
    R0, t0 = _rot([0.2, 0.1, 1.0], np.radians(2.0)), np.array([0.30, -0.10, 0.05])
    tgt = src @ R0.T + t0 + rng.normal(0, 0.003, src.shape)
    tgt[right] += [0.0, 0.0, step]
    tree, normals = cKDTree(tgt), local_planes(tgt, 12)[1]
    half = right.astype(np.int64)
    start_R, start_t = np.stack([R0, R0]), np.stack([t0, t0])
    Rf, tf, _, _ = icp(src, half, start_R, start_t, tree, tgt, 20, 0.3, 0.1, normals)
    Rc, tc, _, _ = icp(src, np.zeros(len(src), np.int64), R0[None], t0[None], tree, tgt, 20,
                       0.3, 0.1, normals)
    n = len(src)
    fine = {"valid": np.ones(n, bool), "patch": half, "R": Rf[half], "t": tf[half],
            "anchored": np.zeros(n, bool)}
    coarse = {"valid": np.ones(n, bool), "patch": np.zeros(n, np.int64),
              "R": np.repeat(Rc, n, axis=0), "t": np.repeat(tc, n, axis=0),
              "anchored": np.zeros(n, bool)}
    neighbours = cKDTree(src).query(src, k=9)[1][:, 1:]
    return src, neighbours, tree, tgt, normals, fine, coarse


@pytest.mark.parametrize("step", [0.0, 0.08])
def test_prefer_coarser_where_the_data_do_not_ask_for_the_finer_motion(step):
    """One rigid motion under both halves: their own fits only fit the noise, the coarser
    patch's motion is taken; the right half moved apart: each half keeps its own; a finer
    motion anchored by images keeps it."""
    from dvf_geo.engine.integrate import prefer_coarser

    src, neighbours, tree, tgt, normals, fine, coarse = _two_level_scene(
        np.random.default_rng(4), step)
    chosen = np.ones(len(src), np.uint8)
    out = prefer_coarser(chosen, [fine, coarse], (1, 2), src, neighbours, tree, tgt, normals,
                         0.1)
    assert (out == (2 if step == 0 else 1)).all()
    fine["anchored"][:] = True
    out = prefer_coarser(chosen, [fine, coarse], (1, 2), src, neighbours, tree, tgt, normals,
                         0.1)
    assert (out == 1).all()
    coarse["valid"][:] = False                       # an invalid coarser motion: never
    fine["anchored"][:] = False
    assert (prefer_coarser(chosen, [fine, coarse], (1, 2), src, neighbours, tree, tgt, normals,
                           0.1) == 1).all()


def test_config_defaults_toml_and_errors(tmp_path):
    cfg = RunConfig()
    assert cfg.max_displacement == 10.0 and cfg.levels == (1, 2, 3)
    assert cfg.refinement.deltas() == (0.5, 0.15)
    path = tmp_path / "c.toml"
    path.write_text('max_displacement = 5.0\n[refinement]\nthresholds = "paper"\n'
                    '[partition]\nk_graph = 12\n')
    cfg = load_config(path)
    assert cfg.max_displacement == 5.0 and cfg.refinement.deltas() == (1.5, 0.1)
    assert cfg.partition.k_graph == 12 and cfg.margin == 5.0
    assert load_config(path, max_displacement=3.0).max_displacement == 3.0
    for text, needle in (("bogus = 1\n", "unknown setting 'bogus'"),
                         ("[fine]\nscore_points = 24\n",
                          "'fine.score_points' is no longer an option"),
                         ("[fine]\nmin_matches = 'x'\n", "integer"),
                         ("max_displacement = -1\n", "must be > 0"),
                         ("[[", "TOML")):
        path.write_text(text)
        with pytest.raises(ConfigError, match=needle) as err:
            load_config(path)
        assert str(path) in str(err.value)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")


def _half_moved_surface(seed: int = 7):
    """A wavy surface whose target half x > 5 moved by 0.4 m in x: source, its 12 nearest
    neighbours, target, target normals and the shift."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 10, (6000, 2))
    height = lambda x, y: 0.3 * np.sin(x * 2.1) * np.cos(y * 1.7)  # noqa: E731
    src = np.column_stack([xy, height(xy[:, 0], xy[:, 1]) + rng.normal(0, 0.01, len(xy))])
    shift = np.array([0.4, 0.0, 0.0])
    xy2 = rng.uniform(0, 10, (24000, 2))
    tgt = np.column_stack([xy2, height(xy2[:, 0], xy2[:, 1])])
    moved = tgt[:, 0] > 5.0
    tgt[moved] = np.column_stack([xy2[moved] + shift[:2], height(xy2[moved, 0], xy2[moved, 1])])
    tgt[:, 2] += rng.normal(0, 0.01, len(tgt))
    g = np.column_stack([0.63 * np.cos(tgt[:, 0] * 2.1) * np.cos(tgt[:, 1] * 1.7),
                         -0.51 * np.sin(tgt[:, 0] * 2.1) * np.sin(tgt[:, 1] * 1.7)])
    normals = np.column_stack([-g, np.ones(len(g))])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    _, nbr = cKDTree(src).query(src, k=13)
    return src, nbr[:, 1:], tgt, normals, shift


def test_local_motion_selection_splits_a_straddling_patch():
    from dvf_geo.engine.integrate import local_motion_selection

    src, nbr, tgt, normals, shift = _half_moved_surface()
    # three "patches": ground (x < 4), block (x > 6) right; a straddling one (4..6) given the
    # ground motion
    key = np.where(src[:, 0] < 4, 0, np.where(src[:, 0] > 6, 1, 2))
    R = np.tile(np.eye(3), (len(src), 1, 1))
    t = np.zeros((len(src), 3))
    t[key == 1] = shift
    valid = np.ones(len(src), bool)
    tree = cKDTree(tgt)
    for _ in range(4):                             # each round reaches one neighbourhood
        adopt, _ = local_motion_selection(src, nbr, R, t, key, valid, tree, tgt, normals, 0.3)
        take = np.maximum(adopt, 0)
        R, t, key, valid = R[take], t[take], key[take], adopt >= 0
    took = t
    strip = (src[:, 0] > 5.3) & (src[:, 0] < 6)   # block voxels of the straddling patch
    assert np.mean(np.linalg.norm(took[strip] - shift, axis=1) < 1e-9) > 0.6
    far = src[:, 0] < 3
    assert np.all(took[far] == 0)
    # a later round tests only the active voxels, against the first round's reference
    adopt, ref = local_motion_selection(src, nbr, R, t, key, valid, tree, tgt, normals, 0.3)
    frozen, ref2 = local_motion_selection(src, nbr, R, t, key, valid, tree, tgt, normals, 0.3,
                                          active=np.zeros(len(src), bool), reference=ref)
    np.testing.assert_array_equal(frozen, np.where(valid, np.arange(len(src)), -1))
    assert ref2 == ref and ref > 0
    # ... and only the motions of the voxels that changed are new candidates
    some = src[:, 0] > 5
    part, _ = local_motion_selection(src, nbr, R, t, key, valid, tree, tgt, normals, 0.3,
                                     active=some, reference=ref)
    near = some[nbr[:, :10]].any(axis=1)
    assert np.all(part[~near] == np.where(valid, np.arange(len(src)), -1)[~near])
    assert np.all(np.isin(part[near & (part != np.arange(len(src)))], np.flatnonzero(some)))


def test_fill_motions_reaches_motions_beyond_the_nearest_voxels():
    from dvf_geo.engine.integrate import fill_motions

    src, nbr, tgt, normals, shift = _half_moved_surface()
    x = src[:, 0]
    valid = (x < 3) | (x > 7)                       # ground left, moved block right
    key = (x > 7).astype(np.int64)
    R = np.tile(np.eye(3), (len(src), 1, 1))
    t = np.where((x > 7)[:, None], shift, 0.0)
    args = (R, t, key, valid, ~valid, cKDTree(tgt), tgt, normals, 0.3)
    take = fill_motions(src, nbr, *args[:5], *args[5:], 2.0, 2.0, np.random.default_rng(0))
    took = t[take]
    assert np.all(take[valid] == np.flatnonzero(valid))          # estimates stay
    block = (x > 5.4) & (x < 6.6)
    ground = (x > 3.4) & (x < 4.6)
    moved = np.all(took[block] == shift, axis=1) & (take[block] != np.flatnonzero(block))
    assert moved.mean() > 0.9
    assert np.all(took[ground] == 0) and np.mean(take[ground] != np.flatnonzero(ground)) > 0.9
    # nothing estimated within the radius: no motion to take
    take = fill_motions(src, nbr, *args[:5], *args[5:], 0.5, 2.0, np.random.default_rng(0))
    middle = np.flatnonzero((x > 3.6) & (x < 6.4))
    np.testing.assert_array_equal(take[middle], middle)
    # no free voxel has an estimated one within the radius at all
    take = fill_motions(src, nbr, *args[:5], *args[5:], 1e-6, 2.0, np.random.default_rng(0))
    np.testing.assert_array_equal(take, np.arange(len(src)))


def test_example_configuration_is_the_defaults():
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "examples" / "config-defaults.toml"
    assert load_config(path).to_dict() == RunConfig().to_dict()
    text = path.read_text()
    for section, values in RunConfig().to_dict().items():      # and it lists every key
        for key in values if isinstance(values, dict) else [section]:
            assert f"{key} =" in text, f"{section}.{key} missing from {path.name}"


def test_local_least_reaches_sparse_ground_and_not_moved_ground():
    from dvf_geo.engine.integrate import local_least, reference_residual, window_residual

    rng = np.random.default_rng(3)

    def sample(n_dense: int, n_sparse: int) -> np.ndarray:
        xy = np.vstack([rng.uniform([0, 0], [5, 10], (n_dense, 2)),
                        rng.uniform([5, 0], [10, 10], (n_sparse, 2))])   # far range: sparse
        return np.column_stack([xy, 0.3 * np.sin(xy[:, 0] * 1.3) * np.cos(xy[:, 1] * 0.9)
                                + rng.normal(0, 0.005, len(xy))])

    src, tgt = sample(5000, 550), sample(5000, 550)
    far = tgt[:, 0] > 8.5
    tgt[far, 2] += 0.6                               # a part that moved out of reach
    g = np.column_stack([-0.39 * np.cos(tgt[:, 0] * 1.3) * np.cos(tgt[:, 1] * 0.9),
                         0.27 * np.sin(tgt[:, 0] * 1.3) * np.sin(tgt[:, 1] * 0.9)])
    normals = np.column_stack([g, np.ones(len(g))])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    _, nbr = cKDTree(src).query(src, k=13)
    nbr = nbr[:, 1:]
    dense = src[:, 0] < 5
    chosen = dense.astype(np.uint8)                 # the dense ground has its (zero) motion
    R, t = np.tile(np.eye(3), (len(src), 1, 1)), np.zeros((len(src), 3))
    least = {"R": R, "t": t, "ok": np.ones(len(src), bool)}
    args = (src, nbr, chosen, R, t, [None, least], cKDTree(tgt), tgt, normals, 0.12, 2.0,
            np.random.default_rng(0))
    take = local_least(*args)
    assert np.all(take[dense] == -1)                 # what has a motion keeps it
    sparse_still = (src[:, 0] > 5.5) & (src[:, 0] < 8)
    assert np.mean(take[sparse_still] == 1) > 0.6    # at the scan's own spacing there
    assert np.mean(take[src[:, 0] > 9] >= 0) < 0.05  # moved beyond reach: left without
    # without the spacing-aware reach, nearly all of the sparse ground would be left out
    i = np.flatnonzero(sparse_still)
    ref = reference_residual(src, nbr, np.flatnonzero(dense), R, t, cKDTree(tgt), tgt,
                             normals, 0.12, np.random.default_rng(0))
    fixed = window_residual(src, nbr, i, R[i], t[i], cKDTree(tgt), tgt, normals, 0.12)
    assert np.mean(fixed <= 2.0 * ref) < 0.05
