"""The solver table: one signature, one progress record, the callback's stop request, look-ups and errors."""

import pytest
import torch

from robrel_torch import InputDataError
from robrel_torch.solvers.lp import LPConfig
from robrel_torch.solvers.pdhg import PDHGConfig
from robrel_torch.solvers.pdsm import PDSMConfig
from robrel_torch.solvers.result import SolverProgress, Status
from robrel_torch.solvers.table import METHODS, SOLVERS, choose_method, solve_bounds
from robrel_torch.testing import random_problem


def _problem(demonstrations=1):
    return random_problem(6, 2, 3, seed=4, demonstrations=demonstrations, trajectory_comparisons=4, policy_comparisons=1)


@pytest.mark.parametrize("method", list(SOLVERS))
def test_every_solver_has_the_one_signature_and_progress_record(method):
    pr = _problem(0 if method == "cutting-plane" else 1)  # the cutting-plane method takes linear constraints only
    seen: list[SolverProgress] = []
    lo, hi = solve_bounds(pr.feasible_set, pr.c, method=method, callback=seen.append)
    ref_lo, ref_hi = solve_bounds(pr.feasible_set, pr.c, method="lp")
    assert lo.method == hi.method == method and isinstance(lo.status, Status)
    assert abs(float(lo.value - ref_lo.value)) <= 0.01 * 3 and abs(float(hi.value - ref_hi.value)) <= 0.01 * 3
    assert seen and all(p.method == method and p.senses == ("min", "max") for p in seen)
    last = seen[-1]
    assert last.value.shape == (2,) and last.theta.shape == (2, pr.feasible_set.space.dim)
    assert last.iteration <= last.max_iterations
    # the dual bounds bracket the exact values (weak duality; the LP's is its optimum)
    assert float(last.dual_bound[0]) <= float(ref_lo.value) + 1e-7 and float(last.dual_bound[1]) >= float(ref_hi.value) - 1e-7
    # a batch of two, c broadcast from (H, S, A)
    from robrel_torch import FeasibleSet

    batch = FeasibleSet.stack([pr.feasible_set, pr.feasible_set])
    blo, bhi = solve_bounds(batch, pr.c, method=method)
    assert blo.value.shape == (2,) and abs(float(blo.value[1] - ref_lo.value)) <= 0.01 * 3


@pytest.mark.parametrize("method,config", [("pdsm", PDSMConfig(check_every=10, warn=False)),
                                           ("pdsm", PDSMConfig.paper(iterations=200)),
                                           ("pdhg", PDHGConfig(check_every=8, warn=False))])
def test_a_callback_returning_true_stops_the_solver(method, config):
    pr = _problem()
    calls = []

    def stop_at_second(p: SolverProgress) -> bool:
        calls.append(p.iteration)
        return len(calls) == 2

    lo, hi = solve_bounds(pr.feasible_set, pr.c, config=config, callback=stop_at_second)
    assert len(calls) == 2 and lo.status == Status.STOPPED == "stopped"
    assert lo.iterations == calls[-1]


def test_unknown_method_and_mismatched_config_are_clear_errors():
    pr = _problem()
    with pytest.raises(InputDataError, match="method must be one of"):
        solve_bounds(pr.feasible_set, pr.c, method="simplex")
    with pytest.raises(InputDataError, match="takes PDHGConfig, got PDSMConfig"):
        solve_bounds(pr.feasible_set, pr.c, method="pdhg", config=PDSMConfig())
    with pytest.raises(InputDataError, match="sense must be"):
        solve_bounds(pr.feasible_set, pr.c, senses=("lowest",))
    bad = pr.c.clone()
    bad[0, 0, 0] = float("inf")
    for method in ("lp", "pdsm", "pdhg"):
        with pytest.raises(InputDataError, match="non-finite"):
            solve_bounds(pr.feasible_set, bad, method=method)
    with pytest.raises(InputDataError, match="linear constraints only"):
        solve_bounds(pr.feasible_set, pr.c, method="cutting-plane")
    empty = type(pr.feasible_set).stack([pr.feasible_set]).take(torch.tensor([], dtype=torch.int64))
    for method in ("auto", "lp", "pdsm", "pdhg"):  # a ZeroDivisionError (or a reshape error under auto) before
        with pytest.raises(InputDataError, match="an empty batch"):
            solve_bounds(empty, pr.c, method=method)
    assert METHODS == ("auto", "lp", "pdsm", "pdhg", "cutting-plane")
    assert choose_method(pr.feasible_set, LPConfig()) == "lp" and choose_method(pr.feasible_set, PDHGConfig()) == "pdhg"


def test_status_is_a_string_enum():
    import json

    assert json.dumps({"status": Status.CONVERGED}) == '{"status": "converged"}' and f"{Status.OPTIMAL}" == "optimal"
