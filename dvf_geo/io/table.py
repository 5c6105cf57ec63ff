"""CSV tables as spreadsheets save them: separator, decimal mark and encoding detected.

The rules (README, "Station files"):

- **Encoding**: UTF-8 (with or without a byte-order mark), else Windows-1252 / Latin-1.
  Line ends LF, CRLF or CR.
- **Separator**: the one of ``,`` ``;`` and tab under which the header has at least two
  fields and every non-blank row as many as the header (double quotes respected). None:
  an error; more than one: an error naming them ("ambiguous").
- **Decimal mark**: ``.``; ``,`` where the separator is not a comma and some number is
  written with a comma (``2615013,261``). A file that writes numbers both ways is an error.
  Apostrophes between digits group thousands (``2'615'013.261``, Swiss style) and are
  dropped; other thousands marks are not numbers.
- Blank rows are skipped; fields are stripped of surrounding spaces.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from ..errors import InputError

SEPARATORS = {",": "comma", ";": "semicolon", "\t": "tab"}
_COMMA_NUMBER = re.compile(r"[+-]?\d+,\d+(?:[eE][+-]?\d+)?")
_POINT_NUMBER = re.compile(r"[+-]?\d*\.\d+(?:[eE][+-]?\d+)?")
_GROUPS = re.compile(r"(?<=\d)['\u2019](?=\d{3})")


@dataclass
class Table:
    """A CSV file's header and rows (strings), with how it was read."""

    path: Path
    header: list[str]
    rows: list[list[str]]
    lines: list[int]          #: the file's line number of each row
    separator: str
    decimal: str              #: "." or ","
    encoding: str

    def number(self, text: str) -> float:
        """The finite number ``text`` writes in this file's convention, else NaN."""
        text = _GROUPS.sub("", text.strip())
        if self.decimal == ",":
            if "." in text:
                return math.nan
            text = text.replace(",", ".", 1)
        try:
            value = float(text)
        except ValueError:
            return math.nan
        return value if math.isfinite(value) else math.nan


def _decode(data: bytes, path: Path) -> tuple[str, str]:
    for encoding in ("utf-8-sig", "cp1252", "latin-1"):
        try:
            return data.decode(encoding), encoding
        except UnicodeDecodeError:
            continue
    raise InputError("cannot decode the text", path)  # latin-1 decodes any byte: unreachable


def _parse(text: str, separator: str) -> list[tuple[int, list[str]]] | None:
    """(line, fields) of every non-blank row, or None where the header has < 2 fields."""
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=separator)
    out = []
    try:
        for row in reader:
            if any(c.strip() for c in row):
                out.append((reader.line_num, [c.strip() for c in row]))
    except csv.Error:
        return None
    return out if out and len(out[0][1]) >= 2 else None


def _uneven(rows: list[tuple[int, list[str]]]) -> tuple[int, list[str]] | None:
    """The first row with another number of fields than the header."""
    return next((r for r in rows[1:] if len(r[1]) != len(rows[0][1])), None)


def read_table(path: str | os.PathLike, what: str = "table") -> Table:
    """Read a CSV file by the rules above; an :class:`InputError` naming the file if not."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found" if not path.exists() else "not a file", path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror or exc})", path) from None
    if b"\0" in data[:4096]:
        raise InputError(f"not a text file (a {what} CSV is expected)", path)
    text, encoding = _decode(data, path)
    if not text.strip():
        raise InputError(f"empty {what} file", path)
    split = {s: rows for s in SEPARATORS if (rows := _parse(text, s)) is not None}
    fits = {s: rows for s, rows in split.items() if _uneven(rows) is None}
    if len(fits) > 1:
        raise InputError("ambiguous separator: " + " and ".join(SEPARATORS[s] for s in fits)
                         + " both split every row alike", path)
    if not fits:
        if not split:
            raise InputError("no separator (comma, semicolon or tab) splits the header into "
                             "columns", path)
        rows = max(split.values(), key=lambda r: len(r[0][1]))
        line, bad = _uneven(rows)
        raise InputError(f"row {line}: {len(bad)} values, the header has {len(rows[0][1])}",
                         path)
    (separator, rows), = fits.items()
    decimal = "."
    if separator != ",":
        cells = [c for _, r in rows[1:] for c in r]
        comma = next((c for c in cells if _COMMA_NUMBER.fullmatch(c)), None)
        point = next((c for c in cells if _POINT_NUMBER.fullmatch(c)), None)
        if comma and point:
            raise InputError(f"numbers written with both decimal marks ({comma!r} and "
                             f"{point!r})", path)
        decimal = "," if comma else "."
    return Table(path, rows[0][1], [r for _, r in rows[1:]], [n for n, _ in rows[1:]],
                 separator, decimal, encoding.replace("-sig", ""))


def iso(t: datetime) -> str:
    """A UTC date-time as ISO 8601 with a trailing Z."""
    return t.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def parse_time(text: str, where: str | os.PathLike | None = None) -> datetime:
    """An ISO 8601 date or date-time, as UTC (no time zone: UTC)."""
    try:
        t = datetime.fromisoformat(text.strip())
    except ValueError:
        raise InputError(f"{text.strip()!r} is not an ISO 8601 date-time "
                         "(e.g. 2026-03-01T10:00:00Z)", where) from None
    return t.replace(tzinfo=timezone.utc) if t.tzinfo is None else t.astimezone(timezone.utc)
