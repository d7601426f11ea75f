"""robrel_torch.io.record_table: JSONL / CSV / Parquet rows labelled as an editor or spreadsheet shows them.

References: the standard ``csv`` and ``json`` modules, pandas/pyarrow writing the Parquet files, and
hand-counted line numbers.
"""

import json

import numpy as np
import pandas as pd
import pytest

from robrel_torch.errors import InputDataError
from robrel_torch.io.record_table import FORMATS, has_value, read_records


def _render(messages, where):
    return " | ".join(f"{m['role']}: {m['content']}" for m in messages)


def test_jsonl_labels_count_physical_lines_including_blank_ones(tmp_path):
    p = tmp_path / "log.jsonl"
    p.write_text('{"a": "x", "b": 1}\n\n{"a": "y", "b": 2, "id": 9}\n')
    t = read_records(p, ("a",), ("b",))
    assert t.format == "jsonl" and len(t) == 2
    assert t.labels == (f"{p} line 1", f"{p} line 3")
    assert t.columns == ("a", "b") and t.ignored == ("id",)
    assert t.plain(1, "a") == "y" and t.number(1, "b") == 2.0


def test_csv_labels_are_spreadsheet_rows_with_multiline_cells(tmp_path):
    p = tmp_path / "log.csv"
    # row 1 header, row 2 spans two physical lines, row 3 blank (skipped), row 4 data
    p.write_text('a,b\n"two\nlines",1\n,\nz,2\n')
    t = read_records(p, ("a", "b"))
    assert t.labels == (f"{p} row 2", f"{p} row 4")
    assert t.rows[0]["a"] == "two\nlines"
    assert t.number(1, "b") == 2.0  # CSV text parsed


def test_parquet_rows_and_dense_vectors(tmp_path):
    p = tmp_path / "log.parquet"
    emb = [[0.5, 1.5], [2.0, -1.0], [0.0, 3.25]]
    pd.DataFrame({"a": ["x", "y", "z"], "e": emb}).to_parquet(p)
    t = read_records(p, ("a", "e"), vector_columns=("e",))
    assert t.format == "parquet" and t.labels == tuple(f"{p} row {i}" for i in (1, 2, 3))
    for i in range(3):
        np.testing.assert_array_equal(t.vector(i, "e"), np.array(emb[i]))


def test_text_cells_strings_and_messages(tmp_path):
    p = tmp_path / "m.jsonl"
    rows = [{"q": "hi"}, {"q": [{"role": "user", "content": "hello"}]}, {"q": ""}, {"q": 3}, {"q": None}]
    p.write_text("\n".join(json.dumps(r) for r in rows))
    t = read_records(p, ("q",))
    assert t.text(0, "q", _render) == "hi"
    assert t.text(1, "q", _render) == "user: hello"
    with pytest.raises(InputDataError, match=rf"^{p} line 3, column 'q': empty text"):
        t.text(2, "q", _render)
    with pytest.raises(InputDataError, match=rf"^{p} line 4, column 'q': expected a string or a list"):
        t.text(3, "q", _render)
    with pytest.raises(InputDataError, match=rf"^{p} line 5, column 'q': missing value"):
        t.text(4, "q", _render)


def test_plain_number_vector_errors_name_row_and_column(tmp_path):
    p = tmp_path / "v.jsonl"
    rows = [{"n": 7, "x": "1e3", "v": [1, 2]}, {"n": True, "x": "nan", "v": "text"},
            {"n": "", "x": "", "v": [1, None]}, {"n": 1.5, "x": 5, "v": []}]
    p.write_text("\n".join(json.dumps(r) for r in rows))
    t = read_records(p, ("n", "x", "v"))
    assert t.plain(0, "n") == "7" and t.number(0, "x") == 1000.0
    with pytest.raises(InputDataError, match=rf"{p} line 2, column 'n': expected a name"):
        t.plain(1, "n")
    with pytest.raises(InputDataError, match=rf"{p} line 4, column 'n': expected a name"):
        t.plain(3, "n")
    with pytest.raises(InputDataError, match=rf"{p} line 3, column 'n': empty cell, expected a name"):
        t.plain(2, "n", allow_empty=False)
    assert t.plain(2, "n") == ""
    with pytest.raises(InputDataError, match=r"line 2, column 'x': .*not finite"):
        t.number(1, "x")
    with pytest.raises(InputDataError, match=r"line 3, column 'x': empty cell, expected a finite number"):
        t.number(2, "x")
    assert t.number(2, "x", allow_empty=True) is None
    with pytest.raises(InputDataError, match=r"line 4, column 'x': expected a score in \[0, 1\], got 5"):
        t.number(3, "x", what="a score in [0, 1]", minimum=0, maximum=1)
    with pytest.raises(InputDataError, match=r"line 2, column 'v': expected a list of numbers .*got text"):
        t.vector(1, "v")
    with pytest.raises(InputDataError, match=r"line 3, column 'v'"):
        t.vector(2, "v")
    with pytest.raises(InputDataError, match=r"line 4, column 'v': expected a non-empty list"):
        t.vector(3, "v")
    with pytest.raises(InputDataError, match=r"line 2, column 'n': expected a finite number, got True"):
        t.number(1, "n")


def test_file_level_errors(tmp_path):
    with pytest.raises(InputDataError, match="unknown format '.txt'"):
        read_records(tmp_path / "a.txt", ("a",))
    with pytest.raises(InputDataError, match=r"a\.jsonl: file not found"):
        read_records(tmp_path / "a.jsonl", ("a",))
    d = tmp_path / "d.csv"
    d.mkdir()
    with pytest.raises(InputDataError, match="is a directory"):
        read_records(d, ("a",))
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"a": 1}\n{"a": \n')
    with pytest.raises(InputDataError, match=rf"^{bad} line 2: not valid JSON"):
        read_records(bad, ("a",))


@pytest.mark.parametrize("name,content,match", [
    ("arr.jsonl", b"[1, 2]\n", "line 1: expected a JSON object per line, got list"),
    ("enc.csv", b"a\nok\n\xff\n", r"enc\.csv row 3: not UTF-8 text \(invalid byte 0xff\)"),
    ("e.jsonl", b"\n\n", "no data rows, expected columns a"),
    ("x.parquet", b"not parquet", "not a readable Parquet file"),
])
def test_unreadable_contents(tmp_path, name, content, match):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InputDataError, match=match):
        read_records(path, ("a",))


def test_missing_columns_and_keys(tmp_path):
    c = tmp_path / "c.csv"
    c.write_text("a,z\n1,2\n")
    with pytest.raises(InputDataError, match=rf"^{c} row 1: missing column\(s\) 'b'; expected columns a, b, o \(optional\)"):
        read_records(c, ("a", "b"), ("o",))
    j = tmp_path / "j.jsonl"
    j.write_text('{"a": 1, "b": 2}\n{"a": 3}\n')
    with pytest.raises(InputDataError, match=rf"^{j} line 2, column 'b': missing key"):
        read_records(j, ("a", "b"))
    dup = tmp_path / "dup.csv"
    dup.write_text("a,a\n1,2\n")
    with pytest.raises(InputDataError, match="row 1, column 'a': duplicate or empty column name"):
        read_records(dup, ("a",))
    ragged = tmp_path / "r.csv"
    ragged.write_text("a,b\n1,2\n3\n")
    with pytest.raises(InputDataError, match=rf"^{ragged} row 3: 1 cells, expected 2"):
        read_records(ragged, ("a",))


def test_formats_and_has_value():
    assert FORMATS[".jsonl"] == FORMATS[".json"] == "jsonl"
    assert not has_value([{"s": ""}, {"s": None}, {}], "s")
    assert has_value([{"s": ""}, {"s": 0}], "s")


def test_a_lone_surrogate_is_named_in_the_columns_read(tmp_path):
    """JSON can spell half of a UTF-16 pair ("\\ud83d", an emoji cut in two by a tool that counts UTF-16 units);
    Python reads it into a string that no UTF-8 file, hash or tokenizer takes: `robrel audit-prefs` ended in
    "internal error UnicodeEncodeError: ... surrogates not allowed" at the embedding cache.  A whole pair is one
    character (kept), and an ignored column may hold anything."""
    p = tmp_path / "log.jsonl"
    rows = [{"prompt": "fine \U0001F600", "chosen": "a", "rejected": "b", "source": "cut \ud83d"},
            {"prompt": "q", "chosen": [{"role": "user", "content": "emoji \ud83d cut"}], "rejected": "b"}]
    p.write_text("\n".join(json.dumps(r) for r in rows) + "\n")  # json.dumps writes the \\ud83d escape
    assert "\\ud83d" in p.read_text()
    with pytest.raises(InputDataError) as info:
        read_records(p, ("prompt", "chosen", "rejected"))
    assert str(info.value) == (f"{p} line 2, column 'chosen': character 6 of 'emoji '... is a lone UTF-16 "
                               "surrogate \\ud83d (half of a pair: the text was cut or mis-encoded); expected "
                               "Unicode text")
    p.write_text(json.dumps(rows[0]) + "\n")
    t = read_records(p, ("prompt", "chosen", "rejected"))
    assert t.rows[0]["prompt"] == "fine \U0001F600" and t.ignored == ("source",)


def test_parquet_text_that_is_not_utf8_is_named(tmp_path):
    """Arrow checks UTF-8 when it builds a string array, not when it reads one: a file whose writer skipped the
    check raised a bare UnicodeDecodeError."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    offsets = np.array([0, 1, 3], dtype=np.int32).tobytes()
    bad = pa.Array.from_buffers(pa.string(), 2, [None, pa.py_buffer(offsets), pa.py_buffer(b"a\xff\xfe")])
    p = tmp_path / "log.parquet"
    pq.write_table(pa.table({"prompt": bad, "chosen": ["x", "y"], "rejected": ["u", "v"]}), p)
    with pytest.raises(InputDataError, match=r"log\.parquet row 2, column 'prompt': text that is not UTF-8 "
                                             r"\(invalid byte 0xff at byte 0\)"):
        read_records(p, ("prompt", "chosen", "rejected"))
