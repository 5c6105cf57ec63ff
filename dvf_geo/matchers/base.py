"""The matcher interface, the image preprocessing shared by all matchers, and their driver.

Coordinates are ``(x, y)`` = (column, row) in pixels of the input image, with the centre
of pixel ``(0, 0)`` at ``(0, 0)``; an image of width ``W`` covers ``-0.5 <= x <= W - 0.5``.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from collections import OrderedDict
from typing import Any, Hashable, Protocol, runtime_checkable

import cv2
import numpy as np

#: Images whose shorter side is below this many pixels give no matches.
MIN_SIDE = 16


def _empty(width: int) -> np.ndarray:
    return np.zeros((0, width), np.float64) if width else np.zeros(0, np.float64)


@dataclass
class Matches2D:
    """Point correspondences between two images.

    Attributes
    ----------
    xy0, xy1
        ``(N, 2)`` float64 pixel coordinates ``(x, y)`` in image 0 and image 1.
    score
        ``(N,)`` float64 confidence in ``[0, 1]``, higher is better.
    """

    xy0: np.ndarray = field(default_factory=lambda: _empty(2))
    xy1: np.ndarray = field(default_factory=lambda: _empty(2))
    score: np.ndarray = field(default_factory=lambda: _empty(0))

    def __post_init__(self) -> None:
        self.xy0 = np.asarray(self.xy0, np.float64).reshape(-1, 2)
        self.xy1 = np.asarray(self.xy1, np.float64).reshape(-1, 2)
        self.score = np.asarray(self.score, np.float64).reshape(-1)
        if not len(self.xy0) == len(self.xy1) == len(self.score):
            raise ValueError(f"xy0, xy1 and score differ in length: "
                             f"{len(self.xy0)}, {len(self.xy1)}, {len(self.score)}")

    def __len__(self) -> int:
        return len(self.score)

    def subset(self, keep: np.ndarray) -> Matches2D:
        """The matches selected by a boolean mask or index array."""
        return Matches2D(self.xy0[keep], self.xy1[keep], self.score[keep])


@runtime_checkable
class ImageMatcher(Protocol):
    """Anything that matches two images: ``match(img0, img1) -> Matches2D``."""

    name: str

    def match(self, img0: np.ndarray, img1: np.ndarray, key0: Hashable | None = None,
              key1: Hashable | None = None) -> Matches2D:
        """Match two ``HxWx3`` uint8 RGB or ``HxW`` uint8 grey images of any size.

        Images given the same key are the same image (their features may be reused).
        """
        ...


def to_grey(img: np.ndarray) -> np.ndarray:
    """An ``HxW`` uint8 grey copy of an ``HxW``, ``HxWx1``, ``HxWx3`` (RGB) or ``HxWx4`` image."""
    img = np.asarray(img)
    if img.dtype != np.uint8:
        raise ValueError(f"images must be uint8, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.size == 0:
        return np.zeros((0, 0), np.uint8)
    if img.ndim == 2:
        return np.ascontiguousarray(img)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"images must be HxW or HxWx3, got shape {img.shape}")
    code = cv2.COLOR_RGB2GRAY if img.shape[2] == 3 else cv2.COLOR_RGBA2GRAY
    return cv2.cvtColor(np.ascontiguousarray(img), code)


def preprocess(img: np.ndarray, normalize: bool = True, clip_limit: float = 2.0,
               tile_px: int = 128) -> np.ndarray:
    """Grey image with locally equalised contrast, used by every matcher.

    Parameters
    ----------
    img
        ``HxWx3`` uint8 RGB or ``HxW`` uint8 grey.
    normalize
        Apply CLAHE, which evens out exposure, white balance and soft shading between
        epochs; without it only the grey conversion is done.
    clip_limit, tile_px
        CLAHE clip limit and the approximate side of its tiles in pixels.

    Returns
    -------
    np.ndarray
        ``HxW`` uint8.
    """
    grey = to_grey(img)
    if not normalize or grey.size == 0:
        return grey
    h, w = grey.shape
    grid = (max(1, round(w / tile_px)), max(1, round(h / tile_px)))
    return cv2.createCLAHE(clipLimit=clip_limit, tileGridSize=grid).apply(grey)


def is_blank(grey: np.ndarray) -> bool:
    """Whether an image is too small or too flat to match."""
    return min(grey.shape, default=0) < MIN_SIDE or int(grey.max()) - int(grey.min()) < 2


def pad_to_multiple(grey: np.ndarray, multiple: int, minimum: int = 0) -> np.ndarray:
    """Pad at the bottom and right, mirrored, to sides that are multiples of ``multiple``
    and at least ``minimum``.

    Coordinates in the padded image are those of the original: no conversion is needed.
    """
    h, w = grey.shape[:2]
    ph, pw = max(-h % multiple, minimum - h), max(-w % multiple, minimum - w)
    ph, pw = ph + -(h + ph) % multiple, pw + -(w + pw) % multiple
    if ph == pw == 0:
        return grey
    return cv2.copyMakeBorder(grey, 0, ph, 0, pw, cv2.BORDER_REFLECT_101)


def inside(xy: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Mask of the points that lie in an image of ``shape`` (H, W, ...)."""
    h, w = shape[:2]
    return (np.isfinite(xy).all(axis=1) & (xy[:, 0] >= -0.5) & (xy[:, 1] >= -0.5)
            & (xy[:, 0] <= w - 0.5) & (xy[:, 1] <= h - 0.5))


def refine_subpixel(g0: np.ndarray, g1: np.ndarray, xy0: np.ndarray, xy1: np.ndarray,
                    half: int = 5, radius: int = 3, min_ncc: float = 0.7) -> np.ndarray:
    """Move each ``xy1`` to the sub-pixel peak of the normalised cross-correlation with the
    patch of ``g0`` centred on ``xy0``.

    NCC ignores gain and offset of the patch, so this survives the illumination change
    between epochs. A match keeps its ``xy1`` where the peak lies on the edge of the
    ``radius`` search window, is weaker than ``min_ncc``, or the patch leaves an image.

    Returns
    -------
    np.ndarray
        ``(N, 2)`` refined copy of ``xy1``.
    """
    out = np.array(xy1, np.float64, copy=True)
    if len(out) == 0:
        return out
    f0, f1 = g0.astype(np.float32), g1.astype(np.float32)
    side, win = 2 * half + 1, 2 * (half + radius) + 1
    ok = _within(xy0, g0.shape, half) & _within(xy1, g1.shape, half + radius)
    for k in np.flatnonzero(ok):
        tpl = cv2.getRectSubPix(f0, (side, side), (float(xy0[k, 0]), float(xy0[k, 1])))
        if tpl.std() < 1e-3:
            continue
        area = cv2.getRectSubPix(f1, (win, win), (float(xy1[k, 0]), float(xy1[k, 1])))
        ncc = cv2.matchTemplate(area, tpl, cv2.TM_CCOEFF_NORMED)
        iy, ix = np.unravel_index(int(np.argmax(ncc)), ncc.shape)
        if not (0 < ix < 2 * radius and 0 < iy < 2 * radius) or ncc[iy, ix] < min_ncc:
            continue
        out[k, 0] += ix - radius + _vertex(ncc[iy, ix - 1], ncc[iy, ix], ncc[iy, ix + 1])
        out[k, 1] += iy - radius + _vertex(ncc[iy - 1, ix], ncc[iy, ix], ncc[iy + 1, ix])
    return out


def _within(xy: np.ndarray, shape: tuple[int, ...], margin: float) -> np.ndarray:
    """Mask of the points at least ``margin`` pixel centres inside an image of ``shape``."""
    h, w = shape[:2]
    return ((xy[:, 0] >= margin) & (xy[:, 0] <= w - 1 - margin)
            & (xy[:, 1] >= margin) & (xy[:, 1] <= h - 1 - margin))


def _vertex(a: float, b: float, c: float) -> float:
    """Offset in ``[-0.5, 0.5]`` of the vertex of the parabola through (-1, a), (0, b), (1, c)."""
    den = a - 2.0 * b + c
    return 0.0 if den >= 0 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))


class BaseMatcher:
    """Shared driver: preprocessing, empty-image checks, torch settings and clean output.

    Subclasses set ``name`` and implement :meth:`_match` on the preprocessed grey images,
    and :meth:`_build` when they hold a network (built once, on first use).

    Parameters
    ----------
    max_keypoints
        Upper bound on keypoints (or matches) per image.
    threads
        ``torch.set_num_threads`` while matching, when given.
    normalize
        CLAHE contrast normalisation in :func:`preprocess`.
    refine
        Sub-pixel refinement of ``xy1`` by :func:`refine_subpixel`; None takes the
        class's ``refine_default`` (on where keypoints are whole pixels or biased).
    """

    name = "base"
    uses_torch = True
    refine_default = True
    #: Images (grey and features) remembered by key.
    cache_size = 128

    def __init__(self, max_keypoints: int = 4096, threads: int | None = None,
                 normalize: bool = True, refine: bool | None = None) -> None:
        self.max_keypoints = int(max_keypoints)
        self.threads = threads
        self.normalize = normalize
        self.refine = self.refine_default if refine is None else bool(refine)
        self._model: Any = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, max_keypoints={self.max_keypoints})"

    @property
    def model(self) -> Any:
        """The network, built on first access and then cached."""
        if self._model is None:
            with self._torch_context():
                self._model = self._build()
        return self._model

    def load(self) -> ImageMatcher:
        """Build the network now (to fail early on bad weights); returns ``self``."""
        _ = self.model
        return self

    def match(self, img0: np.ndarray, img1: np.ndarray, key0: Hashable | None = None,
              key1: Hashable | None = None) -> Matches2D:
        """Match two images; see :class:`ImageMatcher`.

        ``key0``, ``key1`` name the images (e.g. image and crop window): a matcher that
        extracts features per image then computes them once per key and reuses them in
        every pair the image takes part in.
        """
        g0, g1 = self._grey(img0, key0), self._grey(img1, key1)
        if is_blank(g0) or is_blank(g1) or self.max_keypoints <= 0:
            return Matches2D()
        with self._torch_context():
            if type(self)._features is BaseMatcher._features:
                xy0, xy1, score = self._match(g0, g1)
            else:
                f0, f1 = self._feats(g0, key0), self._feats(g1, key1)
                xy0, xy1, score = self._match_features(f0, f1, g0, g1)
        m = Matches2D(xy0, xy1, score)
        if self.refine:
            m.xy1 = refine_subpixel(g0, g1, m.xy0, m.xy1)
        m.score = np.clip(np.nan_to_num(m.score, nan=0.0), 0.0, 1.0)
        return m.subset(inside(m.xy0, g0.shape) & inside(m.xy1, g1.shape))

    def _cache(self, kind: str, key: Hashable | None, make):
        """``make()``, remembered under ``(kind, key)`` (the last :attr:`cache_size`)."""
        if key is None:
            return make()
        cache = self.__dict__.setdefault("_store", OrderedDict())
        if (kind, key) in cache:
            cache.move_to_end((kind, key))
            return cache[(kind, key)]
        value = cache[(kind, key)] = make()
        while len(cache) > self.cache_size:
            cache.popitem(last=False)
        return value

    def _grey(self, img: np.ndarray, key: Hashable | None) -> np.ndarray:
        return self._cache("grey", key, lambda: preprocess(img, self.normalize))

    def _feats(self, grey: np.ndarray, key: Hashable | None) -> Any:
        return self._cache("features", key, lambda: self._features(grey))

    def _torch_context(self) -> contextlib.AbstractContextManager:
        if not self.uses_torch:
            return contextlib.nullcontext()
        import torch
        if self.threads is not None and torch.get_num_threads() != int(self.threads):
            torch.set_num_threads(max(1, int(self.threads)))
        return torch.inference_mode()

    def _build(self) -> Any:
        return None

    def _match(self, g0: np.ndarray, g1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._match_features(self._features(g0), self._features(g1), g0, g1)

    def _features(self, grey: np.ndarray) -> Any:
        """Per-image features of a matcher that extracts them independently per image."""
        raise NotImplementedError

    def _match_features(self, f0: Any, f1: Any, g0: np.ndarray, g1: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError
