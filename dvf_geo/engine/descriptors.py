"""3D point descriptors behind one interface: FPFH (Open3D) by default.

A descriptor computes features at keypoints of a voxelised tile; learned descriptors plug
in by registering a class under a name in :data:`DESCRIPTORS`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..config import DescriptorConfig
from ..errors import ConfigError
from .groups import argmin_by
from .sampling import voxel_downsample


class Descriptor(Protocol):
    """What a point descriptor provides."""

    def compute(self, xyz: np.ndarray, keypoints: np.ndarray, voxel: float) -> np.ndarray:
        """Return (K, D) float32 L2-normalised features of ``xyz[keypoints]``.

        ``xyz`` are local (tile-centred) float64 coordinates; ``voxel`` the voxel size.
        """


class FPFH:
    """Fast Point Feature Histograms (Open3D), radii tied to the voxel size."""

    def __init__(self, cfg: DescriptorConfig) -> None:
        self.cfg = cfg

    def compute(self, xyz: np.ndarray, keypoints: np.ndarray, voxel: float) -> np.ndarray:
        import open3d as o3d

        reg = o3d.pipelines.registration
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(
            radius=self.cfg.normal_radius_factor * voxel, max_nn=30))
        pcd.orient_normals_to_align_with_direction([0.0, 0.0, 1.0])
        feat = reg.compute_fpfh_feature(
            pcd, o3d.geometry.KDTreeSearchParamHybrid(
                radius=self.cfg.feature_radius_factor * voxel, max_nn=self.cfg.max_nn),
            keypoints.astype(np.int64).tolist())
        f = np.asarray(feat.data, dtype=np.float32).T
        return f / (np.linalg.norm(f, axis=1, keepdims=True) + 1e-9)


#: Registered descriptors by configuration name.
DESCRIPTORS: dict[str, type] = {"fpfh": FPFH}


def make_descriptor(cfg: DescriptorConfig) -> Descriptor:
    """Instantiate the configured descriptor."""
    try:
        return DESCRIPTORS[cfg.name](cfg)
    except KeyError:
        raise ConfigError(f"unknown descriptor {cfg.name!r} "
                          f"(available: {', '.join(DESCRIPTORS)})") from None


def keypoints(xyz: np.ndarray, size: float) -> np.ndarray:
    """Indices of one point per voxel of edge ``size`` (the one nearest the voxel centroid)."""
    ds = voxel_downsample(xyz, size)
    inv = ds.point_voxel
    d = np.linalg.norm(xyz - ds.xyz[inv], axis=1)
    return np.sort(argmin_by(inv, d, len(ds)))
