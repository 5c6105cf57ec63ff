"""Generated malformed input for every parser: it works or gives a one-line dvf-geo error.

Each parser is fed valid files damaged by hypothesis (bytes changed, cut short, header fields
set to odd values, text lines dropped, duplicated or garbled). ``DVFGEO_FUZZ_EXAMPLES`` sets
the examples per parser (default 200, with a fixed seed); ``benchmarks/bench_malformed.py``
runs many more.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dvf_geo.camera import read_colmap_model
from dvf_geo.config import load_config
from dvf_geo.errors import DvfGeoError
from dvf_geo.io import read_points
from dvf_geo.pdal.executor import build, load_pipeline
from dvf_geo.products.compare import read_stations

EXAMPLES = int(os.environ.get("DVFGEO_FUZZ_EXAMPLES", "200"))
FUZZ = settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
ROOT = Path(__file__).resolve().parents[1]


def _must_work_or_say_why(parse, path: Path):
    """``parse(path)`` returns, or raises a one-line DvfGeoError (naming a file in the
    input's folder where it names one)."""
    try:
        parse(path)
    except DvfGeoError as exc:
        text = str(exc)
        assert "\n" not in text and text.strip()
        folder = path if path.is_dir() else path.parent
        assert exc.path is None or str(exc.path).startswith(str(folder)), text


def _check_file(factory, name: str, content: str | bytes, parse) -> None:
    """Write ``content`` to a fresh file ``name`` and check ``parse`` of it."""
    path = factory.mktemp("fuzz") / name
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    _must_work_or_say_why(parse, path)


# ------------------------------------------------------------------ LAS / LAZ

EXTRA_TYPES = ("u1", "i1", "u2", "i2", "u4", "i4", "u8", "i8", "f4", "f8")


def _las_bytes(tmp: Path, fmt: int, suffix: str) -> bytes:
    """A 40-point LAS 1.4 file of point format ``fmt`` with extra bytes of every type."""
    import laspy

    rng = np.random.default_rng(fmt)
    las = laspy.LasData(laspy.LasHeader(point_format=fmt, version="1.4"))
    las.header.scales, las.header.offsets = [0.001] * 3, [2.6e6, 1.2e6, 400.0]
    for t in EXTRA_TYPES:
        las.add_extra_dim(laspy.ExtraBytesParams(name=f"x_{t}", type=np.dtype(t)))
    xyz = rng.random((40, 3)) * 100 + [2.6e6, 1.2e6, 400.0]
    las.x, las.y, las.z = xyz.T
    for t in EXTRA_TYPES:
        las[f"x_{t}"] = (rng.random(40) * 100).astype(t)
    path = tmp / f"base{fmt}{suffix}"
    las.write(str(path))
    return path.read_bytes()


#: Header fields of LAS 1.2-1.4 (offset, struct format) worth setting to odd values.
HEADER_FIELDS = [(94, "<H"), (96, "<I"), (100, "<I"), (104, "<B"), (105, "<H"),
                 (107, "<I"), (131, "<d"), (139, "<d"), (147, "<d"), (155, "<d"),
                 (163, "<d"), (171, "<d"), (179, "<d"), (187, "<d"), (195, "<d"),
                 (203, "<d"), (211, "<d"), (219, "<d"), (247, "<Q")]
ODD = st.sampled_from([0, 1, 2, 3, 5, 6, 7, 10, 11, 255, 2**16 - 1, 2**31, 2**32 - 1, -1.0,
                       0.0, 1e-300, 1e300, float("nan"), float("inf")])


@st.composite
def damaged_las(draw):
    fmt = draw(st.integers(0, 10))
    suffix = draw(st.sampled_from([".las", ".laz"]))
    edits = draw(st.lists(st.tuples(st.sampled_from(HEADER_FIELDS), ODD), max_size=3))
    flips = draw(st.lists(st.tuples(st.integers(0, 2000), st.integers(0, 255)), max_size=4))
    cut = draw(st.one_of(st.none(), st.integers(0, 4000)))
    return fmt, suffix, edits, flips, cut


def _pack(fmt: str, value) -> bytes:
    if fmt == "<d":
        return struct.pack(fmt, float(value))
    size = struct.calcsize(fmt) * 8
    return struct.pack(fmt, int(value) % (2**size) if np.isfinite(value) else 0)


@FUZZ
@given(case=damaged_las())
def test_las_and_laz_headers(case, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("las")
    fmt, suffix, edits, flips, cut = case
    raw = bytearray(_las_bytes(tmp, fmt, suffix))
    for (offset, form), value in edits:
        raw[offset:offset + struct.calcsize(form)] = _pack(form, value)
    for pos, byte in flips:
        if pos < len(raw):
            raw[pos] = byte
    if cut is not None:
        raw = raw[:cut]
    path = tmp / f"damaged{suffix}"
    path.write_bytes(bytes(raw))
    _must_work_or_say_why(read_points, path)


# ------------------------------------------------------------------ text formats

def _garble(draw, lines: list[str]) -> list[str]:
    """Drop, duplicate, cut or replace lines and tokens."""
    lines = list(lines)
    for _ in range(draw(st.integers(1, 4))):
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        action = draw(st.sampled_from(["drop", "dup", "cut", "token", "junk"]))
        if action == "drop":
            del lines[i]
        elif action == "dup":
            lines.insert(i, lines[i])
        elif action == "cut":
            lines[i] = lines[i][: draw(st.integers(0, max(len(lines[i]) - 1, 0)))]
        elif action == "token":
            tokens = lines[i].split(" ") if " " in lines[i] else lines[i].split(",")
            j = draw(st.integers(0, len(tokens) - 1))
            tokens[j] = draw(st.sampled_from(["", "nan", "-1", "1e999", "x", "0", "3.5",
                                              "\"", "2,5", "PINHOLE", "999999999999"]))
            lines[i] = (" " if " " in lines[i] else ",").join(tokens)
        else:
            lines.insert(i, draw(st.text(max_size=30)))
    return lines


CAMERAS = ["# Camera list", "1 SIMPLE_RADIAL 64 48 50 32 24 0.01", "2 PINHOLE 64 48 50 50 32 24"]
IMAGES = ["# Image list", "1 1 0 0 0 0 0 0 1 a.png", "", "2 0.7071 0 0.7071 0 1 2 3 2 b.png",
          "10 20 -1 30 40 2"]


@st.composite
def colmap_texts(draw):
    return "\n".join(_garble(draw, CAMERAS)), "\n".join(_garble(draw, IMAGES))


@FUZZ
@given(texts=colmap_texts())
def test_colmap_text_models(texts, tmp_path_factory):
    model = tmp_path_factory.mktemp("colmap")
    (model / "cameras.txt").write_text(texts[0])
    (model / "images.txt").write_text(texts[1])
    _must_work_or_say_why(read_colmap_model, model)


STATIONS = ["name,x,y,z,dx,dy,dz,sx,sy,sz", "A,1,2,3,0.1,0,0,0.01,0.01,0.01",
            "B,4,5,6,0,0.2,0,0.01,0.01,0.02", "\"C, the third\",7,8,9,0,0,0.3,0,0,0"]


@st.composite
def station_files(draw):
    lines = _garble(draw, STATIONS)
    sep = draw(st.sampled_from([",", ";", "\t"]))
    eol = draw(st.sampled_from(["\n", "\r\n"]))
    text = eol.join(lines).replace(",", sep) if sep != "," else eol.join(lines)
    encoding = draw(st.sampled_from(["utf-8", "utf-8-sig", "latin-1"]))
    return text.encode(encoding, errors="replace")


@FUZZ
@given(data=station_files())
def test_station_csvs(data, tmp_path_factory):
    _check_file(tmp_path_factory, "stations.csv", data, read_stations)


CONFIG = (ROOT / "examples" / "config-defaults.toml").read_text().splitlines()


@st.composite
def toml_files(draw):
    return "\n".join(_garble(draw, CONFIG))


@FUZZ
@given(text=toml_files())
def test_toml_configurations(text, tmp_path_factory):
    _check_file(tmp_path_factory, "run.toml", text, load_config)


PIPELINES = sorted((ROOT / "pdal_pipelines").glob("*.json"))


@st.composite
def pipeline_files(draw):
    text = draw(st.sampled_from(PIPELINES)).read_text()
    lines = _garble(draw, text.splitlines())
    return "\n".join(lines)


@FUZZ
@given(text=pipeline_files())
def test_pdal_pipeline_json(text, tmp_path_factory):
    _check_file(tmp_path_factory, "pipeline.json", text, lambda p: build(load_pipeline(p)))


def test_the_generators_make_valid_inputs_too(tmp_path):
    """The undamaged bases parse (so the tests above exercise the parsers, not a typo)."""
    for fmt in (0, 6):
        path = tmp_path / f"ok{fmt}.laz"
        path.write_bytes(_las_bytes(tmp_path, fmt, ".laz"))
        assert len(read_points(path)) == 40
    (tmp_path / "st.csv").write_text("\n".join(STATIONS))
    assert len(read_stations(tmp_path / "st.csv").names) == 3
    assert load_config(ROOT / "examples" / "config-defaults.toml")
    for p in PIPELINES:
        build(load_pipeline(p))

