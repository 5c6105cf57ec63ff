"""Shared fixtures: paths to the real sample data and small simulated scenes."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"

#: A scene small enough to build in a few seconds, with every region present.
TINY = dict(points=20_000, width=60.0, length=45.0, distance=40.0, image_size=(320, 240),
            n_boulders=4, max_slide=2.0)


def shared(*parts: str) -> Path:
    """Path to a file of ../shared/data; skip the test if the data is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"sample data not available: {path}")
    return path


@pytest.fixture(scope="session")
def tiny_scene(tmp_path_factory) -> Path:
    """A tiny simulated two-epoch scene (seed 5), built once per test session."""
    from dvf_geo.simulate import Preset, simulate

    out = tmp_path_factory.mktemp("sim") / "tiny"
    simulate(out, Preset(**TINY), seed=5)
    return out
