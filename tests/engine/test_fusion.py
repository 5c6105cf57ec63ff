"""2D-3D fusion: image selection, crops, lifting, pose offsets, anchored ICP, modes, bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dvf_geo.camera import CameraModel, ImagePose, project, read_colmap_model, write_colmap_model
from dvf_geo.config import RunConfig, from_dict
from dvf_geo.engine.coarse2d import LiftedMatches, _Geometry, _Lifter, _pose_offset, patch_votes
from dvf_geo.engine.fine import Anchors, icp
from dvf_geo.engine.views import View, crop_pairs, crop_windows, load_image_set, select_images
from dvf_geo.errors import CameraModelError, InputError
from dvf_geo.io import read_points
from dvf_geo.products.laz import read_dvf
from dvf_geo.workflow.run import run


def _images(scene, epoch="source"):
    return load_image_set(scene / "images" / epoch, scene / "cameras" / epoch)


def _run_args(scene):
    return {f"{e}_{k}": scene / ("images" if k == "images" else "cameras") / e
            for e in ("source", "target") for k in ("images", "cameras")}


def _normals_up(n):
    return np.tile([0.0, 0.0, 1.0], (n, 1))


# ---------------------------------------------------------------- views


def test_crop_windows_cover_the_image_with_overlap():
    wins = crop_windows(2560, 1920, (1280, 960), 0.5)
    assert len(wins) == 9                                   # the paper's 3 x 3 crops
    assert wins[0] == (0, 0, 1280, 960) and wins[-1] == (1280, 960, 2560, 1920)
    assert crop_windows(640, 480, (1280, 960), 0.5) == [(0, 0, 640, 480)]
    cover = np.zeros((1440, 1920), bool)
    for x0, y0, x1, y1 in crop_windows(1920, 1440, (1280, 960), 0.5):
        cover[y0:y1, x0:x1] = True
    assert cover.all()


def test_select_images_by_visible_points(tiny_scene):
    cloud = read_points(tiny_scene / "source.laz")
    images = _images(tiny_scene)
    origin = cloud.xyz.min(axis=0)
    xyz = cloud.xyz[::5] - origin
    best = select_images(xyz, images, origin, 0.5, k=1)
    every = select_images(xyz, images, origin, 0.5, k=0)
    assert len(best) == 1 and 1 <= len(every) <= len(images.model.images)
    counts = [v.visible.sum() for v in select_images(xyz, images, origin, 0.5, k=99)]
    assert best[0].visible.sum() == max(counts)
    assert every[0].image_id == best[0].image_id           # greedy starts with the best
    # the z-buffer hides part of what projects into the image
    assert best[0].visible.sum() < np.isfinite(best[0].uv[:, 0]).sum()


def test_crop_pairs_only_see_the_same_ground(tiny_scene):
    cloud = read_points(tiny_scene / "source.laz")
    origin = cloud.xyz.min(axis=0)
    xyz = cloud.xyz[::5] - origin
    sv = select_images(xyz, _images(tiny_scene), origin, 0.5, k=0)
    tv = select_images(xyz, _images(tiny_scene, "target"), origin, 0.5, k=0)
    pairs = crop_pairs(sv, tv, xyz, (160, 120), 0.5, 0.3)
    n_all = sum(len(crop_windows(v.camera.width, v.camera.height, (160, 120), 0.5))
                for v in sv) * sum(len(crop_windows(v.camera.width, v.camera.height,
                                                    (160, 120), 0.5)) for v in tv)
    assert 0 < len(pairs) < n_all / 3                      # never all against all
    assert all(p.share > 0 for p in pairs)
    # a source crop is paired with the target crop of the same place in the same image
    same = [p for p in pairs if p.source.name.split("_")[1] == p.target.name.split("_")[1]
            and p.source_window == p.target_window]
    assert same


# ---------------------------------------------------------------- lifting


def _flat_scene():
    """A horizontal rough-free plane seen by one camera looking down from 30 m."""
    g = np.arange(-10, 10.01, 0.25)
    x, y = np.meshgrid(g, g)
    xyz = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    from dvf_geo.camera import Camera
    cam = Camera(1, "PINHOLE", 640, 480, np.array([800.0, 800.0, 319.5, 239.5]))
    R = np.diag([1.0, -1.0, -1.0])                           # looking down
    pose = ImagePose.from_center(1, R, [0.0, 0.0, 30.0], 1, "a.png")
    proj = project(xyz, cam, pose)
    return xyz, View(1, cam, pose, proj.uv, proj.valid)


def test_lifting_finds_the_surface_point_of_a_pixel():
    xyz, view = _flat_scene()
    lift = _Lifter(view, xyz, _normals_up(len(xyz)), 0.25)
    truth = np.array([[1.13, -2.07, 0.0], [4.4, 3.3, 0.0]])
    uv = project(truth, view.camera, view.pose).uv
    idx, X = lift(uv, 5.0)
    assert (idx >= 0).all()
    np.testing.assert_allclose(X, truth, atol=1e-6)        # exact on a plane, sub-voxel
    far, _ = lift(np.array([[-100.0, -100.0]]), 5.0)
    assert far[0] == -1                                     # outside the pixel threshold


def test_pose_offset_is_measured_against_the_geometry(tiny_scene):
    cloud = read_points(tiny_scene / "source.laz")
    origin = cloud.xyz.min(axis=0)
    from dvf_geo.engine.partition import partition

    xyz = cloud.xyz[::2] - origin
    _, normals, _ = partition(xyz, 0.5, RunConfig().partition)
    geo = _Geometry(xyz, normals, xyz, normals, cKDTree(xyz), 0.5)
    view = select_images(xyz, _images(tiny_scene), origin, 0.5, k=1)[0]
    lift = _Lifter(view, xyz, normals, 0.5)
    rng = np.random.default_rng(0)
    pts = np.flatnonzero(view.visible)[::3]
    uv_s = view.uv[pts]
    # stable ground, the target image's pose off by (2, -1.5) px
    off_true = np.array([2.0, -1.5])
    uv_t = uv_s + off_true
    i, P = lift(uv_s, 3.0)
    j, Q = lift(uv_t, 3.0)
    ok = (i >= 0) & (j >= 0)
    off = _pose_offset(P[ok], Q[ok], uv_t[ok], view, geo, rng)
    np.testing.assert_allclose(off.shift, off_true, atol=0.5)
    # the bootstrap's standard error: small, and covers the error made
    sd = np.sqrt(np.diag(off.cov))
    assert np.all(sd < 0.5) and np.all(np.abs(off.shift - off_true) <= 3 * sd + 0.05)


def test_pose_offset_is_measured_again_until_what_is_left_is_noise(monkeypatch):
    """A measurement that recovers only half of what is left is repeated from the pixels it
    corrects, while what is left exceeds its own 95 % region; the uncertainty is the last
    measurement's."""
    import dvf_geo.engine.coarse2d as c2d

    true, calls = np.array([4.0, -2.0]), []

    def half(P, Q, uv_c, view, geo, rng):
        calls.append(1)
        left = true - (uv_t - uv_c)[0]
        return c2d.PoseOffset(0.5 * left, np.eye(2) * 0.2 ** 2)

    monkeypatch.setattr(c2d, "_pose_offset", half)
    uv_t = np.zeros((30, 2))
    idx, pts = np.zeros(30, np.int64), np.zeros((30, 3))
    got, _, _ = c2d._measure_pose(pts, uv_t, idx, idx, pts, lambda uv, thr: (idx, pts), None,
                                  None, 5.0, np.random.default_rng(0))
    # steps (2, -1), (1, -0.5), (0.5, -0.25): χ² 31 and 7.8 > 5.99, kept; (0.25, -0.125):
    # χ² 1.95, what is left is noise, not added
    np.testing.assert_allclose(got.shift, [3.5, -1.75])
    assert len(calls) == 4
    np.testing.assert_allclose(got.cov, np.eye(2) * 0.04)


def test_pose_offset_is_not_measured_on_flat_ground():
    """A plane shows no offset of its image's pose: None (the pair's matches then anchor
    nothing), not an offset of zero."""
    xyz, view = _flat_scene()
    nrm = _normals_up(len(xyz))
    geo = _Geometry(xyz, nrm, xyz, nrm, cKDTree(xyz), 0.25)
    lift = _Lifter(view, xyz, nrm, 0.25)
    uv_s = view.uv[np.flatnonzero(view.visible)[::7]]
    i, P = lift(uv_s, 3.0)
    j, Q = lift(uv_s + [2.0, -1.5], 3.0)
    ok = (i >= 0) & (j >= 0)
    assert ok.sum() > 100
    assert _pose_offset(P[ok], Q[ok], uv_s[ok] + [2.0, -1.5], view, geo,
                        np.random.default_rng(0)) is None


def test_patch_votes_need_the_minimum():
    lab_s = np.array([0, 0, 0, 1, 1])
    lab_t = np.array([5, 5, 6, 7])
    e = np.zeros((0, 3))
    lm = LiftedMatches(np.array([0, 1, 2, 3, 4, 0]), np.array([0, 1, 2, 3, 3, 2]), e, e, e)
    s, t, votes = patch_votes(lab_s, lab_t, lm, min_votes=2)
    assert s.tolist() == [0, 1] and t.tolist() == [5, 7] and votes.tolist() == [2, 2]
    s, _, _ = patch_votes(lab_s, lab_t, lm, min_votes=3)
    assert len(s) == 0


def test_anchors_fix_the_in_plane_motion_of_a_flat_patch():
    xyz, _ = _flat_scene()
    patch = xyz[np.linalg.norm(xyz[:, :2], axis=1) < 3]
    truth = np.array([0.6, -0.4, 0.05])
    tgt = xyz + truth
    tree = cKDTree(tgt)
    g = np.zeros(len(patch), np.int64)
    R0, t0 = np.eye(3)[None], np.array([[0.3, -0.1, 0.0]])   # roughly right, from images
    _, t_plain, _, _ = icp(patch, g, R0, t0, tree, tgt, 10, 1.0, 0.4, _normals_up(len(tgt)))
    assert np.abs(t_plain[0, :2] - truth[:2]).max() > 0.1     # the plane cannot tell
    a = patch[::7]
    anchors = Anchors(a, a + truth + np.random.default_rng(0).normal(0, 0.05, a.shape),
                      np.zeros(len(a), np.int64), 0.1, 1.0)
    R, t, frac, _ = icp(patch, g, R0, t0, tree, tgt, 10, 1.0, 0.4, _normals_up(len(tgt)),
                        anchors)
    np.testing.assert_allclose(t[0], truth, atol=0.03)
    assert frac[0] > 0.9
    agree, total = anchors.agreement(R, t)
    assert agree[0] == total[0] == len(a)


def test_the_lift_jacobian_is_the_ground_sampling_of_the_view():
    """A pixel's step moves its surface point by the view's ground sampling there: the
    Jacobian agrees with lifting the neighbouring pixels."""
    xyz, view = _flat_scene()
    lift = _Lifter(view, xyz, _normals_up(len(xyz)), 0.25)
    uv = project(np.array([[1.13, -2.07, 0.0], [4.4, 3.3, 0.0]]), view.camera, view.pose).uv
    idx, X = lift(uv, 5.0)
    J = lift.jacobian(uv, idx)
    for k, e in enumerate(np.eye(2)):
        _, Xe = lift(uv + e, 5.0)
        np.testing.assert_allclose(J[:, :, k], Xe - X, atol=1e-6)
    assert np.all(np.abs(J[:, 2, :]) < 1e-9)                # along the plane only


def test_anchored_motion_counts_only_beyond_the_pose_uncertainty():
    """Images that move a flat patch along its surface by less than their pose offset's
    95 % region show no motion (the least translation stands); by more, they do. A
    difference along the normal is the geometry's, not the images'."""
    rng = np.random.default_rng(3)
    a = rng.uniform(-2, 2, (30, 3)) * [1, 1, 0]
    pose = np.tile(np.diag([0.05, 0.05, 0.0]) ** 2, (30, 1, 1))    # 5 cm along the surface
    eye, zero = np.eye(3)[None], np.zeros((1, 3))
    centre, up = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    for shift, shows in (([0.04, 0.03, 0.0], False), ([0.0, 0.0, 0.3], False),
                         ([0.3, -0.1, 0.0], True)):
        q = a + shift + rng.normal(0, 0.01, a.shape)
        anchors = Anchors(a, q, np.zeros(30, np.int64), 0.1, 1.0, pose)
        got = anchors.show_motion(np.ones(30, bool), eye, np.array([shift], float), eye, zero,
                                  centre, up)
        assert got[0] == shows, shift
    # with exact poses, the anchors' own spread over their number decides
    exact = Anchors(a, a + [0.04, 0.03, 0.0] + rng.normal(0, 0.01, a.shape),
                    np.zeros(30, np.int64), 0.1, 1.0)
    assert exact.show_motion(np.ones(30, bool), eye, np.array([[0.04, 0.03, 0.0]]), eye,
                             zero, centre, up)[0]


# ---------------------------------------------------------------- end to end


FAST = {"images": {"matcher": "sift", "crop_size": [320, 240]}}


def test_fusion_run_uses_the_images(tiny_scene, tmp_path):
    info = run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "f",
               from_dict(FAST), **_run_args(tiny_scene))
    assert info["mode"] == "fusion"                        # the default when images are given
    stats = info["tiles"][0]["stats"]
    assert stats["images"]["kept"] > 50 and stats["images"]["crop_pairs"] >= 1
    assert "image_matching" in info["timings_s"]
    # the pose offsets measured where the relief shows them; an image pair where it does
    # not (None) lifts nothing: its unknown offset would bias every one of its motions
    offsets = stats["images"]["pose_offsets"]
    assert any(v is not None for v in offsets.values())
    rj = json.loads((tmp_path / "f" / "run.json").read_text())
    assert rj["images"]["source"]["images"] == len(_images(tiny_scene).model.images)
    assert rj["config"]["images"]["matcher"] == "sift"
    # with every pair used as it is (no offsets measured), flat patches are anchored
    loose = run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "g",
                from_dict({"images": {**FAST["images"], "correct_poses": False}}),
                **_run_args(tiny_scene))
    assert loose["tiles"][0]["stats"]["images"]["lifted"] > stats["images"]["lifted"]
    cloud, d, level = read_dvf(tmp_path / "g" / "displacements.laz")
    assert cloud.dims["DVFImage"].sum() > 0                # some motions anchored by images


def test_2d_and_3d_modes(tiny_scene, tmp_path):
    cfg2 = from_dict({**FAST, "mode": "2d"})
    info = run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "2d", cfg2,
               **_run_args(tiny_scene))
    st = info["tiles"][0]["stats"]
    assert info["mode"] == "2d" and st["keypoints"] == [0, 0] and st["point_matches"] == 0
    assert info["counts"]["estimated_points"] > 0
    info3 = run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "3d",
                from_dict({"mode": "3d"}), **_run_args(tiny_scene))
    assert info3["mode"] == "3d" and "images" not in info3["tiles"][0]["stats"]


# ---------------------------------------------------------------- bad input


@pytest.fixture()
def scene_copy(tiny_scene, tmp_path):
    out = tmp_path / "scene"
    for sub in ("images", "cameras"):
        shutil.copytree(tiny_scene / sub, out / sub)
    for f in ("source.laz", "target.laz"):
        (out / f).symlink_to(tiny_scene / f)
    return out


def _run(scene, out, cfg=None, **kw):
    args = _run_args(scene) | kw
    return run(scene / "source.laz", scene / "target.laz", out, cfg or from_dict(FAST), **args)


def test_missing_listed_image(scene_copy, tmp_path):
    victim = sorted((scene_copy / "images" / "target").iterdir())[0]
    victim.unlink()
    with pytest.raises(CameraModelError, match="does not exist") as exc:
        _run(scene_copy, tmp_path / "o")
    assert victim.name in str(exc.value) and "\n" not in str(exc.value)
    assert not (tmp_path / "o" / "displacements.laz").exists()


def test_image_of_the_wrong_size(scene_copy, tmp_path):
    import cv2

    victim = sorted((scene_copy / "images" / "source").iterdir())[0]
    cv2.imwrite(str(victim), np.zeros((10, 20, 3), np.uint8))
    with pytest.raises(CameraModelError, match="20x10 pixels but camera"):
        _run(scene_copy, tmp_path / "o")


def test_unreadable_image(scene_copy, tmp_path):
    victim = sorted((scene_copy / "images" / "source").iterdir())[0]
    victim.write_bytes(b"not an image at all")
    with pytest.raises(CameraModelError, match="cannot read image") as exc:
        _run(scene_copy, tmp_path / "o")
    assert victim.name in str(exc.value)


def test_model_for_one_epoch_only(tiny_scene, tmp_path):
    with pytest.raises(InputError, match="missing --target-images, --target-cameras"):
        run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "o",
            source_images=tiny_scene / "images" / "source",
            source_cameras=tiny_scene / "cameras" / "source")
    with pytest.raises(InputError, match="mode fusion needs"):
        run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "o",
            from_dict({"mode": "fusion"}))


def _blind_cameras(scene):
    """Lift every target camera 5 km up: the scene leaves their field of view."""
    model = read_colmap_model(scene / "cameras" / "target")
    images = {i: ImagePose.from_center(i, p.R, p.center + [0, 0, 5000.0], p.camera_id, p.name)
              for i, p in model.images.items()}
    write_colmap_model(scene / "cameras" / "target", CameraModel(model.cameras, images))


def test_cameras_that_see_nothing_fall_back_to_3d(scene_copy, tmp_path):
    _blind_cameras(scene_copy)
    logged = []
    info = _run(scene_copy, tmp_path / "o", log=logged.append)
    assert info["mode"] == "3d" and "sees any point" in info["images"]["fallback"]
    assert any("falling back to 3d" in m for m in logged)
    rj = json.loads((tmp_path / "o" / "run.json").read_text())
    assert rj["images"]["fallback"] and rj["mode"] == "3d"
    with pytest.raises(InputError, match="no camera sees any point"):
        _run(scene_copy, tmp_path / "o2", from_dict({**FAST, "mode": "2d"}))


def test_cli_bad_images_is_one_line(scene_copy, tmp_path):
    from click.testing import CliRunner

    from dvf_geo.cli import main

    victim = sorted((scene_copy / "images" / "target").iterdir())[0]
    victim.unlink()
    args = ["run", "--source", str(scene_copy / "source.laz"), "--target",
            str(scene_copy / "target.laz"), "--out", str(tmp_path / "o")]
    for k, v in _run_args(scene_copy).items():
        args += ["--" + k.replace("_", "-"), str(v)]
    res = CliRunner().invoke(main, args)
    assert res.exit_code != 0
    line = res.output.strip()
    assert line.startswith("dvfgeo: error:") and "\n" not in line and victim.name in line


def test_tiled_fusion_run(tiny_scene, tmp_path):
    cfg = from_dict({**FAST, "tiling": {"max_points_per_tile": 8000}, "max_displacement": 5.0})
    info = run(tiny_scene / "source.laz", tiny_scene / "target.laz", tmp_path / "t", cfg,
               **_run_args(tiny_scene))
    done = [t for t in info["tiles"] if t["status"] == "done"]
    assert len(info["tiles"]) >= 3 and done
    assert all("images" in t["stats"] for t in done)        # every tile selects its images
    assert sum(t["stats"]["images"].get("kept", 0) for t in done) > 0
    cloud, d, level = read_dvf(tmp_path / "t" / "displacements.laz")
    assert (cloud.dims["DVFTile"] >= 0).all() and (level > 0).mean() > 0.5
