"""The command's parser, error handling and exit codes: bad input is one line naming the file, row,
column or key (exit 2), usage errors are one line, ``--debug`` shows the traceback."""

import re
import subprocess
import sys
import types
from pathlib import Path

import pytest

from robrel_torch.app import cli
from robrel_torch.app.cli import main

from app_helpers import _csv_edit, _set_cell, _sub, _symlink_out, run
from conftest import Problem

BAD = [
    ("missing key", lambda p: _sub(p, "bundle.toml", "horizon = 3\n", ""), ["bundle.toml", "horizon", "missing"]),
    ("missing application", lambda p: _sub(p, "bundle.toml", "[application]", "[solver]\n[x_application]"),
     ["bundle.toml", "x_application", "unknown key"]),
    ("unknown top key", lambda p: _sub(p, "bundle.toml", "horizon = 3\n", "horizon = 3\ncolour = 1\n"),
     ["bundle.toml", "colour", "unknown key"]),
    ("unknown table key", lambda p: _sub(p, "bundle.toml", "[application]\n", "[application]\nfoo = 1\n"),
     ["bundle.toml", "application.foo", "unknown key"]),
    ("unknown demo key", lambda p: _sub(p, "bundle.toml", "t = 1.5", "t = 1.5\nweight = 2"),
     ["demonstration[0].weight", "unknown key"]),
    ("wrong format", lambda p: _sub(p, "bundle.toml", "robrel-bundle/1", "robrel-bundle/2"),
     ["bundle.toml", "format", "robrel-bundle/1"]),
    ("bad toml", lambda p: _sub(p, "bundle.toml", "horizon = 3", "horizon = = 3"), ["bundle.toml", "TOML"]),
    ("missing column", lambda p: _csv_edit(p, "trajectories.csv", lambda l: [",".join(x.split(",")[:4]) for x in l]),
     ["trajectories.csv", "row 1", "action", "missing"]),
    ("extra column", lambda p: _csv_edit(p, "policies.csv", lambda l: [l[0] + ",extra"] + [x + ",1" for x in l[1:]]),
     ["policies.csv", "row 1", "column 'extra'", "unknown column"]),
    ("non-integer id", lambda p: _csv_edit(p, "trajectories.csv", _set_cell(3, "state", "1.0")),
     ["trajectories.csv", "row 3", "column 'state'", "integer"]),
    ("text id", lambda p: _csv_edit(p, "env_main.csv", _set_cell(2, "action", "x")),
     ["env_main.csv", "row 2", "column 'action'", "integer"]),
    ("out of range id", lambda p: _csv_edit(p, "trajectories.csv", _set_cell(4, "action", "9")),
     ["trajectories.csv", "row 4", "column 'action'", "out of range"]),
    ("negative id", lambda p: _csv_edit(p, "policies.csv", _set_cell(2, "state", "-1")),
     ["policies.csv", "row 2", "column 'state'", "out of range"]),
    ("missing step", lambda p: _csv_edit(p, "trajectories.csv", lambda l: l[:2] + l[3:]),
     ["trajectories.csv", "row 2", "column 'step'", "lacks step"]),
    ("duplicate step", lambda p: _csv_edit(p, "trajectories.csv", _set_cell(3, "step", "0")),
     ["trajectories.csv", "row 3", "column 'step'", "twice"]),
    ("extra step", lambda p: _csv_edit(p, "trajectories.csv", lambda l: l[:4] + [l[3].replace(",logs-0,2,", ",logs-0,3,")] + l[4:]),
     ["trajectories.csv", "row 5", "column 'step'", "out of range"]),
    ("unknown policy", lambda p: _sub(p, "bundle.toml", 'policy1 = "pi1"', 'policy1 = "pi9"'),
     ["bundle.toml", "application.policy1", "unknown dataset or policy 'pi9'"]),
    ("unknown dataset", lambda p: _sub(p, "bundle.toml", 'expert = "logs"', 'expert = "logz"'),
     ["bundle.toml", "demonstration[0].expert", "logz"]),
    ("unknown environment", lambda p: _sub(p, "bundle.toml", 'environment = "demo"', 'environment = "mars"'),
     ["bundle.toml", "demonstration[0].environment", "unknown environment 'mars'"]),
    ("environment required", lambda p: _sub(p, "bundle.toml", 'estimates', 'x', 0) or
     _sub(p, "bundle.toml", 'policy2 = "logs"\nenvironment = "main"\n', 'policy2 = "logs"\n'),
     ["application.environment", "missing required key"]),
    ("unknown trajectory", lambda p: _csv_edit(p, "preferences.csv", _set_cell(3, "rejected", "nope")),
     ["preferences.csv", "row 3", "column 'rejected'", "unknown trajectory 'nope'"]),
    ("negative probability", lambda p: _csv_edit(p, "env_main.csv", _set_cell(2, "prob", "-0.1")),
     ["env_main.csv", "row 2", "column 'prob'", "non-negative"]),
    ("transitions not summing to 1", lambda p: _csv_edit(p, "env_demo.csv", _set_cell(2, "prob", "0.9")),
     ["env_demo.csv", "row 2", "column 'prob'", "sum to"]),
    ("policy not summing to 1", lambda p: _csv_edit(p, "policies.csv", _set_cell(2, "prob", "0.999")),
     ["policies.csv", "row 2", "column 'prob'", "summing to 1"]),
    ("initial not summing to 1", lambda p: _sub(p, "bundle.toml", "initial_state = ", "initial = [[0, 0.5]]\n#"),
     ["bundle.toml", "environment.main.initial", "sum to"]),
    ("nan cell", lambda p: _csv_edit(p, "env_main.csv", _set_cell(3, "prob", "nan")),
     ["env_main.csv", "row 3", "column 'prob'", "not finite"]),
    ("nan feature", lambda p: _csv_edit(p, "features.csv", _set_cell(3, "f1", "NaN")),
     ["features.csv", "row 3", "column 'f1'"]),
    ("empty cell", lambda p: _csv_edit(p, "trajectories.csv", _set_cell(2, "state", "")),
     ["trajectories.csv", "row 2", "column 'state'", "empty cell"]),
    ("empty preferred", lambda p: _csv_edit(p, "preferences.csv", _set_cell(2, "preferred", "")),
     ["preferences.csv", "row 2", "column 'preferred'", "empty cell"]),
    ("duplicate trajectory id", lambda p: _csv_edit(p, "trajectories.csv", lambda l: l + [
        x.replace("logs,logs-0,", "other,logs-0,") for x in l[1:4]]),
     ["trajectories.csv", "row 26", "column 'trajectory'", "logs-0", "unique"]),
    ("t not finite (csv)", lambda p: _csv_edit(p, "preferences.csv", _set_cell(2, "t", "inf")),
     ["preferences.csv", "row 2", "column 't'", "not finite"]),
    ("t not finite (manifest)", lambda p: _sub(p, "bundle.toml", "t = 1.5", "t = nan"),
     ["bundle.toml", "demonstration[0].t", "finite"]),
    ("not utf-8", lambda p: (p / "policies.csv").write_bytes((p / "policies.csv").read_bytes() + b"pi1,0,0,0,\xff\n"),
     ["policies.csv", "UTF-8"]),
    ("not a csv", lambda p: (p / "preferences.csv").write_bytes(b'preferred,rejected\n"logs-0,logs-1\n'),
     ["preferences.csv", "row", "CSV"]),
    ("path leaves bundle", lambda p: _sub(p, "bundle.toml", '"env_main.csv"', '"../env_main.csv"'),
     ["bundle.toml", "environment.main.transitions", "leaves the bundle"]),
    ("symlink leaves bundle", _symlink_out, ["bundle.toml", "environment.main.transitions", "leaves the bundle"]),
    ("name in both", lambda p: _csv_edit(p, "policies.csv", lambda l: l + [x.replace("pi1,", "logs,", 1) for x in l[1:] if x.startswith("pi1,")]),
     ["policies.csv", "'logs'", "trajectories.csv"]),
    ("duplicate transition", lambda p: _csv_edit(p, "env_main.csv", lambda l: l + [l[1]]),
     ["env_main.csv", "duplicate", "row 2"]),
    ("feature coverage", lambda p: _csv_edit(p, "features.csv", lambda l: l[:-1]),
     ["features.csv", "no row for", "(2, 3, 1)"]),
    ("bound list length", lambda p: _sub(p, "bundle.toml", "lower = [0.0, -0.5, 0.0]", "lower = [0.0]"),
     ["bundle.toml", "reward.lower", "3 entries"]),
    ("lower above upper", lambda p: _sub(p, "bundle.toml", "lower = [0.0, -0.5, 0.0]", "lower = [0.0, 2.0, 0.0]"),
     ["bundle.toml", "reward.lower", "exceeds"]),
    ("horizon type", lambda p: _sub(p, "bundle.toml", "horizon = 3", 'horizon = "3"'),
     ["bundle.toml", "horizon", "integer"]),
    ("missing file", lambda p: (p / "env_demo.csv").unlink(), ["bundle.toml", "environment.demo.transitions", "not found"]),
    ("reward model missing row", lambda p: _csv_edit(p, "models/theta.csv", lambda l: l[:-1]),
     ["models/theta.csv", "feature 2"]),
]


@pytest.mark.parametrize("name,mutate,expected", BAD, ids=[b[0] for b in BAD])
def test_bad_input(tmp_path, capsys, name, mutate, expected):
    p = Problem(tmp_path / "b", features=True)
    mutate(p.path)
    rc, out, err = run(capsys, "audit", p.path, "--method", "lp", "--quiet")
    assert rc == 2, err
    last = err.strip().splitlines()[-1]
    assert "Traceback" not in err
    for s in expected:
        assert s in last, (s, last)
    rc2, _, err2 = run(capsys, "validate", p.path)
    assert rc2 == 2 and err2.strip().splitlines()[-1] == last


def test_debug_shows_traceback(tmp_path, capsys):
    p = Problem(tmp_path / "b")
    _sub(p.path, "bundle.toml", "horizon = 3\n", "")
    from robrel_torch.errors import InputDataError
    with pytest.raises(InputDataError):
        main(["audit", str(p.path), "--debug"])


@pytest.mark.parametrize("argv,needle", [
    (["audit", "{b}", "--resume"], "--resume needs --json FILE"),
    (["audit", "{b}", "--json", "-", "--csv", "-"], "stdout"),
    (["audit", "{b}", "--iterations", "0"], "--iterations"),
    (["audit", "{b}", "--method", "simplex"], "--method"),
    (["audit", "{b}", "--json", "{b}/report.json"], "inside the bundle"),
    (["frobnicate"], "invalid choice"),
    (["audit", "{b}/nope"], "not found"),
])
def test_usage_errors(problem, capsys, argv, needle):
    rc, out, err = run(capsys, *[a.format(b=problem.path) for a in argv])
    assert rc == 2
    assert needle in err.strip().splitlines()[-1]
    assert not (problem.path / "report.json").exists()


def test_default_bundle(capsys, tmp_path, monkeypatch):
    from robrel_torch.app.cli import default_bundle
    from robrel_torch.io import examples

    assert default_bundle() == Path(__file__).resolve().parents[2] / "datasets" / "road"
    # a package installed without its examples: one line naming where it looked, exit 2
    monkeypatch.setattr(examples, "example_folders", lambda: [tmp_path / "_datasets"])
    rc, _, err = run(capsys, "audit")
    assert rc == 2 and err.strip().splitlines()[-1].startswith(
        f"robrel: error: bundled example not found at {tmp_path / '_datasets' / 'road'}")


def test_python_m(problem):
    r = subprocess.run([sys.executable, "-m", "robrel_torch", "validate", str(problem.path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "audits: 2" in r.stdout



def test_no_command_and_help(capsys):
    rc, out, err = run(capsys)
    assert rc == 2 and err.strip().splitlines()[-1] == "robrel: error: robrel: a command is required (audit, audit-prefs, compare-assertions, plot, validate)"
    rc, out, err = run(capsys, "audit", "--help")
    assert rc == 0 and "--method {auto,lp,pdsm,pdhg,cutting-plane}" in out


def test_a_subcommand_registers_with_two_lines(capsys, monkeypatch):
    """A module with add_parser(subparsers) and run(args) joins COMMANDS and runs, errors included."""
    hello = types.ModuleType("robrel_torch.app.hello_command")

    def add_parser(subparsers):
        p = subparsers.add_parser("hello")
        p.add_argument("--fail", action="store_true")
        p.set_defaults(run=hello.run)

    def run_hello(args):
        if args.fail:
            from robrel_torch.errors import InputDataError
            raise InputDataError("hello.csv row 2, column 'x': expected a number")
        print("hello")
        return 0

    hello.add_parser, hello.run = add_parser, run_hello
    monkeypatch.setattr(cli, "COMMANDS", cli.COMMANDS + (hello,))
    assert run(capsys, "hello") == (0, "hello\n", "")
    rc, out, err = run(capsys, "hello", "--fail")
    assert rc == 2 and err == "robrel: error: hello.csv row 2, column 'x': expected a number\n"
    rc, _, err = run(capsys)
    assert rc == 2 and "(audit, audit-prefs, compare-assertions, plot, validate, hello)" in err


def test_internal_error_is_one_line(problem, capsys, monkeypatch):
    from robrel_torch.app import validate_command

    def boom(args):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(validate_command, "run", boom)
    rc, out, err = run(capsys, "validate", problem.path)
    assert rc == 2 and err.strip().splitlines() == [
        "robrel: error: internal error ZeroDivisionError: division by zero (run with --debug for a traceback)"]
    with pytest.raises(ZeroDivisionError):
        main(["validate", str(problem.path), "--debug"])


def test_method_names_match_the_solver_table():
    """The parser's --method choices (kept out of torch's import path) are the solver table's."""
    import dataclasses
    import inspect

    from robrel_torch.app.solver_options import METHOD_OPTIONS, METHODS
    from robrel_torch.io.solver_table import SOLVER_METHODS, SOLVER_OPTIONS
    from robrel_torch.solvers.pdsm import PDSMConfig
    from robrel_torch.solvers.table import METHODS as TABLE_METHODS, SOLVERS

    assert METHODS == TABLE_METHODS == SOLVER_METHODS
    assert set(METHOD_OPTIONS) == set(SOLVERS)
    assert {o for names in METHOD_OPTIONS.values() for o in names} == set(SOLVER_OPTIONS)
    for method, names in METHOD_OPTIONS.items():
        config_type = SOLVERS[method].config_type
        takes = (set(inspect.signature(PDSMConfig.from_options).parameters) if config_type is PDSMConfig
                 else {f.name for f in dataclasses.fields(config_type)})
        assert set(names) <= takes, method


def test_console_script_points_at_main():
    import importlib

    text = (Path(__file__).resolve().parents[2] / "pyproject.toml").read_text()
    target = re.search(r'^robrel = "([\w.]+):(\w+)"$', text, re.M)
    assert target is not None
    assert getattr(importlib.import_module(target.group(1)), target.group(2)) is main


@pytest.mark.parametrize("imported,forbidden", [
    ("robrel_torch", ("robrel_torch.app", "robrel_torch.io", "robrel_torch.plots")),
    ("robrel_torch.model.feasible_set, robrel_torch.solvers.table", ("robrel_torch.app", "robrel_torch.io")),
    ("robrel_torch.io, robrel_torch.io.journal, robrel_torch.io.report_format", ("robrel_torch.app",)),
])
def test_layers_import_one_way(imported, forbidden):
    """The command sits on top: the package, the core and io never import app (nor the core io)."""
    code = (f"import sys, {imported}; bad = [m for m in sys.modules if m.startswith({forbidden!r})]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
