"""Constraints that no reward satisfies on their own (`model/unsatisfiable.py`), and `FeasibleSet.least_values`.

References: vertex enumeration of small feature boxes (a linear function's minimum over a box is at a vertex), the
closed-form minimiser ``-radius c / ||c||`` on a ball, the dense rows of `comparison_rows` with the box's
coordinate-wise minimum, and the constraint values at random rewards (a lower bound must lie below all of them).
Tolerances are rounding (1e-12): every reference is a closed form in float64.
"""

import itertools
import math
import warnings

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import robrel_torch.model.feasible_set as feasible_set_module
from robrel_torch import audit
from robrel_torch.errors import InfeasibleFeedbackError, InputDataError
from robrel_torch.model.feasible_set import FeasibleSet
from robrel_torch.model.feedback import Demonstration, TrajectoryComparisons
from robrel_torch.model.mdp import TabularMDP
from robrel_torch.model.rewards import RewardSpace
from robrel_torch.model.unsatisfiable import unsatisfiable_error, unsatisfiable_rows
from robrel_torch.solvers import lp
from robrel_torch.testing.random_problems import random_mdp, random_problem
from strategies import small_random_problems


def _problem(features=None, seed=3):
    return random_problem(4, 2, 3, seed=seed, demonstrations=1, trajectory_comparisons=3, policy_comparisons=2,
                          features=features, linear_feedback=2)


def _box_vertices(space):
    corners = torch.tensor(list(itertools.product([0.0, 1.0], repeat=space.dim)), dtype=torch.float64)
    return space.lower + (space.upper - space.lower) * corners


def test_least_values_of_linear_rows_are_their_minima_over_a_feature_box():
    fs = _problem(features=3).feasible_set
    left = fs.values(_box_vertices(fs.space)) + fs.tensors.thresholds()  # (8, n)
    mD = fs.n_demonstrations
    assert torch.allclose(fs.least_values()[mD:], left.min(0).values[mD:], atol=1e-12)


def test_least_values_of_linear_rows_on_a_tabular_box_match_the_dense_rows():
    pr = _problem()
    upper = torch.rand(3, 4, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) + 0.5
    space = RewardSpace.tabular(3, 4, 2, lower=-0.5, upper=upper)
    fs = FeasibleSet.from_tensors(space, pr.feasible_set.tensors.without("demo"))
    rows, _ = fs.comparison_rows()
    exact = torch.minimum(rows * space.lower, rows * space.upper).sum(-1)
    assert torch.allclose(fs.least_values(), exact, atol=1e-12)
    # a trajectory comparison over a tabular box: sum over its steps of lower(rejected) - upper(preferred)
    for i in range(fs.n_trajectory_comparisons):
        p, r = fs.tc_preferred[i], fs.tc_rejected[i]
        closed = sum(float(space.lower[r[h]] - space.upper[p[h]]) for h in range(3) if int(p[h]) != int(r[h]))
        assert float(fs.least_values()[i]) == pytest.approx(closed, abs=1e-12)


def test_least_values_on_a_ball_are_attained_at_minus_radius_times_the_unit_row():
    pr = _problem(features=3)
    ball = RewardSpace.l2_ball(pr.feasible_set.space.features, radius=0.7)
    fs = FeasibleSet.from_tensors(ball, pr.feasible_set.tensors.without("demo"))
    rows, t = fs.comparison_rows()
    at = -0.7 * rows / torch.linalg.vector_norm(rows, dim=-1, keepdim=True).clamp_min(1e-300)  # row i's minimiser
    attained = torch.stack([fs.values(at[i])[i] + t[i] for i in range(rows.shape[0])])
    assert torch.allclose(fs.least_values(), attained, atol=1e-12)


def test_a_demonstration_of_a_true_occupancy_has_least_value_zero_and_every_bound_holds():
    fs = _problem().feasible_set
    least = fs.least_values()
    assert abs(float(least[0])) < 1e-12  # the expert's occupancy is one of its MDP's occupancies
    theta = torch.rand(2000, fs.space.dim, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    left = fs.values(fs.space.lower + (fs.space.upper - fs.space.lower) * theta) + fs.tensors.thresholds()
    assert bool((left >= least - 1e-12).all())


@pytest.mark.parametrize("sign", [1, -1])
def test_a_demonstration_that_no_policy_of_its_mdp_realises_gets_a_negative_valid_bound(sign):
    g = torch.Generator().manual_seed(5)
    mdp = random_mdp(4, 2, 3, generator=g)
    expert = torch.rand(3, 4, 2, generator=g, dtype=torch.float64)
    expert = expert / expert.sum((-2, -1), keepdim=True)  # sums to 1 per stage, but ignores the dynamics
    fs = FeasibleSet(RewardSpace.tabular(3, 4, 2), [Demonstration(mdp, expert, 0.0, sign)])  # -1: a bad one
    least = float(fs.least_values()[0])
    assert least < -1e-3
    theta = torch.rand(4000, fs.space.dim, dtype=torch.float64, generator=g).round()  # random vertices
    left = fs.values(theta)[:, 0] + fs.tensors.thresholds()[0]
    assert float(left.min()) >= least - 1e-12
    # a threshold below 0 but above the bound is not called unsatisfiable
    assert not bool(unsatisfiable_rows(fs.with_thresholds(torch.tensor([least / 2], dtype=torch.float64))).any())


def test_least_values_do_not_depend_on_the_chunk(monkeypatch):
    fs = _problem().feasible_set
    delta = torch.linspace(-1, 1, fs.n_constraints, dtype=torch.float64)
    delta[: fs.n_demonstrations] = 0  # a batch shares its demonstrations
    batch = FeasibleSet.stack([fs, fs.with_thresholds(delta)])
    whole = batch.least_values()
    monkeypatch.setattr(feasible_set_module, "LEAST_CHUNK", 1)
    assert torch.equal(batch.least_values(), whole)
    assert whole.shape == (2, batch.n_constraints)


def _with_threshold(fs, i, value):
    delta = torch.zeros(fs.n_constraints, dtype=torch.float64)
    delta[i] = value - float(fs.tensors.thresholds()[i])
    return fs.with_thresholds(delta)


@pytest.mark.parametrize("method", ["lp", "pdsm", "pdhg"])
@pytest.mark.parametrize("value", [-1e25, -1e300, "least - 0.01"])
def test_a_threshold_below_its_least_value_is_named_before_any_solve(method, value):
    pr = _problem()
    fs = pr.feasible_set
    least = float(fs.least_values()[2])
    t = least - 0.01 if value == "least - 0.01" else value
    bad = _with_threshold(fs, 2, t)  # trajectory comparison 2
    with pytest.raises(InfeasibleFeedbackError, match="trajectory comparison 2 .threshold") as info:
        audit(bad, pr.d_pi1, pr.d_pi2, method=method)
    assert info.value.conflicting == ("trajectory comparison 2",)
    assert f"at least {least:.4g}" in str(info.value)


def test_a_threshold_at_its_least_value_is_not_unsatisfiable():
    fs = _problem().feasible_set
    at = _with_threshold(fs, 2, float(fs.least_values()[2]))
    assert not bool(unsatisfiable_rows(at).any()) and unsatisfiable_error(at) is None


def test_a_batch_names_its_empty_elements_and_skips_its_padding():
    a = _problem().feasible_set
    small = a.select(torch.arange(a.n_constraints) < 2)  # the demonstration and one trajectory comparison
    batch = FeasibleSet.stack([a, _with_threshold(a, 1, -1e25), small])
    mask = unsatisfiable_rows(batch)
    assert mask.nonzero().tolist() == [[1, 1]]  # element 2's padding rows (0 <= 0) are not flagged
    error = unsatisfiable_error(batch, ["x", "y", "z"])
    assert error.elements == (1,) and "y: trajectory comparison 1" in str(error)


def test_the_exact_lp_names_the_constraint_instead_of_a_highs_model_error():
    pr = _problem()
    bad = _with_threshold(pr.feasible_set, 4, -1e25)  # policy comparison 1
    with pytest.raises(InfeasibleFeedbackError, match="policy comparison 1"):
        lp.lp_bounds(bad, pr.d_pi1 - pr.d_pi2)


def test_the_slack_lp_takes_a_threshold_beyond_highs_range():
    fs = _problem().feasible_set
    assert lp.slater_slack(_with_threshold(fs, 1, -1e25)).xi == pytest.approx(-1e25, rel=1e-12)
    assert lp.slater_slack(_with_threshold(fs, 1, 1e25)).xi == pytest.approx(lp.slater_slack(fs.select(
        torch.arange(fs.n_constraints) != 1)).xi, abs=1e-9)  # a vacuous row


def test_the_slack_lps_shift_is_exact(monkeypatch):
    """The shifted LP (measured from the least threshold) gives the unshifted slack on ordinary sets."""
    for seed, t in [(3, -5.0), (4, -0.3), (5, 0.2)]:
        fs = _with_threshold(_problem(seed=seed).feasible_set, 2, t)
        plain = lp.slater_slack(fs)
        monkeypatch.setattr(lp, "SHIFT_FROM", -math.inf)  # shift always
        shifted = lp.slater_slack(fs)
        monkeypatch.undo()
        assert shifted.xi == pytest.approx(plain.xi, abs=1e-9)


def test_the_relaxation_lp_raises_unsatisfiable_thresholds_exactly(monkeypatch):
    fs = _problem().feasible_set
    for t in [-4.0, -1.5]:  # trajectory comparison 2's least value is -3 here: -4 cannot hold, -1.5 can
        bad = _with_threshold(fs, 2, t)
        total, s = lp.minimum_total_violation(bad)
        zero = lambda f, data: (torch.zeros(f.n_constraints, dtype=torch.float64).numpy(), data.b)  # noqa: E731
        monkeypatch.setattr(lp, "_forced_relaxation", zero)
        total0, s0 = lp.minimum_total_violation(bad)
        monkeypatch.undo()
        assert total == pytest.approx(total0, abs=1e-8) and torch.allclose(s, s0, atol=1e-8)
    total, s = lp.minimum_total_violation(_with_threshold(fs, 2, -1e25))
    assert total == pytest.approx(1e25, rel=1e-12) and float(s[2]) == pytest.approx(1e25, rel=1e-12)


@pytest.mark.parametrize("mode", ["relax", "relax-total"])
def test_the_relaxation_modes_refuse_a_threshold_too_far_to_relax(mode):
    pr = _problem()
    bad = _with_threshold(pr.feasible_set, 2, -1e25)
    with pytest.raises(InputDataError, match="trajectory comparison 2 has threshold -1e\\+25.*fix the threshold"):
        audit(bad, pr.d_pi1, pr.d_pi2, method="lp", feasibility=mode)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = audit(_with_threshold(pr.feasible_set, 2, -4.0), pr.d_pi1, pr.d_pi2, method="lp", feasibility=mode)
    assert report.relaxation is not None and float(report.relaxation[2]) >= 1.0 - 1e-9


def test_a_tabular_trajectory_comparison_can_demand_at_most_its_return_range():
    """Its least value is ``-(upper - lower)`` times the number of steps where the two trajectories differ."""
    states = torch.tensor([[0, 1, 0]])
    tc = TrajectoryComparisons(states, torch.tensor([[0, 0, 0]]), states, torch.tensor([[1, 0, 1]]),
                               torch.tensor([-2.0], dtype=torch.float64))
    fs = FeasibleSet(RewardSpace.tabular(3, 2, 2), [], tc)
    assert float(fs.least_values()[0]) == -2.0 and not bool(unsatisfiable_rows(fs).any())
    assert bool(unsatisfiable_rows(fs.with_thresholds(torch.tensor([-1e-6], dtype=torch.float64))).all())


@pytest.mark.parametrize("lower, upper", [(0.0, 1.0), (1.0, 2.0), (-3.0, -1.0)])
def test_an_optimal_expert_in_float32_is_not_called_unsatisfiable(lower, upper):
    """Its bound is 0 in exact arithmetic; in float32 it came out up to +6.5e-7 over 200 random MDPs, above its
    threshold 0: the margin allows for the rounding of the set's dtype (256 eps (|t| + |least| + H))."""
    from robrel_torch.model.mdp import backward_induction

    worst = -1.0
    for seed in range(40):
        g = torch.Generator().manual_seed(seed)
        mdp = random_mdp(6, 3, 5, generator=g)
        occ = backward_induction(mdp.transitions, mdp.initial,
                                 torch.rand(5, 6, 3, generator=g, dtype=torch.float64)).occupancy
        mdp32 = TabularMDP(mdp.transitions.float(), mdp.initial.float())
        space = RewardSpace.tabular(5, 6, 3, lower=lower, upper=upper, dtype=torch.float32)
        fs = FeasibleSet(space, [Demonstration(mdp32, occ.float(), 0.0)])
        worst = max(worst, float(fs.least_values()[0]))
        assert not bool(unsatisfiable_rows(fs).any()) and unsatisfiable_error(fs) is None
    assert abs(worst) < 1e-5  # the bound is 0 up to float32 rounding
    # a threshold clearly below it still is
    bad = fs.with_thresholds(torch.tensor([-0.01], dtype=torch.float32))
    assert bool(unsatisfiable_rows(bad).all())


def test_the_demonstration_bound_takes_sparse_dynamics_too():
    pr = random_problem(80, 3, 4, seed=1, demonstrations=2, trajectory_comparisons=3, policy_comparisons=1,
                        successors=5)
    fs = pr.feasible_set
    assert type(fs.demo_dynamics).__name__ == "SparseTransitions"
    assert torch.allclose(fs.least_values()[:2], torch.zeros(2, dtype=torch.float64), atol=1e-12)
    dense = fs.with_dynamics(sparse=False)
    assert torch.is_tensor(dense.demo_dynamics)
    assert torch.allclose(fs.least_values(), dense.least_values(), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(pr=small_random_problems, row=st.integers(0, 10**6), u=st.floats(-1.0, 0.2))
def test_the_exact_slater_slack_never_exceeds_a_rows_own_margin(pr, row, u):
    """Against the exact Slater LP: whatever the other rows, ``xi <= t_i - least_i`` for every row (``least_i`` is a
    lower bound of its left side), so a flagged row always means an empty set (``xi < 0``).  Row ``i``'s threshold
    is moved to ``least_i + u H``."""
    fs = pr.feasible_set
    if fs.n_constraints == 0:
        return
    i = row % fs.n_constraints
    H = fs.space.shape[0]
    target = float(fs.least_values()[i]) + u * H
    moved = _with_threshold(fs, i, target)
    xi = lp.slater_slack(moved).xi
    assert xi <= u * H + 1e-7
    if bool(unsatisfiable_rows(moved)[i]):
        assert xi < -1e-9
