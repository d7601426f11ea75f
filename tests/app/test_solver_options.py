"""The solver a command runs: method precedence, option layers, configs, the journal's settings."""

import json

import pytest

from robrel_torch.app.solver_options import DEFAULT_CHUNK, Option, make_config, option_layer, plan_solver
from robrel_torch.errors import InputDataError
from robrel_torch.solvers.lp import LPConfig
from robrel_torch.solvers.pdhg import PDHGConfig
from robrel_torch.solvers.pdsm import PDSMConfig
from robrel_torch.solvers.table import choose_method


def _layer(table, where):
    return option_layer(table, lambda k: f"{where}: {k}")


def test_later_layers_win(problem):
    fs = problem.feasible_set("a")
    layers = [_layer({"method": "pdsm", "iterations": 100, "radius": 2.0}, "manifest"),
              _layer({"method": "pdhg", "iterations": 200}, "settings"),
              _layer({"method": None, "iterations": None}, "cli")]
    with pytest.raises(InputDataError, match='manifest: radius: method "pdhg" takes no radius'):
        plan_solver(layers, [fs])  # the manifest's radius reaches PDHG: an error, not silently dropped
    layers[0] = _layer({"method": "pdsm", "iterations": 100}, "manifest")
    plan = plan_solver(layers, [fs])
    assert (plan.requested, plan.method, plan.config) == ("pdhg", "pdhg", PDHGConfig(iterations=200))
    plan = plan_solver(layers + [_layer({"method": "pdsm", "iterations": 300}, "cli")], [fs], chunk_size=3)
    assert plan.method == "pdsm" and plan.config == PDSMConfig(iterations=300) and plan.chunk_size == 3


def test_auto_is_choose_method_and_configs(problem):
    audits = [problem.feasible_set("a"), problem.feasible_set("b")]
    plan = plan_solver([_layer({}, "manifest")], audits)
    assert plan.requested == "auto" and plan.method == choose_method(audits[0]) == "lp"
    assert plan.config == LPConfig() and plan.chunk_size == 1
    plan = plan_solver([_layer({"time_limit": 5.0}, "manifest")], audits)
    assert plan.config == LPConfig(time_limit=5.0)
    assert plan_solver([_layer({"method": "pdsm"}, "m")], audits).chunk_size == DEFAULT_CHUNK


def test_make_config():
    opt = lambda v: Option(v, "here")  # noqa: E731
    assert make_config("pdsm", {"step_size": opt(0.01)}) == PDSMConfig.paper(iterations=1200, step_size=0.01)
    assert make_config("pdsm", {"iterations": opt(7)}) == PDSMConfig(iterations=7)
    assert make_config("pdhg", {"iterations": opt(7), "time_limit": opt(2.0)}) == PDHGConfig(iterations=7, time_limit=2.0)
    assert make_config("lp", {}) == LPConfig()
    with pytest.raises(InputDataError, match=r'^here: method "lp" \(chosen by "auto" for this bundle\) takes no '
                                             r"iterations \(its options: time_limit\); pdsm and pdhg take it$"):
        make_config("lp", {"iterations": opt(7)}, chosen=True)


@pytest.mark.parametrize("method", ["lp", "pdsm", "pdhg"])
def test_settings_round_trip_through_json(problem, method):
    """The journal compares the settings it reads back with the run's: they must survive JSON."""
    plan = plan_solver([_layer({"method": method}, "m")], [problem.feasible_set("a")])
    settings = plan.settings()
    assert json.loads(json.dumps(settings)) == settings
    assert settings["method"] == method and ("chunk_size" in settings) == (method != "lp")
    assert set(settings) - {"method", "chunk_size"} == set(plan.config.__dataclass_fields__)
