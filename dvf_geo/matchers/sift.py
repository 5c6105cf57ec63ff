"""OpenCV SIFT with Lowe's ratio test and a mutual check (the classical matcher).

OpenCV's SIFT starts from the image upsampled two times and divides those coordinates by
two, which puts its keypoints 0.25 px right of and below the pixel-centre-at-integer
position (measured: a zoom about the origin gives a residual of ``(1 - s) * 0.25`` px).
They are moved back by 0.25 px here.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .base import BaseMatcher

#: Offset of OpenCV SIFT keypoints from pixel-centre-at-integer coordinates.
SIFT_OFFSET = 0.25


class SiftMatcher(BaseMatcher):
    """SIFT keypoints and descriptors, nearest neighbours kept by ratio and mutual checks.

    Parameters
    ----------
    max_keypoints
        ``nfeatures`` of ``cv2.SIFT_create``.
    ratio
        Lowe's ratio: a match is kept when its distance is below ``ratio`` times the
        distance to the second nearest neighbour, in both directions.
    **kwargs
        ``threads`` (ignored: OpenCV's own threads), ``normalize``, ``refine`` of
        :class:`BaseMatcher`.

    Notes
    -----
    ``score = 1 - d1 / d2``, with the distance ratio of the match in image 0 to image 1.
    """

    name = "sift"
    uses_torch = False
    refine_default = False  # SIFT is sub-pixel already; NCC made it slightly worse

    def __init__(self, max_keypoints: int = 4096, ratio: float = 0.8, **kwargs: Any) -> None:
        super().__init__(max_keypoints=max_keypoints, **kwargs)
        self.ratio = float(ratio)

    def _build(self) -> Any:
        return cv2.SIFT_create(nfeatures=self.max_keypoints)

    def _features(self, grey: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        kp, desc = self.model.detectAndCompute(grey, None)
        xy = np.array([k.pt for k in kp], np.float64).reshape(-1, 2) - SIFT_OFFSET
        return xy, desc

    def _match_features(self, f0, f1, g0, g1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        (k0, d0), (k1, d1) = f0, f1
        if d0 is None or d1 is None or len(k0) < 2 or len(k1) < 2:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
        fwd, ratio = _ratio_nn(d0, d1, self.ratio)
        back, _ = _ratio_nn(d1, d0, self.ratio)
        i0 = np.flatnonzero(fwd >= 0)
        i0 = i0[back[fwd[i0]] == i0]
        return k0[i0], k1[fwd[i0]], 1.0 - ratio[i0]


def _ratio_nn(query: np.ndarray, train: np.ndarray, max_ratio: float, chunk: int = 2048
              ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest neighbour of each query descriptor (-1 where the ratio test fails) and the
    ratio of its distance to that of the second nearest (brute force, in row chunks)."""
    q, t = query.astype(np.float32), train.astype(np.float32)
    t_sq = (t * t).sum(1)
    best = np.empty(len(q), np.int64)
    ratio = np.empty(len(q))
    for start in range(0, len(q), chunk):
        block = q[start:start + chunk]
        d2 = (block * block).sum(1)[:, None] + t_sq[None, :] - 2.0 * block @ t.T
        two = np.argpartition(d2, 1, axis=1)[:, :2]
        pair = np.take_along_axis(d2, two, axis=1)
        order = np.argsort(pair, axis=1)
        two, pair = np.take_along_axis(two, order, 1), np.take_along_axis(pair, order, 1)
        dist = np.sqrt(np.maximum(pair, 0.0))
        best[start:start + chunk] = two[:, 0]
        ratio[start:start + chunk] = dist[:, 0] / np.maximum(dist[:, 1], 1e-12)
    best[ratio >= max_ratio] = -1
    return best, ratio
