"""Fuzzing the preference-log and policy-sample readers: rows with cells of every kind (text, spaces, numbers out of
range, NaN, inf, booleans, lists, messages, nested objects, missing keys), in JSONL (sometimes cut short) and CSV.
Only ``InputDataError`` may come out (a named file, row and column), never another exception. The first version
of this search (outside the suite) found a ``tolerance`` column of spaces raising ``StopIteration``."""

import csv
import io
import json

from hypothesis import HealthCheck, given, settings, strategies as st

from robrel_torch.errors import InputDataError
from robrel_torch.io.policy_samples import read_policy_samples
from robrel_torch.io.preference_log import read_preference_log

EMPTY = st.sampled_from([None, "", " ", "   "])
ODD = st.one_of(
    st.sampled_from(["x", "0.5", "-1", "nan", "inf", "1e400", "\u00e9t\u00e9"]), st.booleans(),
    st.integers(-10**20, 10**20), st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.floats(-1e3, 1e3), max_size=3), st.just([{"role": "user", "content": "hi"}]),
    st.just([{"role": "user"}]), st.just({"a": 1}), st.just([[1.0]]),
)
#: Cells: empty (missing, "", spaces) half the time, else odd values: a row must get past its other columns for the
#: reader to meet a column's edge case.
CELLS = st.one_of(EMPTY, ODD)
LOG_KEYS = ("margin", "probability", "tolerance", "audit", "score_chosen", "score_rejected", "chosen_embedding",
            "rejected_embedding", "extra", "prompt")
SAMPLE_KEYS = ("score", "embedding", "extra", "policy", "response")


def _rows(keys, base):
    row = st.fixed_dictionaries({}, optional={k: CELLS for k in keys}).map(lambda extra: {**base, **extra})
    return st.lists(row, min_size=1, max_size=4)


def _write(tmp_path, rows, kind, cut):
    if kind == "csv":
        cols = sorted({k for r in rows for k in r})
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if r.get(c) is None else json.dumps(r[c]) if isinstance(r.get(c), (list, dict)) else r[c]
                        for c in cols])
        text = buf.getvalue()
    else:
        text = "\n".join(json.dumps(r) for r in rows) + "\n"
    path = tmp_path / f"log.{kind}"
    path.write_text(text[: max(0, len(text) - cut)], encoding="utf-8")
    return path


def _only_input_errors(read, path):
    try:
        read(path)
    except InputDataError:
        pass


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=_rows(LOG_KEYS, {"prompt": "p", "chosen": "c", "rejected": "r"}), kind=st.sampled_from(["jsonl", "csv"]),
       cut=st.sampled_from([0, 0, 0, 1, 7]))
def test_fuzz_preference_logs_raise_only_input_errors(tmp_path, rows, kind, cut):
    _only_input_errors(read_preference_log, _write(tmp_path, rows, kind, cut))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=_rows(SAMPLE_KEYS, {"policy": "a", "prompt": "p", "response": "r"}), kind=st.sampled_from(["jsonl", "csv"]),
       cut=st.sampled_from([0, 0, 1]))
def test_fuzz_policy_samples_raise_only_input_errors(tmp_path, rows, kind, cut):
    _only_input_errors(read_policy_samples, _write(tmp_path, rows, kind, cut))
