"""robrel_torch.app.common: argparse types, bundle paths, the failure line."""

import argparse
import os

import pytest

from robrel_torch.app.common import (FAILURES_NAMED, add_debug, bundle_root, failure_line, inside, positive_float,
                                     positive_int)


@pytest.mark.parametrize("v,want", [("1", 1), ("42", 42), (" 7 ", 7)])
def test_positive_int_accepts(v, want):
    assert positive_int(v) == want


@pytest.mark.parametrize("v", ["0", "-3", "1.5", "abc", ""])
def test_positive_int_rejects(v):
    with pytest.raises(argparse.ArgumentTypeError, match="positive integer"):
        positive_int(v)


@pytest.mark.parametrize("v,want", [("0.5", 0.5), ("3", 3.0), ("1e-9", 1e-9)])
def test_positive_float_accepts(v, want):
    assert positive_float(v) == want


@pytest.mark.parametrize("v", ["0", "-1", "inf", "nan", "x"])
def test_positive_float_rejects(v):
    with pytest.raises(argparse.ArgumentTypeError, match="positive"):
        positive_float(v)


def test_types_give_argparse_usage_errors():
    p = argparse.ArgumentParser(prog="robrel")
    p.add_argument("--n", type=positive_int)
    add_debug(p)
    assert p.parse_args(["--n", "3", "--debug"]).debug is True
    assert p.parse_args([]).debug is False
    with pytest.raises(SystemExit) as e:
        p.parse_args(["--n", "0"])
    assert e.value.code == 2


def test_bundle_root_given_and_default(tmp_path):
    assert bundle_root(str(tmp_path)) == (tmp_path, str(tmp_path))
    root, shown = bundle_root(None)
    assert shown == str(root) and (root / "bundle.toml").is_file()


def test_inside_resolves_symlinks(tmp_path):
    (tmp_path / "b" / "sub").mkdir(parents=True)
    (tmp_path / "out").mkdir()
    b = tmp_path / "b"
    assert inside(b, b) and inside(b / "sub" / "f.csv", b)
    assert not inside(tmp_path / "out", b)
    assert not inside(b / ".." / "out", b)  # '..' is resolved, not compared textually
    os.symlink(tmp_path / "out", b / "link")
    assert not inside(b / "link" / "x", b)
    # a sibling whose name merely starts with the root's is outside
    (tmp_path / "bb").mkdir()
    assert not inside(tmp_path / "bb", b)


def test_failure_line_names_and_counts():
    fails = [("monday", "InfeasibleFeedbackError", "empty\n  set")]
    assert failure_line(fails, 3) == "robrel: 1 of 3 audits failed: monday (InfeasibleFeedbackError: empty set)"
    assert failure_line(fails, 1, "skipped") == ("robrel: 1 of 1 audit skipped: monday "
                                                 "(InfeasibleFeedbackError: empty set)")
    many = [(f"a{i}", "E", "m") for i in range(FAILURES_NAMED + 2)]
    line = failure_line(many, 10)
    assert line.count("(E: m)") == FAILURES_NAMED
    assert line.endswith("; and 2 more (see the report)")
    assert f"a{FAILURES_NAMED}" not in line and "\n" not in line
