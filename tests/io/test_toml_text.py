"""robrel_torch.io.toml_text against the standard TOML parser (tomllib): what is written parses back exactly."""

import math
import sys

import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.io.toml_text import toml_key, toml_table, toml_value

tomllib = pytest.importorskip("tomllib" if sys.version_info >= (3, 11) else "tomli")


def _roundtrip(v):
    return tomllib.loads(f"x = {toml_value(v)}")["x"]


@pytest.mark.parametrize("v", [True, False, 0, -7, 2 ** 40, 0.1, -1e-300, 1 / 3, 5e300, "plain",
                               'quote " and back\\slash', "", [1, 2.5, "a"], [[0, 0.25], [3, 0.75]], []])
def test_values_round_trip_exactly(v):
    # exact equality: floats are written with repr, which round-trips bit for bit
    assert _roundtrip(v) == v


def test_bool_is_not_written_as_int():
    assert toml_value(True) == "true" and toml_value(1) == "1"


def test_tuple_and_tensor_become_arrays():
    assert _roundtrip((1, 2)) == [1, 2]
    t = torch.tensor([0.1, 0.2, 1 / 3], dtype=torch.float64)
    assert _roundtrip(t) == t.tolist()
    assert _roundtrip(torch.tensor([[1, 2], [3, 4]])) == [[1, 2], [3, 4]]


@pytest.mark.parametrize("v", [math.inf, -math.inf, math.nan])
def test_non_finite_float_is_an_input_error(v):
    with pytest.raises(InputDataError, match="non-finite"):
        toml_value(v)


def test_unsupported_type_names_it():
    with pytest.raises(InputDataError, match="cannot write dict"):
        toml_value({"a": 1})
    with pytest.raises(InputDataError, match="cannot write NoneType"):
        toml_value(None)


@pytest.mark.parametrize("k,bare", [("policy1", True), ("a-b_C9", True), ("has space", False), ("dotted.key", False),
                                    ("ünï", False), ('q"uote', False)])
def test_keys_bare_only_when_allowed_and_parse_back(k, bare):
    written = toml_key(k)
    assert (written == k) == bare
    assert tomllib.loads(f"{written} = 1") == {k: 1}


def test_table_lines_parse_to_the_items():
    lines = toml_table("[solver]", [("method", "lp"), ("tol", 1e-6), ("iterations", 10)])
    assert lines[0] == "[solver]" and lines[-1] == ""
    assert tomllib.loads("\n".join(lines)) == {"solver": {"method": "lp", "tol": 1e-6, "iterations": 10}}
