"""The matcher names and :func:`make_matcher`, which builds a matcher from its name."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from dvf_geo.errors import ConfigError

from .base import ImageMatcher

#: Every matcher name :func:`make_matcher` knows, the default first.
MATCHERS: tuple[str, ...] = ("xfeat", "xfeat-semidense", "xfeat-lighterglue", "sift",
                             "lightglue-disk", "lightglue-aliked", "loftr")
#: The matchers that need a weights file given by the user.
NEEDS_WEIGHTS: tuple[str, ...] = ("lightglue-disk", "lightglue-aliked", "loftr")


def check_weights(name: str, weights: str | Path | None) -> list[Path]:
    """The weight file(s) of a matcher, all of which must exist.

    ``weights`` is one file or, for a detector plus a matcher in two files, both joined
    with ``os.pathsep`` (``"disk.pth:disk_lightglue.pth"``).

    Raises
    ------
    ConfigError
        When none is given or a file does not exist.
    """
    if weights is None or str(weights).strip() == "":
        raise ConfigError(f"matcher '{name}' needs a weights file (weights=...)")
    paths = [Path(p).expanduser() for p in str(weights).split(os.pathsep) if p.strip()]
    for path in paths:
        if not path.is_file():
            raise ConfigError(f"weights file not found (needed by matcher '{name}')", path)
    return paths


def make_matcher(name: str = "xfeat", *, weights: str | None = None, max_keypoints: int = 4096,
                 threads: int | None = None, **options: Any) -> ImageMatcher:
    """Create a 2D image matcher by name.

    Parameters
    ----------
    name
        One of :data:`MATCHERS`.
    weights
        Weights file: required by ``lightglue-disk``, ``lightglue-aliked`` and ``loftr``;
        for the XFeat modes an optional replacement of the packaged ``xfeat.pt``; not
        accepted by ``sift``.
    max_keypoints
        Keypoints per image (XFeat ``top_k``, SIFT ``nfeatures``, ...).
    threads
        ``torch.set_num_threads`` while matching, when given.
    **options
        Passed to the matcher class (e.g. ``normalize=False``, ``min_cossim=0.8``).

    Raises
    ------
    ConfigError
        For an unknown name, a missing weights file or weights given to ``sift``.
    """
    key = str(name).strip().lower()
    if key not in MATCHERS:
        raise ConfigError(f"unknown matcher {name!r}; valid: {', '.join(MATCHERS)}")
    common = dict(max_keypoints=max_keypoints, threads=threads, **options)
    if weights is not None and str(weights).strip() == "":
        weights = None
    if key == "sift":
        if weights is not None:
            raise ConfigError("matcher 'sift' takes no weights file", weights)
        from .sift import SiftMatcher
        return SiftMatcher(**common)
    if key.startswith("xfeat"):
        paths = None if weights is None else check_weights(key, weights)
        from .xfeat import XFeatMatcher
        return XFeatMatcher(mode=key, weights=None if paths is None else paths[0], **common)
    paths = check_weights(key, weights)
    from .learned import LightGlueMatcher, LoftrMatcher
    if key == "loftr":
        if len(paths) > 1:
            raise ConfigError("matcher 'loftr' takes one weights file", weights)
        return LoftrMatcher(paths, **common)
    return LightGlueMatcher(key.removeprefix("lightglue-"), paths, **common)
