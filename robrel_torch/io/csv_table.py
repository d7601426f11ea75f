"""Strict CSV tables for bundles: every error names the file, the 1-based row (header = row 1),
the column and what was expected, as an :class:`~robrel_torch.errors.InputDataError`."""

from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path
from typing import Iterable, Sequence

import torch

from ..errors import InputDataError

__all__ = ["Table", "read_table"]

_INT = re.compile(r"[+-]?[0-9]+\Z")


class Table:
    """A parsed CSV file: ``columns`` (stripped header names) and ``rows``, a list of
    ``(row_number, {column: stripped text})`` with spreadsheet row numbers."""

    def __init__(self, name: str, columns: tuple[str, ...], rows: list[tuple[int, dict[str, str]]]) -> None:
        self.name = name
        self.columns = columns
        self.rows = rows

    def __len__(self) -> int:
        return len(self.rows)

    def has(self, column: str) -> bool:
        return column in self.columns

    def where(self, row: int, column: str | None = None) -> str:
        return f"{self.name} row {row}" + (f", column '{column}'" if column else "")

    def error(self, row: int, column: str | None, message: str) -> InputDataError:
        return InputDataError(f"{self.where(row, column)}: {message}")

    # ------------------------------------------------------------------ typed cells
    def text(self, row: int, cells: dict[str, str], column: str, *, allow_empty: bool = False) -> str:
        v = cells[column]
        if v == "" and not allow_empty:
            raise self.error(row, column, "empty cell, expected a value")
        return v

    def integer(self, row: int, cells: dict[str, str], column: str, *, upper: int | None = None,
                what: str = "an integer") -> int:
        v = self.text(row, cells, column)
        if not _INT.match(v):
            rng = f" in 0..{upper - 1}" if upper is not None else ""
            raise self.error(row, column, f"expected {what}{rng} written as an integer, got '{v}'")
        i = int(v)
        if i < 0 or (upper is not None and i >= upper):
            rng = f"0..{upper - 1}" if upper is not None else ">= 0"
            raise self.error(row, column, f"{what} {i} is out of range {rng}")
        return i

    def number(self, row: int, cells: dict[str, str], column: str, *, allow_empty: bool = False,
               default: float = 0.0, nonnegative: bool = False, what: str = "a finite decimal number") -> float:
        v = cells[column]
        if v == "":
            if allow_empty:
                return default
            raise self.error(row, column, f"empty cell, expected {what}")
        try:
            x = float(v)
        except ValueError:
            raise self.error(row, column, f"expected {what}, got '{v}'") from None
        if not math.isfinite(x):
            raise self.error(row, column, f"expected {what}, got '{v}' (not finite)")
        if nonnegative and x < 0:
            raise self.error(row, column, f"expected a non-negative probability, got {v}")
        return x

    # ------------------------------------------------------------------ indexed tables
    def per_step_state_action(self, shape: tuple[int, int, int], column: str, what: str,
                              ) -> tuple[torch.Tensor, set[tuple[int, int, int]]]:
        """Values of ``column`` given by ``step, state, action`` rows: a float64 tensor ``(H, S, A)``
        (zero where no row gives one) and the ``(h, s, a)`` the rows cover; a duplicate
        ``(step, state, action)`` is an error naming both rows."""
        H, S, A = shape
        out = torch.zeros(H, S, A, dtype=torch.float64)
        seen: dict[tuple, int] = {}
        for row, cells in self.rows:
            idx = (self.integer(row, cells, "step", upper=H, what="step"),
                   self.integer(row, cells, "state", upper=S, what="state"),
                   self.integer(row, cells, "action", upper=A, what="action"))
            if idx in seen:
                raise self.error(row, None, f"duplicate (step, state, action) {idx}; first given in row {seen[idx]}")
            seen[idx] = row
            out[idx] = self.number(row, cells, column, what=what)
        return out, set(seen)

    def per_feature(self, k: int, column: str, what: str) -> tuple[torch.Tensor, set[int]]:
        """Values of ``column`` given by ``feature`` rows: a float64 tensor ``(k,)`` (zero where no row
        gives one) and the features the rows cover; a feature given twice is an error naming both rows."""
        out = torch.zeros(k, dtype=torch.float64)
        seen: dict[int, int] = {}
        for row, cells in self.rows:
            i = self.integer(row, cells, "feature", upper=k, what="feature index")
            if i in seen:
                raise self.error(row, "feature", f"feature {i} given twice (first in row {seen[i]})")
            seen[i] = row
            out[i] = self.number(row, cells, column, what=what)
        return out, set(seen)


def _decode(path: Path, name: str) -> str:
    try:
        if not path.is_dir() and path.exists() and not path.is_file():  # reading a FIFO with no writer never ends
            raise InputDataError(f"{name}: not a regular file (a FIFO, socket or device), expected a CSV file")
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputDataError(f"{name}: file not found") from None
    except IsADirectoryError:
        raise InputDataError(f"{name}: is a directory, expected a CSV file") from None
    except OSError as exc:
        raise InputDataError(f"{name}: cannot be read ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise InputDataError(f"{name} row {line}: not UTF-8 text (invalid byte 0x{raw[exc.start]:02x}), "
                             "expected a UTF-8 CSV file") from None
    if "\x00" in text:
        line = text[: text.index("\x00")].count("\n") + 1
        raise InputDataError(f"{name} row {line}: NUL byte, expected a UTF-8 CSV text file")
    return text


#: Delimiters a spreadsheet may have written instead of commas (a European locale's semicolons, tabs).
OTHER_DELIMITERS = ((";", "semicolons"), ("\t", "tabs"), ("|", "'|' characters"))


def _delimiter_hint(header: Sequence[str], required: Sequence[str]) -> str:
    """``" (...)"``: a hint when the header holds the expected column names separated by another delimiter."""
    line = ",".join(header)
    for delimiter, name in OTHER_DELIMITERS:
        cells = [c.strip() for c in line.split(delimiter)]
        if len(cells) > 1 and any(c in cells for c in required):
            return (f" (the header row is separated by {name}: bundle CSV files are comma-separated; "
                    "save the file as CSV with ',' as the delimiter)")
    return ""


def read_table(path: Path, name: str, required: Sequence[str], optional: Iterable[str] = (),
               *, extra: "re.Pattern[str] | None" = None) -> Table:
    """Read ``path`` (displayed as ``name``) with exactly the ``required`` columns, any of the
    ``optional`` ones and, when ``extra`` is given, columns whose names match it."""
    text = _decode(path, name)
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    try:
        records = list(reader)
    except csv.Error as exc:
        raise InputDataError(f"{name} row {reader.line_num}: not a valid CSV file ({exc})") from None
    # spreadsheet rows: count physical records (blank lines included)
    if not records or all(not any(c.strip() for c in r) for r in records):
        raise InputDataError(f"{name} row 1: empty file, expected a header row with columns {', '.join(required)}")
    header_idx = next(i for i, r in enumerate(records) if any(c.strip() for c in r))
    header = [c.strip() for c in records[header_idx]]
    hrow = header_idx + 1
    seen: set[str] = set()
    for c in header:
        if c == "":
            raise InputDataError(f"{name} row {hrow}: empty column name in the header")
        if c in seen:
            raise InputDataError(f"{name} row {hrow}, column '{c}': duplicate column")
        seen.add(c)
    missing = [c for c in required if c not in seen]
    if missing:
        raise InputDataError(f"{name} row {hrow}: missing column(s) {', '.join(repr(c) for c in missing)}; "
                             f"expected columns {', '.join(required)}{_delimiter_hint(header, required)}")
    allowed = set(required) | set(optional)
    for c in header:
        if c not in allowed and not (extra is not None and extra.fullmatch(c)):
            exp = ", ".join(list(required) + [f"{o} (optional)" for o in optional])
            raise InputDataError(f"{name} row {hrow}, column '{c}': unknown column; expected columns {exp}")
    rows: list[tuple[int, dict[str, str]]] = []
    for i in range(header_idx + 1, len(records)):
        rec = records[i]
        rownum = i + 1
        if not any(c.strip() for c in rec):
            continue
        if len(rec) != len(header):
            raise InputDataError(f"{name} row {rownum}: {len(rec)} cells, expected {len(header)} "
                                 f"(columns {', '.join(header)})")
        rows.append((rownum, {h: c.strip() for h, c in zip(header, rec)}))
    return Table(name, tuple(header), rows)
