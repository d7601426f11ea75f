"""Tables of records for preference logs and policy samples: JSONL, Parquet or CSV, each row named as a person finds it.

:func:`read_records` reads a file by its suffix (``.jsonl`` / ``.json`` lines, ``.parquet``, ``.csv``) into a
:class:`Records`: the column names and, per data row, a label and its cells.  Row labels:

- JSONL: ``FILE line N``, the physical line (1-based, as an editor or ``sed -n Np`` shows it; blank lines count);
- CSV: ``FILE row N``, the spreadsheet row (the header is row 1; a quoted cell spanning lines is one row);
- Parquet: ``FILE row N``, the data row counted from 1 (``pandas``' index plus one).

Cells keep their types (strings, numbers, lists of messages or of floats); every error names the file,
the row and the column (:class:`~robrel_torch.errors.InputDataError`).  Columns outside ``required`` and
``optional`` are ignored (logs often carry ids and sources), and :attr:`Records.ignored` lists them.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from ..errors import InputDataError
from ..model.path_input import as_path

__all__ = ["Records", "read_records", "FORMATS"]

#: Suffixes :func:`read_records` reads, and the format each means.
FORMATS = {".jsonl": "jsonl", ".json": "jsonl", ".parquet": "parquet", ".csv": "csv"}


@dataclass(frozen=True, eq=False)
class Records:
    """A read table: ``name`` (the path as given), ``format``, ``columns`` present, ``labels`` and ``rows`` (cells
    per row, keyed by column), ``ignored`` columns."""

    name: str
    format: str
    columns: tuple[str, ...]
    labels: tuple[str, ...]
    rows: tuple[dict, ...]
    ignored: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.rows)

    def has(self, column: str) -> bool:
        return column in self.columns

    def error(self, i: int, column: str | None, message: str) -> InputDataError:
        where = self.labels[i] + (f", column '{column}'" if column else "")
        return InputDataError(f"{where}: {message}")

    # ------------------------------------------------------------------ typed cells
    def text(self, i: int, column: str, render) -> str:
        """A non-empty string, or a list of ``{"role", "content"}`` messages rendered by ``render(messages, where)``."""
        v = self.rows[i].get(column)
        if isinstance(v, str):
            if v == "":
                raise self.error(i, column, "empty text, expected a non-empty string")
            return v
        if isinstance(v, (list, tuple)) or (isinstance(v, np.ndarray) and v.dtype == object):
            return render(list(v), f"{self.labels[i]}, column '{column}'")
        if v is None:
            raise self.error(i, column, "missing value, expected a string or a list of messages")
        raise self.error(i, column, f"expected a string or a list of {{'role', 'content'}} messages, got {v!r:.60}")

    def plain(self, i: int, column: str, *, allow_empty: bool = True) -> str:
        """A string cell (an audit or policy name); numbers are written as text; a cell of spaces is empty."""
        v = self.rows[i].get(column)
        if is_empty(v):
            v = ""
        if isinstance(v, bool) or not isinstance(v, (str, int)):
            raise self.error(i, column, f"expected a name (text), got {v!r:.60}")
        v = str(v)
        if not v and not allow_empty:
            raise self.error(i, column, "empty cell, expected a name")
        return v

    def number(self, i: int, column: str, *, what: str = "a finite number", minimum: float | None = None,
               maximum: float | None = None, allow_empty: bool = False) -> float | None:
        """A finite float (CSV text is parsed); ``None`` for an empty cell when ``allow_empty``."""
        v = self.rows[i].get(column)
        if is_empty(v):
            if allow_empty:
                return None
            raise self.error(i, column, f"empty cell, expected {what}")
        if isinstance(v, bool):
            raise self.error(i, column, f"expected {what}, got {v!r}")
        try:
            x = float(v.strip() if isinstance(v, str) else v)
        except (TypeError, ValueError):
            raise self.error(i, column, f"expected {what}, got {v!r:.60}") from None
        if not math.isfinite(x):
            raise self.error(i, column, f"expected {what}, got {v!r} (not finite)")
        if (minimum is not None and x < minimum) or (maximum is not None and x > maximum):
            raise self.error(i, column, f"expected {what}, got {x:g}")
        return x

    def vector(self, i: int, column: str) -> np.ndarray:
        """A list of finite floats (a precomputed embedding)."""
        v = self.rows[i].get(column)
        if isinstance(v, str):
            raise self.error(i, column, "expected a list of numbers (an embedding), got text")
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            raise self.error(i, column, f"expected a list of numbers (an embedding), got {v!r:.60}") from None
        if a.ndim != 1 or a.size == 0:
            raise self.error(i, column, f"expected a non-empty list of numbers, got shape {a.shape}")
        if not np.isfinite(a).all():
            raise self.error(i, column, f"entry {int(np.nonzero(~np.isfinite(a))[0][0])} is not finite")
        return a


def _read_bytes(path: Path, name: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise InputDataError(f"{name}: file not found") from None
    except IsADirectoryError:
        raise InputDataError(f"{name}: is a directory, expected a file") from None
    except OSError as exc:
        raise InputDataError(f"{name}: cannot be read ({exc.strerror})") from None


def _text(raw: bytes, name: str, unit: str) -> str:
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise InputDataError(f"{name} {unit} {line}: not UTF-8 text (invalid byte 0x{raw[exc.start]:02x})") from None


def _jsonl(path: Path, name: str) -> tuple[list[str], list[dict]]:
    text = _text(_read_bytes(path, name), name, "line")
    labels, rows = [], []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputDataError(f"{name} line {n}: not valid JSON ({exc.msg} at column {exc.colno})") from None
        if not isinstance(obj, dict):
            raise InputDataError(f"{name} line {n}: expected a JSON object per line, got {type(obj).__name__}")
        labels.append(f"{name} line {n}")
        rows.append(obj)
    return labels, rows


def _lone_surrogate(value: object) -> tuple[str, int] | None:
    """The first string in ``value`` (nested lists and objects too) holding a lone UTF-16 surrogate, and where
    (``str.encode`` finds it at C speed: a string costs one encode)."""
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError as exc:
            return value, exc.start
        return None
    items = value.values() if isinstance(value, dict) else value if isinstance(value, list) else ()
    for v in items:
        found = _lone_surrogate(v)
        if found is not None:
            return found
    return None


def _refuse_lone_surrogates(obj: dict, columns: Iterable[str], where: str) -> None:
    """JSON may spell half of a UTF-16 pair (``"\\ud800"``, a text cut between the two halves of an emoji); Python
    reads it into a string that no UTF-8 file, hash or tokenizer takes.  Refused in the ``columns`` read, naming
    the column (the ignored columns may hold anything)."""
    for column in columns:
        found = _lone_surrogate(obj.get(column))
        if found is not None:
            text, i = found
            raise InputDataError(
                f"{where}, column '{column}': character {i} of {text[max(0, i - 20):i]!r}... is a lone UTF-16 "
                f"surrogate \\u{ord(text[i]):04x} (half of a pair: the text was cut or mis-encoded); expected "
                "Unicode text")


def _csv(path: Path, name: str) -> tuple[list[str], list[dict]]:
    text = _text(_read_bytes(path, name), name, "row")
    if "\x00" in text:
        raise InputDataError(f"{name} row {text[: text.index(chr(0))].count(chr(10)) + 1}: NUL byte, expected CSV text")
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    try:
        records = list(reader)
    except csv.Error as exc:
        raise InputDataError(f"{name} row {reader.line_num}: not a valid CSV file ({exc})") from None
    if not records or not any(c.strip() for c in records[0]):
        raise InputDataError(f"{name} row 1: expected a header row")
    header = [c.strip() for c in records[0]]
    if len(set(header)) != len(header) or "" in header:
        bad = next(c for c in header if header.count(c) > 1 or c == "")
        raise InputDataError(f"{name} row 1, column '{bad}': duplicate or empty column name")
    labels, rows = [], []
    for i, rec in enumerate(records[1:], start=2):
        if not any(c.strip() for c in rec):
            continue
        if len(rec) != len(header):
            raise InputDataError(f"{name} row {i}: {len(rec)} cells, expected {len(header)} ({', '.join(header)})")
        labels.append(f"{name} row {i}")
        rows.append(dict(zip(header, rec)))
    return labels, rows


def _parquet(path: Path, name: str, vector_columns: Iterable[str]) -> tuple[list[str], list[dict]]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.is_file():
        _read_bytes(path, name)
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise InputDataError(f"{name}: not a readable Parquet file ({exc})") from None
    vectors = set(vector_columns)
    cols: dict[str, list] = {}
    for col in table.column_names:
        arr = table.column(col).combine_chunks()
        dense = (col in vectors and (pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type))
                 and arr.null_count == 0 and _uniform(arr))
        if dense:  # one matrix, no Python floats
            flat = np.asarray(arr.flatten().to_numpy(zero_copy_only=False), dtype=np.float64)
            cols[col] = list(flat.reshape(len(arr), -1))
        else:
            cols[col] = _pylist(arr, name, col)
    n = table.num_rows
    return [f"{name} row {i + 1}" for i in range(n)], [{c: cols[c][i] for c in cols} for i in range(n)]


def _pylist(arr, name: str, col: str) -> list:
    """A column's cells as Python values; a text cell that is not UTF-8 (Parquet writers that skip Arrow's check
    can store one) is an :class:`InputDataError` naming its row, not a ``UnicodeDecodeError``."""
    try:
        return arr.to_pylist()
    except UnicodeDecodeError:
        for i in range(len(arr)):
            try:
                arr[i].as_py()
            except UnicodeDecodeError as exc:
                raise InputDataError(f"{name} row {i + 1}, column '{col}': text that is not UTF-8 (invalid byte "
                                     f"0x{exc.object[exc.start]:02x} at byte {exc.start})") from None
        raise


def _uniform(arr) -> bool:
    """Whether every list of a list column has the same length (a dense matrix)."""
    import pyarrow.compute as pc

    lengths = pc.list_value_length(arr)
    return len(arr) > 0 and pc.min(lengths).as_py() == pc.max(lengths).as_py() and pc.min(lengths).as_py() > 0


def read_records(path: str | Path, required: Sequence[str], optional: Sequence[str] = (),
                 vector_columns: Sequence[str] = ()) -> Records:
    """Read ``path`` (format by suffix) with the ``required`` columns and any ``optional`` ones.

    ``vector_columns``: list-of-float columns, read as arrays (fast for Parquet).
    """
    p = as_path(path, "path")
    name = str(path)
    fmt = FORMATS.get(p.suffix.lower())
    if fmt is None:
        raise InputDataError(f"{name}: unknown format {p.suffix!r}, expected one of {', '.join(FORMATS)}")
    if fmt == "jsonl":
        labels, rows = _jsonl(p, name)
    elif fmt == "csv":
        labels, rows = _csv(p, name)
    else:
        labels, rows = _parquet(p, name, vector_columns)
    present = []
    for r in rows:
        for c in r:
            if c not in present:
                present.append(c)
    if fmt == "csv" and rows:
        present = list(rows[0])
    if not rows:
        raise InputDataError(f"{name}: no data rows, expected columns {', '.join(required)}")
    missing = [c for c in required if c not in present]
    if missing:
        first = labels[0] if fmt != "csv" else f"{name} row 1"
        raise InputDataError(f"{first}: missing column(s) {', '.join(repr(c) for c in missing)}; expected columns "
                             f"{', '.join(list(required) + [f'{o} (optional)' for o in optional])}")
    if fmt == "jsonl":  # every object must have every required key
        for i, r in enumerate(rows):
            for c in required:
                if c not in r:
                    raise InputDataError(f"{labels[i]}, column '{c}': missing key")
    known = set(required) | set(optional)
    if fmt == "jsonl":  # only JSON's escapes can spell a lone surrogate
        for i, r in enumerate(rows):
            _refuse_lone_surrogates(r, known, labels[i])
    return Records(name, fmt, tuple(c for c in present if c in known), tuple(labels), tuple(rows),
                   tuple(c for c in present if c not in known))


def is_empty(v: object) -> bool:
    """Whether a cell is empty: missing, or text of spaces only (how every reader of this module takes it)."""
    return v is None or (isinstance(v, str) and v.strip() == "")


def has_value(rows: Sequence[Mapping], column: str) -> bool:
    """Whether some row has a non-empty cell in ``column`` (:func:`is_empty`)."""
    return any(not is_empty(r.get(column)) for r in rows)
