"""robrel_torch.io.manifest: typed manifest values whose errors read ``bundle.toml: KEY: ...``."""

import math

import pytest

from robrel_torch.errors import InputDataError
from robrel_torch.io.bundle import FORMAT, MANIFEST
from robrel_torch.io.manifest import (TOP_KEYS, as_int, as_number, as_text, check_keys, load_manifest, load_toml,
                                      manifest_error)

MINIMAL = f'format = "{FORMAT}"\nhorizon = 2\nstates = 3\nactions = 2\n[application]\nestimates = [0.5]\n'


def test_manifest_error_format():
    e = manifest_error("demonstration[0].t", "expected a number")
    assert isinstance(e, InputDataError) and str(e) == "bundle.toml: demonstration[0].t: expected a number"


def test_check_keys():
    t = {"a": 1, "b": 2}
    assert check_keys(t, "x", ("a", "b", "c"), ("a",)) is t
    with pytest.raises(InputDataError, match=r"^bundle\.toml: x\.z: unknown key; allowed keys: a, b$"):
        check_keys({"z": 1}, "x", ("a", "b"))
    with pytest.raises(InputDataError, match=r"^bundle\.toml: x\.a: missing required key$"):
        check_keys({}, "x", ("a",), ("a",))
    with pytest.raises(InputDataError, match=r"^bundle\.toml: z: unknown key"):  # top level: no leading dot
        check_keys({"z": 1}, "", ("a",))
    with pytest.raises(InputDataError, match=r"^bundle\.toml: x: expected a table, got list$"):
        check_keys([1], "x", ("a",))


@pytest.mark.parametrize("v,lo,hi,ok", [(0, 0, None, True), (5, 1, 6, True), (6, 1, 6, False), (-1, 0, None, False),
                                        (True, 0, None, False), (2.0, 0, None, False), ("2", 0, None, False)])
def test_as_int(v, lo, hi, ok):
    if ok:
        assert as_int(v, "k", lo, hi) == v
    else:
        with pytest.raises(InputDataError, match=r"^bundle\.toml: k: "):
            as_int(v, "k", lo, hi)


def test_as_int_messages():
    with pytest.raises(InputDataError, match=r"7 out of range 0\.\.4"):
        as_int(7, "k", 0, 5)
    with pytest.raises(InputDataError, match=r"expected an integer >= 1, got 0"):
        as_int(0, "k", 1)
    with pytest.raises(InputDataError, match=r"expected an integer, got True"):
        as_int(True, "k")


def test_as_number_and_as_text():
    assert as_number(3, "k") == 3.0 and isinstance(as_number(3, "k"), float)
    assert as_number(-0.25, "k") == -0.25
    for bad in (True, "1", None, [1]):
        with pytest.raises(InputDataError, match="expected a number"):
            as_number(bad, "k")
    for bad in (math.inf, math.nan):
        with pytest.raises(InputDataError, match="expected a finite number"):
            as_number(bad, "k")
    assert as_text("env", "k") == "env"
    for bad in ("", "  ", 3, None):
        with pytest.raises(InputDataError, match=r"^bundle\.toml: k: expected a non-empty string"):
            as_text(bad, "k")


def test_load_toml(tmp_path):
    p = tmp_path / "f.toml"
    p.write_bytes(b"\xef\xbb\xbfa = 1\n")  # a BOM is accepted
    assert load_toml(p, "shown.toml") == {"a": 1}
    p.write_bytes(b"a = \xff\n")
    with pytest.raises(InputDataError, match=r"^shown\.toml: not UTF-8 text$"):
        load_toml(p, "shown.toml")
    p.write_text("a = = 1\n")
    with pytest.raises(InputDataError, match=r"^shown\.toml: invalid TOML"):
        load_toml(p, "shown.toml")
    with pytest.raises(InputDataError, match=r"^shown\.toml: not found$"):
        load_toml(tmp_path / "none.toml", "shown.toml")


def test_load_manifest(tmp_path):
    (tmp_path / MANIFEST).write_text(MINIMAL)
    man = load_manifest(tmp_path)
    assert man["horizon"] == 2 and man["application"] == {"estimates": [0.5]}
    with pytest.raises(InputDataError, match="bundle directory not found"):
        load_manifest(tmp_path / "absent")
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(InputDataError, match="not a directory"):
        load_manifest(f)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputDataError, match=r"^bundle\.toml: not found in"):
        load_manifest(empty)
    (tmp_path / MANIFEST).write_text(MINIMAL.replace(FORMAT, "robrel-bundle/9"))
    with pytest.raises(InputDataError, match=r'^bundle\.toml: format: expected "robrel-bundle/1", got \'robrel-bundle/9\''):
        load_manifest(tmp_path)
    (tmp_path / MANIFEST).write_text(MINIMAL.replace("horizon = 2\n", ""))
    with pytest.raises(InputDataError, match=r"^bundle\.toml: horizon: missing required key"):
        load_manifest(tmp_path)
    (tmp_path / MANIFEST).write_text("colour = 1\n" + MINIMAL)
    with pytest.raises(InputDataError, match=r"^bundle\.toml: colour: unknown key"):
        load_manifest(tmp_path)
    assert {"format", "horizon", "states", "actions", "application"} <= set(TOP_KEYS)
