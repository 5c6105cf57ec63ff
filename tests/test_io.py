"""Point cloud I/O: float64 round trips, extra bytes, COPC bounds, real scans, bad files."""

from __future__ import annotations

import numpy as np
import pytest
from pyproj import CRS

from conftest import shared
from dvf_geo.errors import PointCloudError
from dvf_geo.io import PointCloud, read_points, write_points
from dvf_geo.io.copc import write_copc


def _lv95_cloud(n: int = 5000, seed: int = 0) -> PointCloud:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(0, 500, (n, 3)) + [2_600_000.0, 1_200_000.0, 1500.0]
    xyz += rng.uniform(0, 1e-3, (n, 3))  # sub-millimetre detail that float32 would lose
    rgb = rng.integers(0, 256, (n, 3)).astype(np.float32) / 255
    return PointCloud(xyz=xyz, rgb=rgb, intensity=rng.integers(0, 65535, n).astype(np.uint16),
                      classification=rng.integers(0, 10, n).astype(np.uint8),
                      crs=CRS.from_epsg(2056), rgb_max=255)


@pytest.mark.parametrize("suffix", [".las", ".laz", ".ply"])
def test_lv95_round_trip_to_1mm(tmp_path, suffix):
    cloud = _lv95_cloud()
    path = write_points(tmp_path / f"c{suffix}", cloud)
    back = read_points(path)
    assert back.xyz.dtype == np.float64
    assert np.abs(back.xyz - cloud.xyz).max() < 1e-3
    assert back.crs.to_epsg() == 2056
    np.testing.assert_allclose(back.rgb, cloud.rgb, atol=1 / 255 / 2)
    np.testing.assert_array_equal(back.intensity, cloud.intensity)
    np.testing.assert_array_equal(back.classification, cloud.classification)
    # float32 would be off by decimetres at these coordinates: the check has teeth.
    assert np.abs(cloud.xyz.astype(np.float32).astype(np.float64) - cloud.xyz).max() > 1e-2


def test_scale_offset_kept_and_extra_dims_written(tmp_path):
    cloud = _lv95_cloud()
    cloud.scale = np.array([0.001, 0.001, 0.0005])
    cloud.offset = np.array([2_600_000.0, 1_200_000.0, 1000.0])
    dx = np.linspace(-1, 1, len(cloud))
    dx[::7] = np.nan
    path = write_points(tmp_path / "d.laz", cloud, {"DisplacementX": dx},
                        {"DisplacementX": "dx (m)"})
    back = read_points(path)
    np.testing.assert_array_equal(back.scale, cloud.scale)
    np.testing.assert_array_equal(back.offset, cloud.offset)
    assert back.dims["DisplacementX"].dtype == np.float64
    np.testing.assert_array_equal(back.dims["DisplacementX"], dx)  # NaN kept too
    assert back.dim_meta["DisplacementX"].description == "dx (m)"


def test_lidarhd_extra_byte_blocks_survive(tmp_path):
    src = shared("lidarhd", "las_with_several_extra_byte_bloc.laz")
    cloud = read_points(src)
    assert len(cloud) == 697_721
    assert {"Deviation", "ExtraBytes"} <= set(cloud.dim_meta)
    back = read_points(write_points(tmp_path / "copy.laz", cloud))
    for name in ("Deviation", "ExtraBytes"):
        assert back.dims[name].dtype == cloud.dims[name].dtype
        np.testing.assert_array_equal(back.dims[name], cloud.dims[name])
        assert back.dim_meta[name].description == cloud.dim_meta[name].description
    np.testing.assert_array_equal(back.xyz, cloud.xyz)
    np.testing.assert_array_equal(back.dims["gps_time"], cloud.dims["gps_time"])
    np.testing.assert_array_equal(back.dims["nir"], cloud.dims["nir"])
    assert back.crs.to_epsg() == 2154


def test_real_tls_scan_reads():
    cloud = read_points(shared("lone-star", "lone-star.laz"))
    assert len(cloud) == 518_862
    assert cloud.rgb is None and cloud.intensity is not None
    np.testing.assert_array_equal(cloud.scale, [0.00025] * 3)
    extent = cloud.xyz.max(axis=0) - cloud.xyz.min(axis=0)
    assert 25 < extent[0] < 40 and 30 < extent[1] < 50  # 32 x 41 x 16 m


def test_rgb_bit_depth_normalised(tmp_path):
    autzen = read_points(shared("autzen-bmx", "autzen-bmx-2010.las"))
    assert autzen.rgb_max == 65535 and 0 <= autzen.rgb.min() and autzen.rgb.max() <= 1
    eight = _lv95_cloud(100)
    back = read_points(write_points(tmp_path / "e.las", eight))
    assert back.rgb_max == 255
    np.testing.assert_allclose(back.rgb, eight.rgb, atol=1e-6)


def test_copc_bounds_query(tmp_path):
    cloud = _lv95_cloud(60_000, seed=1)
    path = write_copc(tmp_path / "c.copc.laz", cloud, leaf_points=5000)
    full = read_points(path)
    assert len(full) == len(cloud) and full.crs.to_epsg() == 2056
    lo = np.array([2_600_100.0, 1_200_050.0])
    hi = lo + [120.0, 200.0]
    part = read_points(path, bounds=(lo, hi))
    inside = np.all((full.xyz[:, :2] >= lo) & (full.xyz[:, :2] <= hi), axis=1)
    assert len(part) == inside.sum() > 0
    np.testing.assert_array_equal(np.sort(part.xyz[:, 0]), np.sort(full.xyz[inside, 0]))
    # a plain LAZ answers the same query by streaming
    plain = write_points(tmp_path / "p.laz", cloud)
    assert len(read_points(plain, bounds=(lo, hi))) == inside.sum()


def test_copc_keeps_extra_dimensions(tmp_path):
    import copclib

    cloud = _lv95_cloud(20_000, seed=2)
    cloud.xyz = np.rint((cloud.xyz - cloud.offset) / cloud.scale) * cloud.scale + cloud.offset
    extra = {"DisplacementX": np.linspace(-1, 1, len(cloud)),
             "DVFLevel": (np.arange(len(cloud)) % 4).astype(np.uint8),
             "DVFMADD": np.full(len(cloud), 0.25, np.float32)}
    path = write_copc(tmp_path / "d.copc.laz", cloud, leaf_points=3000, extra=extra,
                      descriptions={"DVFMADD": "MADD (m)"})
    back = read_points(path)
    order, back_order = np.lexsort(cloud.xyz.T), np.lexsort(back.xyz.T)
    np.testing.assert_array_equal(back.xyz[back_order], cloud.xyz[order])
    for name, values in extra.items():
        assert back.dims[name].dtype == values.dtype
        np.testing.assert_array_equal(back.dims[name][back_order], values[order])
    assert back.dim_meta["DVFMADD"].description == "MADD (m)"
    # an octree query and another COPC reader see the same points
    lo = cloud.xyz.min(axis=0) + 50
    part = read_points(path, bounds=(lo, lo + 100))
    assert 0 < len(part) < len(cloud) and set(part.dims) >= set(extra)
    assert copclib.FileReader(str(path)).copc_config.las_header.point_count == len(cloud)


def test_streamed_copc_conversion_keeps_every_point(tmp_path):
    import copclib

    from dvf_geo.io.copc import convert_to_copc

    cloud = _lv95_cloud(30_000, seed=3)
    src = write_points(tmp_path / "in.laz", cloud, {"DVFLevel": np.ones(len(cloud), np.uint8)})
    n = convert_to_copc(src, tmp_path / "out.copc.laz", leaf_points=2000, part_points=4000)
    a, b = read_points(src), read_points(tmp_path / "out.copc.laz")
    assert n == len(a) == len(b)
    oa, ob = np.lexsort(a.xyz.T), np.lexsort(b.xyz.T)
    np.testing.assert_array_equal(a.xyz[oa], b.xyz[ob])
    np.testing.assert_array_equal(a.dims["DVFLevel"][oa], b.dims["DVFLevel"][ob])
    np.testing.assert_allclose(a.rgb[oa], b.rgb[ob])
    reader = copclib.FileReader(str(tmp_path / "out.copc.laz"))
    assert sum(node.point_count for node in reader.GetAllNodes()) == len(a)
    lo = a.xyz.min(axis=0) + 40
    box = (lo, lo + [120, 120, 1e4])
    inside = np.all((a.xyz >= box[0]) & (a.xyz <= box[1]), axis=1)
    assert len(read_points(tmp_path / "out.copc.laz", bounds=box)) == inside.sum() > 0
    assert not list(tmp_path.glob(".*parts"))    # temporary parts removed


def test_ascii_ply(tmp_path):
    path = tmp_path / "a.ply"
    path.write_text("ply\nformat ascii 1.0\ncomment crs EPSG:2056\nelement vertex 2\n"
                    "property double x\nproperty double y\nproperty double z\n"
                    "property uchar red\nproperty uchar green\nproperty uchar blue\n"
                    "property float scalar_Deviation\nend_header\n"
                    "2600000.0011 1200000.0022 500.5 255 0 0 0.5\n"
                    "2600001.0 1200001.0 501.0 0 255 0 1.5\n")
    cloud = read_points(path)
    assert cloud.xyz[0, 0] == 2600000.0011 and cloud.crs.to_epsg() == 2056
    np.testing.assert_allclose(cloud.rgb[0], [1, 0, 0])
    np.testing.assert_allclose(cloud.dims["scalar_Deviation"], [0.5, 1.5])


def _assert_one_line(exc: PointCloudError, path) -> None:
    text = str(exc)
    assert "\n" not in text and str(path) in text


@pytest.mark.parametrize("case", ["missing", "empty", "truncated", "corrupt", "extension",
                                  "directory", "ply_truncated"])
def test_bad_files(tmp_path, case):
    good = write_points(tmp_path / "good.laz", _lv95_cloud(20_000))
    data = good.read_bytes()
    path = tmp_path / {"extension": "x.xyz", "directory": "d.laz",
                       "ply_truncated": "t.ply"}.get(case, f"{case}.laz")
    if case == "empty":
        path.write_bytes(b"")
    elif case == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif case == "corrupt":
        path.write_bytes(data[:400] + bytes(np.random.default_rng(0).integers(0, 256, 5000,
                                                                             dtype=np.uint8)))
    elif case == "extension":
        path.write_text("1 2 3\n")
    elif case == "directory":
        path.mkdir()
    elif case == "ply_truncated":
        ply = write_points(tmp_path / "g.ply", _lv95_cloud(100)).read_bytes()
        path.write_bytes(ply[:-50])
    with pytest.raises(PointCloudError) as err:
        read_points(path)
    _assert_one_line(err.value, path)


def test_truncated_las_detected(tmp_path):
    good = write_points(tmp_path / "good.las", _lv95_cloud(1000))
    path = tmp_path / "cut.las"
    path.write_bytes(good.read_bytes()[:-3000])
    with pytest.raises(PointCloudError, match="truncated"):
        read_points(path)


def test_write_refuses_unrepresentable(tmp_path):
    cloud = _lv95_cloud(10)
    cloud.xyz[0, 0] = np.nan
    with pytest.raises(PointCloudError, match="NaN"):
        write_points(tmp_path / "n.laz", cloud)
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_laz_is_compressed_and_las_is_not(tmp_path):
    import laspy

    rng = np.random.default_rng(1)
    cloud = PointCloud(xyz=rng.random((5000, 3)) * 100 + [2.6e6, 1.2e6, 500.0])
    for suffix, compressed in ((".laz", True), (".las", False)):
        path = write_points(tmp_path / f"c{suffix}", cloud)
        with laspy.open(path) as f:
            assert f.header.are_points_compressed is compressed
    assert (tmp_path / "c.laz").stat().st_size < 0.6 * (tmp_path / "c.las").stat().st_size
