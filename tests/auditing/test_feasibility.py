"""The feasibility step (auditing/feasibility.py): empty sets, relaxations, the Slater slack and its warning,
and the "reward lies in the feasible set" test, against the exact Slater-slack LP."""

import warnings

import pytest
import torch

from robrel_torch import FeasibleSet, InfeasibleFeedbackError, SlaterWarning, TrajectoryComparisons, audit
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.auditing.feasibility import (FEASIBILITY_TOLERANCE, check_feasibility, reward_membership,
                                              slater_slacks)
from robrel_torch.solvers.lp import slater_slack
from robrel_torch.testing import random_problem


def _tight(pr):
    s = torch.tensor([[0] * pr.feasible_set.space.shape[0], [1] * pr.feasible_set.space.shape[0]])
    a = torch.zeros_like(s)
    # G(b) - G(a) <= 0 and G(a) - G(b) <= 0: feasible (equality) but never strictly
    return pr.feasible_set.with_feedback(trajectory_comparisons=TrajectoryComparisons(s, a, s.flip(0), a,
                                                                                      torch.zeros(2)))


def _contradiction(pr):
    fs = pr.feasible_set
    # the same pair both ways with negative thresholds: G(b) - G(a) <= -1 and G(a) - G(b) <= -1
    s = torch.tensor([[0] * fs.space.shape[0], [1] * fs.space.shape[0]])
    a = torch.zeros_like(s)
    tc = TrajectoryComparisons(s, a, s.flip(0), a, torch.tensor([-1.0, -1.0]))
    return fs.with_feedback(trajectory_comparisons=tc)


def test_empty_feasible_set_is_detected_before_solving():
    pr = random_problem(4, 2, 3, seed=1, demonstrations=1, trajectory_comparisons=3, policy_comparisons=1)
    bad = _contradiction(pr)
    with pytest.raises(InfeasibleFeedbackError, match="Slater slack"):
        audit(bad, pr.d_pi1, pr.d_pi2, feasibility="check")


@pytest.mark.parametrize("mode", ["relax", "relax-total"])
def test_relax_modes_audit_the_smallest_relaxation(mode):
    pr = random_problem(4, 2, 3, seed=1, demonstrations=1, trajectory_comparisons=3, policy_comparisons=1)
    bad = _contradiction(pr)
    with pytest.warns(SlaterWarning, match="relaxation"):
        rep = audit(bad, pr.d_pi1, pr.d_pi2, feasibility=mode, method="lp")
    delta = rep.relaxation
    assert delta is not None and torch.all(delta >= -1e-12)
    relaxed = bad.with_thresholds(delta)
    assert float(lp_bound(relaxed, pr.c, "min").value) == pytest.approx(float(rep.m), abs=1e-7)
    if mode == "relax":
        # uniform: the two contradicting comparisons need 1 each, so every threshold moves by 1
        assert torch.allclose(delta, torch.full_like(delta, float(delta[0])))
        assert float(delta[0]) == pytest.approx(1.0, abs=1e-6)
    else:
        # least total violation: 2 in total (either split between the contradicting pair)
        assert float(delta.sum()) == pytest.approx(2.0, abs=1e-6)


@pytest.mark.parametrize("mode", ["relax", "relax-total"])
def test_a_float32_set_keeps_its_relaxation_through_the_rounding(mode):
    """The smallest relaxation leaves a set without slack; rounding ``t_i + delta_i`` to float32 emptied it again:
    ``"relax"`` failed in HiGHS ("model_status is Unknown") and ``"relax-total"`` said "the feasible set is empty".
    A float32 set's relaxation is raised by ``RELAX_ROUNDING_UNITS`` of its rounding units."""
    from robrel_torch.auditing.feasibility import RELAX_ROUNDING_UNITS

    pr = random_problem(4, 2, 3, seed=3, demonstrations=1, trajectory_comparisons=6, policy_comparisons=1, features=3)
    bad = pr.feasible_set.with_thresholds(torch.full((pr.feasible_set.n_constraints,), -1.0, dtype=torch.float64))
    with pytest.warns(SlaterWarning, match="relaxation"):
        exact = audit(bad, pr.d_pi1, pr.d_pi2, feasibility=mode, method="lp")
    with pytest.warns(SlaterWarning, match="relaxation"):
        got = audit(bad.to(dtype=torch.float32), pr.d_pi1, pr.d_pi2, feasibility=mode, method="lp")
    # the float32 relaxation exceeds the float64 one by its margin only: a few rounding units of the thresholds
    margin = RELAX_ROUNDING_UNITS * torch.finfo(torch.float32).eps * 20
    assert bool((got.relaxation.double() >= exact.relaxation - 1e-6).all())
    assert bool((got.relaxation.double() <= exact.relaxation + margin).all())
    assert abs(float(got.m) - float(exact.m)) <= 1e-5 and abs(float(got.M) - float(exact.M)) <= 1e-5


def test_slater_warning_without_strictly_feasible_reward():
    pr = random_problem(4, 2, 2, seed=2, demonstrations=0, trajectory_comparisons=0, policy_comparisons=0)
    fs = pr.feasible_set
    s = torch.tensor([[0, 0], [1, 1]])
    a = torch.zeros_like(s)
    # G(b) - G(a) <= 0 and G(a) - G(b) <= 0: feasible (equality) but never strictly
    tight = fs.with_feedback(trajectory_comparisons=TrajectoryComparisons(s, a, s.flip(0), a, torch.zeros(2)))
    with pytest.warns(SlaterWarning, match="no strictly feasible"):
        audit(tight, pr.d_pi1, pr.d_pi2, feasibility="check", method="lp")


def _batch():
    """Three audits sharing space and demonstrations: feasible, empty, feasible without a strictly feasible reward."""
    pr = random_problem(4, 2, 2, seed=2, demonstrations=1, trajectory_comparisons=2, policy_comparisons=1)
    return pr, [pr.feasible_set, _contradiction(pr), _tight(pr)]


def test_batch_slack_is_the_exact_lp_per_element_and_the_empty_elements_are_named():
    pr, sets = _batch()
    batch = FeasibleSet.stack(sets)
    xi, theta = slater_slacks(batch)
    assert xi.dtype == torch.float64 and xi.shape == (3,) and theta.shape == (3, batch.space.dim)
    for b, fs in enumerate(sets):
        assert float(xi[b]) == pytest.approx(slater_slack(fs).xi, abs=1e-12)  # same LP, element by element
    with pytest.raises(InfeasibleFeedbackError, match=r"\(audit b\)") as err:
        check_feasibility(batch, "check", names=["a", "b", "c"])
    assert err.value.elements == (1,)
    with pytest.raises(InfeasibleFeedbackError, match=r"\(batch element 1\)") as err:
        audit(batch, pr.d_pi1, pr.d_pi2, feasibility="check", method="lp")
    assert err.value.elements == (1,)


def test_batch_warns_once_per_element_without_a_strictly_feasible_reward():
    pr, sets = _batch()
    batch = FeasibleSet.stack([sets[0], sets[2], sets[2]])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        feas = check_feasibility(batch, "check", names=["ok", "tight1", "tight2"])
    texts = [str(w.message) for w in caught if issubclass(w.category, SlaterWarning)]
    assert [t.split(":")[0] for t in texts] == ["audit tight1", "audit tight2"]
    assert all("no strictly feasible reward" in t for t in texts)
    assert feas.slack.shape == (3,) and feas.relaxation is None and feas.feasible_set is batch


def test_report_slater_slack_is_a_tensor_of_the_batch_shape():
    pr, sets = _batch()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SlaterWarning)
        rep = audit(FeasibleSet.stack([sets[0], sets[2]]), pr.d_pi1, pr.d_pi2, feasibility="check", method="lp")
        single = audit(sets[0], pr.d_pi1, pr.d_pi2, feasibility="check", method="lp")
    assert torch.is_tensor(rep.slater_slack) and rep.slater_slack.shape == (2,)
    assert rep.slater_slack.tolist() == pytest.approx([slater_slack(sets[0]).xi, slater_slack(sets[2]).xi], abs=1e-12)
    assert torch.is_tensor(single.slater_slack) and single.slater_slack.shape == ()
    assert audit(sets[0], pr.d_pi1, pr.d_pi2, feasibility="skip", method="lp").slater_slack is None


def test_skip_computes_nothing_and_bad_modes_are_rejected():
    pr, sets = _batch()
    feas = check_feasibility(sets[1], "skip")
    assert feas.slack is None and feas.slater_point is None and feas.feasible_set is sets[1]
    with pytest.raises(ValueError, match="feasibility must be one of"):
        check_feasibility(sets[0], "maybe")


def test_reward_membership_against_the_constraints_written_out():
    pr = random_problem(4, 2, 3, seed=7, demonstrations=1, trajectory_comparisons=4, policy_comparisons=1)
    fs = pr.feasible_set
    lo = lp_bound(fs, pr.c, "min")
    outside_box = fs.space.upper + 0.5
    # theta_star and the LP minimiser are feasible; a reward above the box is not
    thetas = torch.stack([pr.theta_star, lo.theta, outside_box])
    values, violation, inside = reward_membership(fs, thetas)
    assert values.shape == (3, fs.n_constraints) and violation.shape == (3,) and inside.shape == (3,)
    assert inside.tolist() == [True, True, False]
    # the trajectory comparisons written out: G(rej) - G(pref) - t
    r = fs.space.reward(pr.theta_star).reshape(-1)
    mD, mT = fs.n_demonstrations, fs.n_trajectory_comparisons
    direct = r[fs.tc_rejected].sum(-1) - r[fs.tc_preferred].sum(-1) - fs.tc_t
    assert torch.allclose(values[0, mD:mD + mT], direct, atol=1e-12)
    assert float(violation[1]) <= FEASIBILITY_TOLERANCE  # HiGHS' solution, to its 1e-7 tolerance


@pytest.mark.parametrize("j", [0, 2, 5])  # a demonstration, a trajectory comparison, the policy comparison
def test_reward_membership_draws_the_line_at_the_feasibility_tolerance(j):
    """A reward outside by 1e-5 (one constraint, or one box entry) is out; by 1e-7, in: the documented tolerance
    1e-6, written as numbers (a test in units of the constant would move with it).  The set is written so that ``theta_star`` has every other constraint at -1 and constraint ``j`` at the
    chosen violation (thresholds moved by ``with_thresholds``), and the box test moves one entry past the upper
    bound with every constraint 1 inside."""
    pr = random_problem(4, 2, 3, seed=7, demonstrations=1, trajectory_comparisons=4, policy_comparisons=1)
    fs, theta = pr.feasible_set, pr.theta_star
    v = fs.values(theta).detach()
    for excess, expected in ((1e-5, False), (1e-7, True)):
        delta = v + 1.0
        delta[j] = v[j] - excess
        _, violation, inside = reward_membership(fs.with_thresholds(delta), theta)
        assert float(violation) == pytest.approx(excess, rel=1e-6)
        assert bool(inside) is expected, (j, excess)
    loose = fs.with_thresholds(v + 1.0)
    for excess, expected in ((1e-5, False), (1e-7, True)):
        past = theta.clone()
        past[j] = fs.space.upper[j] + excess
        assert bool(reward_membership(loose, past)[2]) is expected, (j, excess)
