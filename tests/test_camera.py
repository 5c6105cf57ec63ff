"""Tests of dvf_geo.camera: models, poses, I/O, projection, visibility."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dvf_geo.camera import (Camera, CameraModel, ImagePose, image_fov_points_count,
                            pixel_to_ray, project, read_colmap_model, read_image,
                            visible, write_colmap_model)
from dvf_geo.errors import CameraModelError

LV95 = np.array([2_600_123.456, 1_200_654.321, 1500.25])
W, H = 2000, 1500
PARAMS = {
    "SIMPLE_PINHOLE": [1500.0, 1000.3, 749.1],
    "PINHOLE": [1500.0, 1510.0, 1000.3, 749.1],
    "SIMPLE_RADIAL": [1500.0, 1000.3, 749.1, -0.08],
    "RADIAL": [1500.0, 1000.3, 749.1, -0.12, 0.03],
    "OPENCV": [1500.0, 1510.0, 1000.3, 749.1, -0.12, 0.03, 3e-4, -2e-4],
}


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def looking_north() -> np.ndarray:
    """World-to-camera rotation of a level camera looking north (x east, y down)."""
    return np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


@pytest.mark.parametrize("model", list(PARAMS))
def test_project_ray_roundtrip(model: str) -> None:
    rng = np.random.default_rng(1)
    cam = Camera(1, model, W, H, np.array(PARAMS[model]))
    pose = ImagePose.from_center(1, random_rotation(rng), LV95, 1, "a.jpg")
    n = 5000
    xy = np.column_stack([rng.uniform(-0.62, 0.62, n), rng.uniform(-0.47, 0.47, n)])
    z = rng.uniform(2.0, 300.0, n)
    pts = pose.camera_to_world(np.column_stack([xy * z[:, None], z]))
    proj = project(pts, cam, pose)
    assert proj.valid.all()
    np.testing.assert_allclose(proj.depth, z, atol=1e-8)
    origins, dirs = pixel_to_ray(proj.uv, cam, pose)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-14)
    rel = pts - origins
    perp = rel - np.sum(rel * dirs, axis=1, keepdims=True) * dirs
    assert np.max(np.linalg.norm(perp, axis=1)) < 1e-6
    assert np.all(np.sum(rel * dirs, axis=1) > 0)
    # distort / undistort round trip, incl. the image corners
    xd = cam.distort(xy)
    assert np.max(np.abs(cam.undistort(xd) - xy)) < 1e-12
    corners = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [-0.5, H - 0.5], [W - 0.5, H - 0.5]])
    xy_c = cam.pixel_to_normalized(corners)
    assert np.max(np.abs(cam.normalized_to_pixel(xy_c) - corners)) < 1e-9
    # the distortion formulas agree with OpenCV's (k1, k2, p1, p2) model
    k = np.zeros(4)
    first = {"SIMPLE_RADIAL": 3, "RADIAL": 3, "OPENCV": 4}.get(model)
    if first is not None:
        k[: len(PARAMS[model]) - first] = PARAMS[model][first:]
    uv_cv, _ = cv2.projectPoints(np.column_stack([xy, np.ones(n)]), np.zeros(3), np.zeros(3),
                                 cam.K, k)
    assert np.max(np.abs(uv_cv[:, 0] - cam.normalized_to_pixel(xy))) < 1e-6
    cx = PARAMS[model][1 if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL") else 2]
    assert cam.K[0, 2] == cx and cam.K[2, 2] == 1.0


def test_camera_param_count_and_model_checked() -> None:
    with pytest.raises(CameraModelError, match="takes 4 parameters"):
        Camera(1, "PINHOLE", W, H, np.array([1.0, 2.0, 3.0]))
    with pytest.raises(CameraModelError, match="unknown camera model"):
        Camera(1, "FISHEYE", W, H, np.array([1.0, 2.0, 3.0]))
    cam = Camera(1, "PINHOLE", W, H, np.array([1500.0, 1510.0, 999.5, 749.5]))
    np.testing.assert_array_equal(cam.K, [[1500, 0, 999.5], [0, 1510, 749.5], [0, 0, 1]])


def test_pixel_bounds_convention() -> None:
    cam = Camera(1, "PINHOLE", 4, 3, np.array([1.0, 1.0, 0.0, 0.0]))
    uv = np.array([[-0.5, -0.5], [3.49, 2.49], [3.5, 0.0], [0.0, 2.5], [-0.51, 0.0]])
    np.testing.assert_array_equal(cam.in_image(uv), [True, True, False, False, False])


def test_pose_from_center_roundtrip() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        R = random_rotation(rng)
        pose = ImagePose.from_center(3, R, LV95, 1, "x.jpg")
        assert np.max(np.abs(pose.R - R)) < 1e-14
        assert np.max(np.abs(pose.center - LV95)) < 1e-8
        assert abs(np.linalg.norm(pose.qvec) - 1.0) < 1e-15 and pose.qvec[0] >= 0
        np.testing.assert_allclose(pose.world_to_camera(LV95[None]), 0.0, atol=1e-8)
        again = ImagePose.from_rotation(3, pose.R, pose.tvec, 1, "x.jpg")
        assert np.max(np.abs(again.center - LV95)) < 1e-8
    # 180 degrees about a (non-axis-aligned) axis: w = 0
    for axis in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]),
                 np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])):
        R = 2.0 * np.outer(axis, axis) - np.eye(3)
        pose = ImagePose.from_center(4, R, LV95, 1, "y.jpg")
        assert abs(pose.qvec[0]) < 1e-15
        assert np.max(np.abs(np.abs(pose.qvec[1:]) - np.abs(axis))) < 1e-15
        assert np.max(np.abs(pose.R - R)) < 1e-15
        assert np.max(np.abs(pose.center - LV95)) < 1e-8
    # independent reference: COLMAP's X_cam = R(q) X + t with scipy's quaternion
    from scipy.spatial.transform import Rotation
    q = rng.normal(size=4)
    t = rng.normal(size=3) * 100
    pose = ImagePose(7, q, t, 1, "r.jpg")
    R_ref = Rotation.from_quat(np.r_[q[1:], q[0]]).as_matrix()
    X = rng.normal(size=(10, 3)) * 50
    np.testing.assert_allclose(pose.world_to_camera(X), X @ R_ref.T + t, atol=1e-9)
    cam = Camera(1, "PINHOLE", 100, 80, np.array([90.0, 95.0, 49.5, 39.5]))
    on_axis = pose.center + 30.0 * R_ref[2]  # the camera's +z axis in the world
    proj = project(on_axis[None], cam, pose)
    np.testing.assert_allclose(proj.uv, [[49.5, 39.5]], atol=1e-9)
    assert proj.valid[0] and abs(proj.depth[0] - 30.0) < 1e-9
    # an unnormalised quaternion is normalised; a non-rotation is refused
    pose = ImagePose(5, np.array([2.0, 0, 0, 0]), np.zeros(3), 1, "z.jpg")
    np.testing.assert_array_equal(pose.R, np.eye(3))
    with pytest.raises(CameraModelError):
        ImagePose.from_center(6, np.diag([1.0, 1.0, -1.0]), LV95, 1, "m.jpg")


def make_model() -> CameraModel:
    rng = np.random.default_rng(3)
    cams = {i: Camera(i, m, W + i, H - i, np.array(PARAMS[m]) * (1 + 1e-7 * rng.random()))
            for i, m in enumerate(PARAMS, start=1)}
    imgs = {}
    for i in range(1, 8):
        q = rng.normal(size=4)
        imgs[i * 10] = ImagePose(i * 10, q / np.linalg.norm(q),
                                 rng.normal(size=3) * 1e6 + 1 / 3, 1 + i % 5,
                                 f"sub/IMG_{i:04d}.JPG")
    return CameraModel(cams, imgs)


def test_read_write_roundtrip(tmp_path) -> None:
    model = make_model()
    write_colmap_model(tmp_path / "m", model)
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["cameras.txt", "images.txt"]
    back = read_colmap_model(tmp_path / "m")
    assert back == model
    assert back.cameras.keys() == model.cameras.keys()
    for k, c in model.cameras.items():
        b = back.cameras[k]
        assert (b.model, b.width, b.height) == (c.model, c.width, c.height)
        np.testing.assert_array_equal(b.params, c.params)
    assert back.images.keys() == model.images.keys()
    for k, p in model.images.items():
        b = back.images[k]
        np.testing.assert_array_equal(b.qvec, p.qvec)
        np.testing.assert_array_equal(b.tvec, p.tvec)
        assert (b.camera_id, b.name) == (p.camera_id, p.name)
        assert back.camera_of(b) is back.cameras[p.camera_id]
    assert back.image_by_name("sub/IMG_0003.JPG").image_id == 30
    # a second write over the first stays exact
    write_colmap_model(tmp_path / "m", back)
    again = read_colmap_model(tmp_path / "m")
    np.testing.assert_array_equal(again.images[70].tvec, model.images[70].tvec)


def test_read_colmap_style_file(tmp_path) -> None:
    (tmp_path / "cameras.txt").write_text(
        "# Camera list\n1 SIMPLE_RADIAL 3072 2304 2559.81 1536 1152 -0.0204\n\n")
    (tmp_path / "images.txt").write_text(
        "# Image list\n# comment\n"
        "1 0.851 0.0815 0.4980 0.1463 -0.37 0.25 3.51 1 P1180141.JPG\n"
        "2362.39 248.498 58396 1784.7 268.254 59027\n"
        "2 0.851 0.0815 0.4980 0.1463 -0.37 0.25 3.51 1 P1180142.JPG\n"
        "\n")
    (tmp_path / "points3D.txt").write_text("garbage that is ignored\n")
    m = read_colmap_model(tmp_path)
    assert list(m.images) == [1, 2] and m.images[2].name == "P1180142.JPG"
    assert m.cameras[1].params[3] == -0.0204


def write_files(d, cameras: str, images: str) -> None:
    d.mkdir(exist_ok=True)
    (d / "cameras.txt").write_text(cameras)
    (d / "images.txt").write_text(images)


GOOD_CAM = "1 PINHOLE 40 30 50 50 19.5 14.5\n"
GOOD_IMG = "1 1 0 0 0 0 0 0 1 a.png\n\n"


@pytest.mark.parametrize("cameras,images,fname,pattern", [
    ("1 FISHEYE_X 40 30 1 2 3\n", GOOD_IMG, "cameras.txt",
     "line 1: unknown camera model 'FISHEYE_X'"),
    ("# c\n1 PINHOLE 40 30 50 50 19.5\n", GOOD_IMG, "cameras.txt", "line 2: model PINHOLE needs 8"),
    ("1 PINHOLE 40 30 50 5o 19.5 14.5\n", GOOD_IMG, "cameras.txt", "line 1: '5o' is not a number"),
    ("1 PINHOLE 40.5 30 50 50 19.5 14.5\n", GOOD_IMG, "cameras.txt", "line 1: '40.5' is not an"),
    (GOOD_CAM + GOOD_CAM, GOOD_IMG, "cameras.txt", "line 2: duplicate camera id 1"),
    (GOOD_CAM, "1 1 0 0 0 0 0 1 a.png\n\n", "images.txt", "line 1: expected 10 fields"),
    (GOOD_CAM, "1 1 0 0 x 0 0 0 1 a.png\n\n", "images.txt", "line 1: 'x' is not a number"),
    (GOOD_CAM, "#\n1 1 0 0 0 0 0 0 7 a.png\n\n", "images.txt",
     "line 2: image 1 refers to unknown camera id 7"),
    (GOOD_CAM, GOOD_IMG + "1 1 0 0 0 0 0 0 1 b.png\n\n", "images.txt",
     "line 3: duplicate image id 1"),
    (GOOD_CAM, "1 0 0 0 0 0 0 0 1 a.png\n\n", "images.txt", "line 1: .*quaternion"),
])
def test_bad_model_files(tmp_path, cameras, images, fname, pattern) -> None:
    write_files(tmp_path, cameras, images)
    with pytest.raises(CameraModelError, match=pattern) as info:
        read_colmap_model(tmp_path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(tmp_path / fname) + ": ")


def test_missing_files_and_images(tmp_path) -> None:
    with pytest.raises(CameraModelError, match="does not exist") as info:
        read_colmap_model(tmp_path / "nope")
    assert str(tmp_path / "nope") in str(info.value)
    (tmp_path / "images.txt").write_text(GOOD_IMG)
    with pytest.raises(CameraModelError) as info:
        read_colmap_model(tmp_path)
    assert str(tmp_path / "cameras.txt") in str(info.value)
    write_files(tmp_path, GOOD_CAM, GOOD_IMG)
    (tmp_path / "imgs").mkdir()
    with pytest.raises(CameraModelError, match="does not exist") as info:
        read_colmap_model(tmp_path, image_dir=tmp_path / "imgs")
    assert str(info.value).startswith(str(tmp_path / "imgs" / "a.png") + ": ")


def test_read_image(tmp_path) -> None:
    write_files(tmp_path, GOOD_CAM, GOOD_IMG)
    (tmp_path / "imgs").mkdir()
    bgr = np.zeros((30, 40, 3), np.uint8)
    bgr[..., 0] = 255  # blue in OpenCV's BGR order
    assert cv2.imwrite(str(tmp_path / "imgs" / "a.png"), bgr)
    model = read_colmap_model(tmp_path, image_dir=tmp_path / "imgs")
    rgb = read_image(tmp_path / "imgs" / "a.png", model.cameras[1])
    assert rgb.shape == (30, 40, 3) and rgb.dtype == np.uint8
    assert (rgb[..., 2] == 255).all() and (rgb[..., 0] == 0).all()
    small = Camera(2, "PINHOLE", 41, 30, np.array([50.0, 50, 20, 14.5]))
    with pytest.raises(CameraModelError, match="40x30 pixels but camera 2 is 41x30") as info:
        read_image(tmp_path / "imgs" / "a.png", small)
    assert str(info.value).startswith(str(tmp_path / "imgs" / "a.png") + ": ")
    for bad in ("missing.png", "broken.png"):
        (tmp_path / "broken.png").write_bytes(b"not an image")
        with pytest.raises(CameraModelError) as info:
            read_image(tmp_path / bad)
        assert str(tmp_path / bad) in str(info.value)


def plane(z: float, x0: float, x1: float, y0: float, y1: float, step: float) -> np.ndarray:
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)])


@pytest.mark.parametrize("model", ["PINHOLE", "OPENCV"])
def test_occlusion(model: str) -> None:
    p = {"PINHOLE": [1000.0, 1000.0, 499.5, 399.5],
         "OPENCV": [1000.0, 1000.0, 499.5, 399.5, -0.05, 0.01, 1e-4, 1e-4]}[model]
    cam = Camera(1, model, 1000, 800, np.array(p))
    pose = ImagePose.from_center(1, looking_north(), LV95, 1, "a.jpg")
    near = plane(10.0, -6.0, 1.0, -5.0, 5.0, 0.02)    # covers u < ~600
    far = plane(20.0, -12.0, 12.0, -10.0, 10.0, 0.04)
    behind = plane(-15.0, -5.0, 5.0, -5.0, 5.0, 0.1)
    pts_cam = np.concatenate([near, far, behind])
    pts = pose.camera_to_world(pts_cam)
    rng = np.random.default_rng(4)
    order = rng.permutation(len(pts))  # the result must not depend on the order
    pts, pts_cam = pts[order], pts_cam[order]
    proj = project(pts, cam, pose)
    vis = visible(pts, cam, pose, cell_px=4)
    z, x = pts_cam[:, 2], pts_cam[:, 0]
    assert not proj.valid[z < 0].any() and not vis[z < 0].any()
    assert np.isnan(proj.uv[z < 0]).all()
    assert not (vis & ~proj.valid).any()
    is_near, is_far = (z == 10.0) & proj.valid, (z == 20.0) & proj.valid
    assert is_near.sum() > 50_000 and vis[is_near].mean() > 0.95
    hidden = is_far & (x < 2.0 - 0.3)
    uncovered = is_far & (x > 2.0 + 0.3)
    assert hidden.sum() > 50_000 and uncovered.sum() > 20_000
    assert not vis[hidden].any()
    assert vis[uncovered].mean() > 0.95
    vis_nb = visible(pts, cam, pose, cell_px=4, neighbours=True)
    assert not vis_nb[hidden].any() and vis_nb[uncovered].mean() > 0.95
    model_ = CameraModel({1: cam}, {1: pose})
    assert image_fov_points_count(pts, model_) == {1: int(proj.valid.sum())}


def test_fold_and_edge_cases() -> None:
    # strong barrel distortion folds back: a point far outside the field of view
    # would land in the image without the domain check
    cam = Camera(1, "SIMPLE_RADIAL", 1000, 800, np.array([800.0, 499.5, 399.5, -0.3]))
    pose = ImagePose.from_center(1, np.eye(3), LV95, 1, "a.jpg")
    x_far = 1.7
    assert cam.in_image(cam.normalized_to_pixel(np.array([[x_far, 0.0]])))[0]
    pts = LV95 + np.array([[x_far * 10, 0, 10], [0.1, 0.1, 10], [1.0, 1.0, 1e-300],
                           [1.0, 1.0, 0.0], [np.nan, 0, 10], [0.0, 0.0, -1e-12]])
    with np.errstate(all="raise"):
        proj = project(pts, cam, pose)
    np.testing.assert_array_equal(proj.valid, [False, True, False, False, False, False])
    assert visible(np.empty((0, 3)), cam, pose).shape == (0,)
    with pytest.raises(CameraModelError, match=r"shape \(N, 3\)"):
        project(np.zeros((3, 2)), cam, pose)


def test_missing_points2d_lines_detected(tmp_path) -> None:
    write_files(tmp_path, GOOD_CAM, "1 1 0 0 0 0 0 0 1 a.png\n2 1 0 0 0 0 0 0 1 b.png\n")
    with pytest.raises(CameraModelError, match="line 2: expected the POINTS2D line"):
        read_colmap_model(tmp_path)
