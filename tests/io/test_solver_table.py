"""The ``[solver]`` table's keys and types (which method takes which option: tests/app/test_solver_options.py)."""

import pytest

from robrel_torch.errors import InputDataError
from robrel_torch.io.solver_table import parse_solver, read_solver_settings


@pytest.mark.parametrize("method", ["auto", "lp", "pdsm", "pdhg"])
def test_methods(method):
    assert parse_solver({"method": method}) == {"method": method}


def test_options_are_typed():
    assert parse_solver({"iterations": 5, "step_size": 1, "radius": 2.5, "time_limit": 3}) == {
        "iterations": 5, "step_size": 1.0, "radius": 2.5, "time_limit": 3.0}
    assert parse_solver({}) == {}


@pytest.mark.parametrize("table,needle", [
    ({"method": "simplex"}, 'bundle.toml: solver.method: expected one of "auto", "lp", "pdsm", "pdhg", "cutting-plane", got \'simplex\''),
    ({"iterations": 0}, "bundle.toml: solver.iterations: expected an integer >= 1, got 0"),
    ({"iterations": 1.5}, "bundle.toml: solver.iterations: expected an integer"),
    ({"time_limit": -1.0}, "bundle.toml: solver.time_limit: expected a positive number, got -1.0"),
    ({"radius": True}, "bundle.toml: solver.radius: expected a number"),
    ({"tol": 0.1}, "bundle.toml: solver.tol: unknown key; allowed keys: method, iterations, step_size, radius, "
                   "time_limit"),
])
def test_errors(table, needle):
    with pytest.raises(InputDataError) as info:
        parse_solver(table)
    assert str(info.value) == needle or str(info.value).startswith(needle)


def test_settings_file(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('# a comment\n[solver]\nmethod = "pdhg"\niterations = 300\n')
    assert read_solver_settings(p) == {"method": "pdhg", "iterations": 300}
    p.write_text('[solver]\nstep_size = 0\n')
    with pytest.raises(InputDataError, match=rf"^{p}: solver.step_size: expected a positive number"):
        read_solver_settings(p)
    p.write_text('[other]\n')
    with pytest.raises(InputDataError, match="a settings file holds only a"):
        read_solver_settings(p)
    with pytest.raises(InputDataError, match="settings file not found"):
        read_solver_settings(tmp_path / "none.toml")
