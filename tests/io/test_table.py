"""CSV tables as spreadsheets save them (dvf_geo.io.table)."""

from __future__ import annotations

import math

import pytest

from dvf_geo.errors import InputError
from dvf_geo.io.table import read_table

ROWS = [("P1", 2615013.261, 1210004.5, 1450.25, 0.125, -0.0625, 0.0)]


def _write(path, text: str, encoding: str = "utf-8", bom: bool = False):
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode(encoding))
    return path


@pytest.mark.parametrize("sep, dec, eol, bom, encoding, quote", [
    (",", ".", "\n", False, "utf-8", False),            # the plain case
    (";", ",", "\r\n", True, "utf-8", False),           # German/Swiss Excel, UTF-8 with BOM
    (";", ",", "\r\n", False, "cp1252", True),          # the same, "CSV (Trennzeichen)"
    ("\t", ".", "\r\n", False, "utf-8", False),         # tab-separated text
    (";", ".", "\n", False, "latin-1", True),           # semicolons, decimal points
])
def test_spreadsheet_dialects(tmp_path, sep, dec, eol, bom, encoding, quote):
    q = '"' if quote else ""
    header = sep.join(f"{q}{h}{q}" for h in ("name", "x", "y", "z", "dx", "dy", "dz", "note"))
    lines = [header, ""]
    for name, *values in ROWS:
        cells = [f"{q}{name}{q}"] + [f"{v}".replace(".", dec) for v in values] + ["Müller's"]
        lines.append(sep.join(cells))
    t = read_table(_write(tmp_path / "s.csv", eol.join(lines) + eol, encoding, bom))
    assert t.header[0] == "name" and t.separator == sep and t.decimal == dec
    assert t.rows[0][0] == "P1" and t.rows[0][-1] == "Müller's" and t.lines == [3]
    assert [t.number(c) for c in t.rows[0][1:7]] == list(ROWS[0][1:])


def test_numbers_follow_the_files_decimal_mark(tmp_path):
    t = read_table(_write(tmp_path / "a.csv", "name;x\nA;1,5\nB;2'615'013,25\nC;7\n"))
    assert [t.number(r[1]) for r in t.rows] == [1.5, 2615013.25, 7.0]
    assert math.isnan(t.number("1.5")) and math.isnan(t.number("abc"))
    assert math.isnan(t.number("inf"))
    t = read_table(_write(tmp_path / "b.csv", "name,x\nA,1.5\n"))
    assert t.number("1.5") == 1.5 and math.isnan(t.number("1,5"))


@pytest.mark.parametrize("text, message", [
    ("name;x\nA;1,5\nB;2.5\n", "both decimal marks"),
    ("a,b;c\n1,2;3\n", "ambiguous separator: comma and semicolon"),
    ("name x y\nA 1 2\n", "no separator"),
    ("name,x,y\nA,1,2\nB,1\n", "row 3: 2 values, the header has 3"),
    ("", "empty"),
    ("\r\n \r\n", "empty"),
])
def test_unreadable_tables_are_one_line_errors(tmp_path, text, message):
    path = _write(tmp_path / "bad.csv", text)
    with pytest.raises(InputError, match=message) as info:
        read_table(path)
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)


def test_binary_and_missing_files(tmp_path):
    with pytest.raises(InputError, match="not a text file"):
        read_table(_write(tmp_path / "b.csv", "PK\x03\x04\x00\x00"))
    with pytest.raises(InputError, match="file not found"):
        read_table(tmp_path / "none.csv")
    with pytest.raises(InputError, match="not a file"):
        read_table(tmp_path)
