"""The Slater LP as a bound problem (solvers/slack_problem.py): row by row against the original constraints, and its
optimum against the exact Slater-slack LP (scipy HiGHS); the exact evaluations against FeasibleSet.values and
backward induction."""

import warnings

import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st

from robrel_torch import FeasibleSet
from robrel_torch.model.mdp import backward_induction
from robrel_torch.solvers.lp import lp_bound, slater_slack
from robrel_torch.model.mdp import optimal_values
from robrel_torch.model.sparse_dynamics import SparseTransitions
from robrel_torch.solvers.slack_problem import exact_slack, exact_values, own_constraints, slack_problem
from robrel_torch.testing import random_problem

problems = st.builds(
    lambda seed, S, A, H, feats, nd, nt, npc, nl, slack: random_problem(
        S, A, H, seed=seed, features=feats, demonstrations=nd, trajectory_comparisons=nt, policy_comparisons=npc,
        linear_feedback=nl, slack=slack),
    seed=st.integers(0, 10**6), S=st.integers(1, 4), A=st.integers(1, 3), H=st.integers(1, 4),
    feats=st.sampled_from([None, 2, 3]), nd=st.integers(0, 2), nt=st.integers(0, 5), npc=st.integers(0, 2),
    nl=st.integers(0, 2), slack=st.sampled_from([0.1, 0.3, -0.3]),  # negative: often an empty set
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pr=problems, xi=st.floats(-0.5, 0.5))
def test_every_row_of_the_slack_problem_is_the_original_row_plus_the_slack(pr, xi):
    """g'_i(embed(theta, xi)) = g_i(theta) + xi for every constraint, at random rewards of the box (exact: 1e-12)."""
    fs = pr.feasible_set
    sp = slack_problem(fs)
    g = torch.Generator().manual_seed(1)
    lo, hi = fs.space.lower, fs.space.upper
    theta = lo + (hi - lo) * torch.rand(5, fs.space.dim, generator=g, dtype=torch.float64)
    xi = max(xi, sp.lower)
    ext = sp.embed(theta, xi)
    assert bool(sp.feasible_set.space.contains(ext, 1e-12).all())
    assert torch.allclose(sp.theta(ext), theta) and torch.allclose(sp.slack(ext), torch.full((5,), xi, dtype=torch.float64))
    assert torch.allclose(sp.feasible_set.values(ext), fs.values(theta) + xi, atol=1e-12)
    assert torch.allclose((sp.feasible_set.space.pullback(sp.objective) * ext).sum(-1), torch.full((5,), -xi,
                                                                                                   dtype=torch.float64))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pr=problems)
def test_the_slack_problems_optimum_is_the_exact_slater_slack(pr):
    """min <c', r'> over F' = -xi* of the exact Slater LP (HiGHS' tolerance 1e-7), empty sets included; its theta
    has the slack it claims."""
    fs = pr.feasible_set
    sp = slack_problem(fs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = lp_bound(sp.feasible_set, sp.objective, "min")
    xi = slater_slack(fs).xi
    assert -float(res.value) == pytest.approx(xi, abs=1e-7 * (1 + abs(xi)))
    theta = fs.space.project(sp.theta(res.theta))
    assert float(exact_slack(fs, theta)) >= xi - 1e-6


def test_padding_rows_of_a_batch_stay_null_and_each_element_keeps_its_own_slack():
    big = random_problem(4, 2, 3, seed=3, demonstrations=1, trajectory_comparisons=4, policy_comparisons=2)
    small = random_problem(4, 2, 3, seed=3, demonstrations=1, trajectory_comparisons=1, policy_comparisons=0)
    b = FeasibleSet.stack([big.feasible_set, small.feasible_set])  # the same demonstrations (drawn first)
    own = own_constraints(b)
    assert own.shape == (2, b.n_constraints) and bool(own[0].all()) and own[1].tolist() == [True, True] + [False] * 5
    sp = slack_problem(b)
    theta = b.space.center().expand(2, -1)
    values = sp.feasible_set.values(sp.embed(theta, 0.25))
    assert torch.all(values[1][~own[1]] == 0)  # padding: 0 <= 0, no slack added
    assert torch.allclose(values[own], (b.values(theta) + 0.25)[own], atol=1e-12)
    slacks = exact_slack(b, theta)
    for e in range(2):
        assert float(slacks[e]) == pytest.approx(float(exact_slack(b[e], theta[e])), abs=1e-12)
        single = slack_problem(b[e])
        lp_single = lp_bound(single.feasible_set, single.objective, "min")
        assert float(lp_single.value) == pytest.approx(-slater_slack(b[e]).xi, abs=1e-7)


@pytest.mark.parametrize("sparse", [False, True])
def test_exact_values_and_optimal_values_against_fs_values_and_backward_induction(sparse):
    pr = random_problem(70, 3, 4, seed=5, demonstrations=2, trajectory_comparisons=6, policy_comparisons=2,
                        successors=4 if sparse else None, linear_feedback=0)
    fs = pr.feasible_set.with_dynamics(sparse)
    assert isinstance(fs.demo_dynamics, SparseTransitions) == sparse
    theta = torch.rand(3, 2, fs.space.dim, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert torch.allclose(exact_values(fs, theta), fs.values(theta), atol=1e-12)
    r = fs.space.reward(theta.reshape(-1, fs.space.dim))
    ours = optimal_values(fs.demo_dynamics, fs.demo_initial, r)  # (6, mD)
    ref = torch.stack([backward_induction(fs.demo_transitions, fs.demo_initial, rr.expand(2, *rr.shape)).value
                       for rr in r])
    assert torch.allclose(ours, ref, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bad_demonstrations_in_the_slack_problem_match_the_exact_slater_lp(seed):
    """A bad demonstration (sign -1, J^pi(r) <= min J + t) carries the slack through its expert term: rows and
    optimum against the exact Slater LP."""
    from robrel_torch import Demonstration
    from robrel_torch.model.mdp import TabularMDP

    pr = random_problem(4, 2, 3, seed=seed, demonstrations=1, trajectory_comparisons=3, policy_comparisons=1)
    fs = pr.feasible_set
    t = fs.tensors
    bad = Demonstration.bad(TabularMDP(t.demo_transitions[0], t.demo_initial[0]), t.demo_expert[0], 0.6)
    fs = fs.concat(FeasibleSet(fs.space, [bad]))
    assert fs.tensors.demo_sign.tolist() == [1.0, -1.0]
    sp = slack_problem(fs)
    theta = fs.space.center()
    assert torch.allclose(sp.feasible_set.values(sp.embed(theta, 0.3)), fs.values(theta) + 0.3, atol=1e-10)
    res = lp_bound(sp.feasible_set, sp.objective, "min")
    xi = slater_slack(fs).xi
    assert -float(res.value) == pytest.approx(xi, abs=1e-7 * (1 + abs(xi)))
