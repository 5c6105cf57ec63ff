"""Preparation of a tile pair: each epoch voxelised, partitioned and described, and the
point matches of both sources (3D descriptors, lifted image matches) in one set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import RunConfig
from .coarse2d import LiftedMatches
from .coarse3d import PointMatches
from .descriptors import keypoints
from .partition import partition
from .sampling import Downsampled, voxel_downsample


@dataclass
class Epoch:
    """One epoch of a tile, prepared: voxels, partition levels, normals, key points."""

    ds: Downsampled
    levels: list[np.ndarray]
    normals: np.ndarray
    neighbours: np.ndarray
    kp: np.ndarray
    feat: np.ndarray


def prepare_epoch(xyz: np.ndarray, grey, voxel: float, origin: np.ndarray, cfg: RunConfig,
                  descriptor) -> Epoch:
    """Voxelise an epoch on the tile's grid, partition it and describe its key points.

    ``descriptor``: None for no key points (the ``2d`` mode).
    """
    ds = voxel_downsample(xyz, voxel, grey, origin)
    levels, normals, nbr = partition(ds.xyz, voxel, cfg.partition, ds.grey, ds.counts, threads=0)
    kp = np.zeros(0, np.int64) if descriptor is None else \
        keypoints(ds.xyz, cfg.descriptor.keypoint_factor * voxel)
    feat = descriptor.compute(ds.xyz, kp, voxel) if len(kp) else np.zeros((0, 33), np.float32)
    return Epoch(ds, levels, normals, nbr, kp, feat)


class TileMatches:
    """The tile's point matches of both sources as positions, with their origin."""

    def __init__(self, src: Epoch, tgt: Epoch, matches: PointMatches,
                 lifted: LiftedMatches | None) -> None:
        lifted = lifted if lifted is not None else LiftedMatches.empty()
        self.src = np.r_[matches.src, lifted.src]
        self.tgt = np.r_[matches.tgt, lifted.tgt]
        self.p = np.vstack([src.ds.xyz[matches.src], lifted.p])
        self.q = np.vstack([tgt.ds.xyz[matches.tgt], lifted.q])
        self.lifted = lifted
