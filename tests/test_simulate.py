"""The simulator: files, georeferencing, regions, and ground truth that obeys the motions."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from dvf_geo.camera import project, read_colmap_model, visible
from dvf_geo.errors import InputError, OutputExistsError
from dvf_geo.io import read_points
from dvf_geo.products.laz import read_dvf
from dvf_geo.simulate import PRESETS, simulate
from dvf_geo.simulate.random_params import LOG_UNIFORM, RANGES, SHAPES, draw_parameters


def test_files_and_georeference(tiny_scene):
    for name in ("source.laz", "target.laz", "truth.laz", "stations.csv", "scene.json"):
        assert (tiny_scene / name).is_file()
    info = json.loads((tiny_scene / "scene.json").read_text())
    src, tgt = read_points(tiny_scene / "source.laz"), read_points(tiny_scene / "target.laz")
    assert abs(len(src) - 20_000) < 2_000 and abs(len(tgt) - 20_000) < 3_000
    assert info["points"] == {"source": len(src), "target": len(tgt)}
    for cloud in (src, tgt):
        assert cloud.crs.to_epsg() == 2056 and cloud.rgb is not None
        assert 2.48e6 < cloud.xyz[:, 0].min() < 2.84e6 and 1.07e6 < cloud.xyz[:, 1].min() < 1.30e6
    # different grid phase and station: the epochs do not share points
    shared_rows = np.intersect1d(src.xyz.view([("", float)] * 3).ravel(),
                                 tgt.xyz.view([("", float)] * 3).ravel())
    assert len(shared_rows) < 0.001 * len(src)


def test_regions_present_and_truth_is_a_dvf(tiny_scene):
    cloud, d, level = read_dvf(tiny_scene / "truth.laz")
    region = cloud.dims["Region"]
    src = read_points(tiny_scene / "source.laz")
    np.testing.assert_array_equal(cloud.xyz, src.xyz)
    for code in (0, 1, 2, 3, 4, 5, 255):
        assert (region == code).sum() > 0, code
    assert np.isnan(d[region == 255]).all() and (level[region == 255] == 0).all()
    assert np.isfinite(d[region != 255]).all()
    # stable ground does not move (triangles at the slide's rim: under 5 mm)
    assert np.abs(d[region == 0]).max() < 5e-3 and np.median(np.abs(d[region == 0])) == 0
    moving = np.linalg.norm(d[np.isin(region, [2, 3])], axis=1)
    assert moving.min() > 0.5                                   # block and boulders move
    slide = np.linalg.norm(d[region == 1], axis=1)
    assert slide.max() > 1.0 and slide.std() > 0.1               # spatially varying slide


def _rigid_fit(p, q):
    pc, qc = p.mean(0), q.mean(0)
    u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
    s = np.diag([1, 1, np.sign(np.linalg.det(vt.T @ u.T))])
    R = vt.T @ s @ u.T
    return R, qc - R @ pc


def test_rigid_parts_move_rigidly(tiny_scene):
    """The truth of the block and of each boulder is one rigid motion (noise-free part)."""
    cloud, d, _ = read_dvf(tiny_scene / "truth.laz")
    region = cloud.dims["Region"]
    info = json.loads((tiny_scene / "scene.json").read_text())
    block = region == 2
    p = cloud.xyz[block] - cloud.xyz[block].mean(0)
    R, t = _rigid_fit(p, p + d[block])
    residual = np.linalg.norm(p @ R.T + t - (p + d[block]), axis=1)
    # measured points carry range noise, so a rigid motion fits to ~ noise x rotation
    assert residual.max() < 1e-3
    angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert angle == pytest.approx(abs(info["scene"]["rigid_block"]["rotation_deg"]), abs=0.05)


def test_stations_csv(tiny_scene):
    rows = list(csv.DictReader(open(tiny_scene / "stations.csv")))
    assert {"name", "x", "y", "z", "dx", "dy", "dz"} <= set(rows[0])
    regions = {r["region"] for r in rows}
    assert {"slide", "rigid_block", "boulder", "stable"} <= regions
    cloud, d, _ = read_dvf(tiny_scene / "truth.laz")
    for r in rows:
        pos = np.array([float(r[k]) for k in "xyz"])
        meas = np.array([float(r[k]) for k in ("dx", "dy", "dz")])
        j = np.argmin(np.linalg.norm(cloud.xyz - pos, axis=1))
        assert np.linalg.norm(cloud.xyz[j] - pos) < 0.1          # on the scanned surface
        assert np.linalg.norm(d[j] - meas) < 0.06                # truth + a few mm of noise


def test_images_and_cameras(tiny_scene):
    info = json.loads((tiny_scene / "scene.json").read_text())
    src = read_points(tiny_scene / "source.laz")
    for epoch in ("source", "target"):
        model = read_colmap_model(tiny_scene / "cameras" / epoch, tiny_scene / "images" / epoch)
        assert len(model.images) == info["images_per_epoch"] >= 2
        seen = np.zeros(len(src), bool)
        for image in model.images.values():
            camera = model.camera_of(image)
            proj = project(src.xyz, camera, image)
            assert proj.valid.sum() > 0.1 * len(src)
            seen |= visible(src.xyz, camera, image)
        assert seen.mean() > 0.9     # the images cover the scan


def test_same_seed_same_scene(tmp_path):
    from conftest import TINY

    from dvf_geo.simulate import Preset

    a = simulate(tmp_path / "a", Preset(**{**TINY, "points": 5000}), seed=11)
    b = simulate(tmp_path / "b", Preset(**{**TINY, "points": 5000}), seed=11)
    assert a["points"] == b["points"] and a["region_counts"] == b["region_counts"]
    np.testing.assert_array_equal(read_points(tmp_path / "a" / "target.laz").xyz,
                                  read_points(tmp_path / "b" / "target.laz").xyz)


def test_refuses_existing_output_and_unknown_preset(tmp_path):
    (tmp_path / "x").mkdir()
    with pytest.raises(OutputExistsError):
        simulate(tmp_path / "x", "small")
    with pytest.raises(InputError, match="unknown preset"):
        simulate(tmp_path / "y", "huge")
    assert not (tmp_path / "y").exists()


def test_presets_sizes():
    assert 100_000 <= PRESETS["small"].points <= 200_000
    assert PRESETS["medium"].points == pytest.approx(500_000, rel=0.1)
    assert PRESETS["large"].points >= 2_000_000


# --- the random scene family --------------------------------------------------------------

RANDOM_SEED = 107   # two set-ups and blocks, still and moving boulders on the slide, clutter


@pytest.fixture(scope="module")
def random_scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("rand") / "scene"
    simulate(out, "random", seed=RANDOM_SEED, images=False)
    return out


def _inside(value, key):
    lo, hi = RANGES[key]
    return lo - 1e-9 <= value <= hi + 1e-9


def test_random_parameters_within_documented_ranges():
    draws = [draw_parameters(np.random.default_rng(seed)) for seed in range(20)]
    seen = {"setups": set(), "still": set(), "shapes": set(), "blocks": set(), "ledges": 0,
            "clusters": 0, "clutter": 0}
    for p in draws:
        assert _inside(p["resolution_m"], "resolution_m") and _inside(p["points"], "points")
        assert _inside(p["slope_deg"], "slope_deg")
        # the extent follows from the point budget: slope area = points x spacing^2
        area = p["width_m"] * p["length_m"] / np.cos(np.radians(p["slope_deg"]))
        assert area == pytest.approx(p["points"] * p["spacing_m"] ** 2, rel=1e-6)
        assert p["spacing_m"] > p["resolution_m"]
        assert _inside(p["length_m"] / p["width_m"], "aspect")
        sc = p["scanner"]
        assert _inside(sc["distance_m"], "distance_m")
        assert _inside(sc["height_m"], "scanner_height_m")
        assert sc["setups"] in (1, 2)
        if sc["setups"] == 2:
            assert _inside(abs(sc["setup_offset_m"]) / p["width_m"], "setup_offset_frac")
        seen["setups"].add(sc["setups"])
        t = p["terrain"]
        assert _inside(t["roughness_m"], "roughness_m") and _inside(t["roughness_beta"],
                                                                    "roughness_beta")
        assert _inside(t["relief_m"] / p["length_m"], "relief_frac")
        assert _inside(len(t["ledges"]), "ledges")
        seen["ledges"] += len(t["ledges"])
        for ledge in t["ledges"]:
            assert _inside(ledge["height_m"], "ledge_height_m")
            assert _inside(ledge["width_m"], "ledge_width_m")
        s = p["slide"]
        assert 0.1 - 1e-9 <= s["max_m"] <= min(5.0, 0.5 * min(s["a"], s["b"])) + 1e-9
        for key in ("veer_deg", "strain", "sink"):
            assert _inside(s[key], f"slide_{key}")
        assert _inside(len(p["blocks"]), "blocks")
        seen["blocks"].add(len(p["blocks"]))
        for b in p["blocks"]:
            su, sv = b["size_m"]
            assert _inside(su / min(p["width_m"], p["length_m"]), "block_size_frac")
            assert _inside(su / sv, "block_aspect")
            assert _inside(b["move_m"], "block_move_m")
            assert _inside(abs(b["rotation_deg"]), "block_rotation_deg")
            assert 0 < b["thickness_m"] <= min(3.0, 0.5 * sv)
            assert _inside(b["edge_m"] / sv, "block_edge_frac")
        assert len(p["boulder_groups"]) <= RANGES["boulder_groups"][1]
        for g in p["boulder_groups"]:
            assert _inside(g["burial"], "boulder_burial")
            assert _inside(g["move_m"], "boulder_move_m") and _inside(g["roll_deg"],
                                                                      "boulder_roll_deg")
            if g["still"]:
                assert g["move_m"] == 0 and g["roll_deg"] == 0
            seen["still"].add(g["still"])
            assert len(g["members"]) == 1 or _inside(len(g["members"]), "cluster_members")
            seen["clusters"] += len(g["members"]) > 1
            for m in g["members"]:
                assert 0.5 - 1e-9 <= m["size_m"] <= 4.0 + 1e-9 and m["shape"] in SHAPES
                seen["shapes"].add(m["shape"])
        c = p["clutter"]
        assert c["cover"] == 0 or _inside(c["cover"], "clutter_cover")
        seen["clutter"] += c["shrubs"] > 0
        for key in ("shrub_growth", "leaf_jitter_m", "shrub_turnover"):
            assert _inside(c[key.removeprefix("shrub_")], key)
    # the family varies: every option occurs over 20 draws
    assert seen["setups"] == {1, 2} and seen["still"] == {True, False}
    assert seen["shapes"] == set(SHAPES) and len(seen["blocks"]) >= 2
    assert seen["ledges"] > 0 and seen["clusters"] > 0 and 0 < seen["clutter"] < 20
    # ... and spreads over its ranges
    res = [p["resolution_m"] for p in draws]
    assert min(res) < 0.07 and max(res) > 0.2
    assert np.ptp([p["slope_deg"] for p in draws]) > 20
    assert {"resolution_m", "points"} <= LOG_UNIFORM


def test_random_parameters_repeat_per_seed_and_differ_between_seeds():
    a, b = (draw_parameters(np.random.default_rng(7)) for _ in range(2))
    assert a == b
    c = draw_parameters(np.random.default_rng(8))
    assert c["resolution_m"] != a["resolution_m"] and c["slope_deg"] != a["slope_deg"]


def test_random_scene_files_parameters_and_regions(random_scene):
    info = json.loads((random_scene / "scene.json").read_text())
    for name in ("source.laz", "target.laz", "truth.laz", "stations.csv"):
        assert (random_scene / name).is_file()
    assert not (random_scene / "images").exists()
    assert info["preset"] == "random" and info["seed"] == RANDOM_SEED
    # scene.json records the drawn parameters, exactly as the sampler draws them
    p = info["random_parameters"]
    assert p == json.loads(json.dumps(draw_parameters(np.random.default_rng(RANDOM_SEED))))
    assert len(info["setups"]["epoch1"]) == p["scanner"]["setups"] == 2
    n = info["points"]["source"]
    assert abs(n - p["points"]) < 0.05 * p["points"]
    assert 0.6 < info["mean_resolution_m"] / p["resolution_m"] < 1.4
    assert info["regions"]["6"] == "still_boulder" and info["regions"]["254"] == "clutter"
    assert not {"still_boulder", "clutter"} & set(info["moving_regions"])
    cloud, d, level = read_dvf(random_scene / "truth.laz")
    region = cloud.dims["Region"]
    for code in (0, 1, 2, 3, 6, 254, 255):
        assert (region == code).sum() > 0, code
    # clutter has no truth, like outliers; everything else has one
    none = np.isin(region, (254, 255))
    assert np.isnan(d[none]).all() and (level[none] == 0).all()
    assert np.isfinite(d[~none]).all() and (level[~none] == 1).all()
    assert np.abs(d[region == 0]).max() < 0.02 and np.median(np.abs(d[region == 0])) == 0
    slide = np.linalg.norm(d[region == 1], axis=1)
    assert slide.max() <= info["scene"]["slide_max_displacement"] + 1e-9
    assert slide.max() > 0.5 * p["slide"]["max_m"]


def _by_nearest(xyz, centres):
    return np.argmin(np.linalg.norm(xyz[:, None, :2] - np.asarray(centres)[None, :, :2], axis=2),
                     axis=1)


def test_random_scene_rigid_parts_and_still_boulders(random_scene):
    """Blocks and boulder groups move by the rigid motion scene.json records; still boulders
    move exactly with the ground at their base (zero relative motion)."""
    info = json.loads((random_scene / "scene.json").read_text())
    cloud, d, _ = read_dvf(random_scene / "truth.laz")
    region = cloud.dims["Region"]
    xyz = cloud.xyz - np.asarray(info["origin"])
    parts = [(2, b["centre"], b, np.asarray(b["translation"]))
             for b in info["scene"]["rigid_blocks"]]
    parts += [(6 if g["still"] else 3, g["pivot"], g, np.asarray(g["translation"]))
              for g in info["scene"]["boulders"]]
    assert {code for code, *_ in parts} == {2, 3, 6}
    checked = 0
    for code in (2, 3, 6):
        mine = [q for q in parts if q[0] == code]
        sel = np.flatnonzero(region == code)
        owner = _by_nearest(xyz[sel], [q[1] for q in mine])
        for k, (_, centre, rec, t) in enumerate(mine):
            idx = sel[owner == k]
            if not len(idx):
                continue
            R = np.asarray(rec["rotation"])
            pred = (xyz[idx] - centre) @ (R - np.eye(3)).T + t
            # the measured points carry range noise, which the rotation turns by its angle
            tol = 2 * np.sin(np.radians(rec["rotation_deg"]) / 2) * 0.05 + 1e-6
            assert np.abs(pred - d[idx]).max() < tol
            if code == 6:
                np.testing.assert_allclose(d[idx], np.broadcast_to(rec["base_displacement"],
                                                                   (len(idx), 3)), atol=1e-9)
                assert rec["rotation_deg"] == 0 and rec["own_translation"] == [0, 0, 0]
            checked += 1
    assert checked >= 3
    # still boulders on the slide ride on it: they move like the visible ground around them
    from scipy.spatial import cKDTree

    ground = np.flatnonzero(np.isin(region, (0, 1, 4, 5)))
    tree = cKDTree(xyz[ground, :2])
    riding = 0
    for g, drawn in zip(info["scene"]["boulders"], info["random_parameters"]["boulder_groups"]):
        base = np.asarray(g["base_displacement"])
        if not g["still"] or np.linalg.norm(base) < 0.05:
            continue
        size = max(m["size_m"] for m in drawn["members"])
        near = ground[tree.query_ball_point(g["pivot"][:2], 0.6 * size + 1.0)]
        assert np.linalg.norm(np.median(d[near], axis=0) - base) < 0.2 * np.linalg.norm(base)
        riding += 1
    assert riding >= 2
    # a block fits one rigid motion whose angle is the recorded one
    block = info["scene"]["rigid_blocks"][0]
    sel = np.flatnonzero(region == 2)
    sel = sel[_by_nearest(xyz[sel], [b["centre"] for b in info["scene"]["rigid_blocks"]]) == 0]
    p = xyz[sel] - xyz[sel].mean(0)
    R, _ = _rigid_fit(p, p + d[sel])
    angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert angle == pytest.approx(block["rotation_deg"], abs=0.05)


def test_random_scene_scores_leave_clutter_out(random_scene):
    from dvf_geo.products.evaluate import evaluate

    region = read_dvf(random_scene / "truth.laz")[0].dims["Region"]
    report = evaluate(random_scene / "truth.laz", random_scene)
    assert "clutter" not in report["regions"] and "outlier" not in report["regions"]
    assert report["regions"]["still_boulder"]["n_points"] == (region == 6).sum()
    assert report["source_points"] == (~np.isin(region, (254, 255))).sum()
    for scores in [report["overall"], *report["regions"].values()]:
        assert scores["accurate_coverage"] == 1.0 and scores["epe_p90"] == 0.0


def test_random_scene_same_seed_same_scene(random_scene, tmp_path):
    info = simulate(tmp_path / "again", "random", seed=RANDOM_SEED, images=False)
    assert info["points"] == json.loads((random_scene / "scene.json").read_text())["points"]
    for name in ("source.laz", "target.laz", "truth.laz"):
        assert (tmp_path / "again" / name).read_bytes() == (random_scene / name).read_bytes()


def test_docs_list_every_random_range():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "simulator.md").read_text()
    for key, (lo, hi) in RANGES.items():
        assert f"| `{key}` | {lo:g} – {hi:g} |" in doc, key


def test_random_clutter_is_not_the_same_surface_in_both_epochs():
    from dvf_geo.simulate.random_scene import build_random_scene, mesh_grid

    rng = np.random.default_rng(RANDOM_SEED)
    p = draw_parameters(rng)
    scene = build_random_scene(p, mesh_grid(p), rng)
    clutter = next(s for s in scene.surfaces if s.name == "clutter")
    terrain = scene.surfaces[0]
    assert (clutter.region == 254).all() and scene.info["shrubs"] == p["clutter"]["shrubs"]
    v1, v2 = clutter.v1.reshape(-1, 3, 3), clutter.v2.reshape(-1, 3, 3)
    def area(v):
        return np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)

    both = (area(v1) > 0) & (area(v2) > 0)
    # shrubs come and go (collapsed in one epoch), the rest regrow and their leaves move
    assert (~both).any() and both.mean() > 0.5
    motion = (v2 - v1)[both].reshape(-1, 3)
    ground = np.abs(terrain.v2 - terrain.v1).max()
    assert np.std(motion - motion.mean(0), axis=0).max() > 0.3 * p["clutter"]["leaf_jitter_m"]
    assert np.abs(motion).max() > ground + p["clutter"]["leaf_jitter_m"]
