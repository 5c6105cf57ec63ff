"""2D image matchers behind one interface: ``make_matcher(name).match(img0, img1)``.

Coordinates are pixels ``(x, y)`` with pixel centres at integer coordinates; see
:mod:`dvf_geo.matchers.base`.
"""

from __future__ import annotations

from .base import BaseMatcher, ImageMatcher, Matches2D, preprocess, refine_subpixel
from .factory import MATCHERS, NEEDS_WEIGHTS, make_matcher

__all__ = ["MATCHERS", "NEEDS_WEIGHTS", "BaseMatcher", "ImageMatcher", "Matches2D",
           "make_matcher", "preprocess", "refine_subpixel"]
