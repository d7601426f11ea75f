"""The first-order Slater point (solvers/slater.py) against the exact Slater-slack LP (scipy HiGHS)."""

import pytest
import torch
from hypothesis import HealthCheck, example, given, settings, strategies as st

from robrel_torch import FeasibleSet, InputDataError
from robrel_torch.solvers.lp import slater_slack
from robrel_torch.solvers.slack_problem import exact_slack
from robrel_torch.solvers.slater import slater_solve
from robrel_torch.testing import random_problem

problems = st.builds(
    lambda seed, S, A, H, feats, nd, nt, npc, nl: random_problem(
        S, A, H, seed=seed, features=feats, demonstrations=nd, trajectory_comparisons=nt, policy_comparisons=npc,
        linear_feedback=nl),
    seed=st.integers(0, 10**6), S=st.integers(2, 5), A=st.integers(1, 3), H=st.integers(1, 4),
    feats=st.sampled_from([None, 2, 3]), nd=st.integers(0, 2), nt=st.integers(0, 6), npc=st.integers(0, 2),
    nl=st.integers(0, 2),
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pr=problems)
@example(pr=random_problem(2, 3, 1, seed=220, features=2, demonstrations=2, trajectory_comparisons=2,
                           policy_comparisons=2))  # stopped at 58% of the slack when the stall window was 4 checks
def test_the_first_order_point_is_strictly_feasible_and_close_to_the_lps_slack(pr):
    """Where the LP says xi > 0 the point is strictly feasible (verified exactly) with at least 75% of the LP's slack
    (on 60 such problems the smallest ratio measured is 0.92, the median 1.0); the dual bound is an upper bound."""
    fs = pr.feasible_set
    xi = slater_slack(fs).xi
    res = slater_solve(fs)
    slack, upper = float(res.slack), float(res.upper)
    assert float(exact_slack(fs, res.theta)) == slack  # what it reports is what it verified
    assert bool(fs.space.contains(res.theta, 0.0))
    assert slack <= xi + 1e-7 and upper >= xi - 1e-7 * (1 + abs(xi))  # the LP's optimum lies between
    if xi > 1e-3 * fs.space.shape[0]:
        assert slack > 0 and bool(fs.contains(res.theta, 0.0))
        assert slack >= 0.75 * xi


@pytest.mark.parametrize("method", ["pdsm", "pdhg"])
def test_a_batch_and_an_empty_element(method):
    """One batched solve: each element's point as verified alone; an empty element's upper bound falls below 0."""
    pr = random_problem(5, 2, 3, seed=11, demonstrations=1, trajectory_comparisons=5, policy_comparisons=1)
    fs = pr.feasible_set
    from robrel_torch import TrajectoryComparisons

    s = torch.tensor([[0, 0, 0], [1, 1, 1]])
    a = torch.zeros_like(s)
    empty = fs.with_feedback(trajectory_comparisons=TrajectoryComparisons(s, a, s.flip(0), a, torch.tensor([-1.0, -1.0])))
    batch = FeasibleSet.stack([fs, empty])
    res = slater_solve(batch, method)
    xi = [slater_slack(fs).xi, slater_slack(empty).xi]
    assert res.theta.shape == (2, fs.space.dim) and res.slack.shape == (2,)
    assert float(res.slack[0]) > 0.75 * xi[0] and bool(fs.contains(res.theta[0], 0.0))
    assert xi[1] < 0 and float(res.upper[1]) < 0 and float(res.slack[1]) <= xi[1] + 1e-7
    assert float(res.upper[0]) >= xi[0] - 1e-7


def test_no_constraints_and_bad_arguments():
    pr = random_problem(3, 2, 2, seed=0, demonstrations=0, trajectory_comparisons=0, policy_comparisons=0)
    res = slater_solve(pr.feasible_set)
    assert float(res.slack) == 2.0 and res.iterations == 0  # the cap H, as the LP's
    with pytest.raises(InputDataError, match="method must be one of"):
        slater_solve(pr.feasible_set, "lp")
    with pytest.raises(InputDataError, match="quality"):
        slater_solve(pr.feasible_set, quality=0)
