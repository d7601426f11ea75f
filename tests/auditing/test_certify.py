"""Certified bounds, the feasibility check (Slater slack), relaxations and degenerate problems."""

import warnings

import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st

from robrel_torch import (
    InfeasibleFeedbackError, PDSMConfig, SlaterWarning, TrajectoryComparisons, audit, lp_bound,
)
from robrel_torch.testing import random_problem

problems = st.builds(
    lambda seed, S, A, H, feats, nd, nt, npc: random_problem(S, A, H, seed=seed, features=feats, demonstrations=nd,
                                                             trajectory_comparisons=nt, policy_comparisons=npc),
    seed=st.integers(0, 10**6), S=st.integers(2, 5), A=st.integers(1, 3), H=st.integers(1, 4),
    feats=st.sampled_from([None, 2, 3]), nd=st.integers(0, 2), nt=st.integers(0, 6), npc=st.integers(0, 2),
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pr=problems, iterations=st.sampled_from([50, 200, 1000]))
def test_certified_interval_contains_the_exact_bounds(pr, iterations):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rep = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, x=[0.0], certify=True,
                    config=PDSMConfig(iterations=iterations, warn=False))
        lo, hi = lp_bound(pr.feasible_set, pr.c, "min"), lp_bound(pr.feasible_set, pr.c, "max")
    ce = rep.certificate
    m, M = float(lo.value), float(hi.value)
    tol = 1e-7 * (1 + abs(m) + abs(M))  # the LP reference's own tolerance
    assert float(ce.m_lower) <= m + tol and float(ce.M_upper) >= M - tol
    assert ce.m_upper is not None and ce.M_lower is not None
    assert float(ce.m_upper) >= m - tol and float(ce.M_lower) <= M + tol
    assert bool(pr.feasible_set.contains(ce.theta_min, 0.0)) and bool(pr.feasible_set.contains(ce.theta_max, 0.0))
    # the certified worst-case loss never under-reports
    assert float(rep.estimate_losses[0]) >= max(0.0 - m, M - 0.0) - tol


def test_certified_gap_shrinks_with_iterations():
    pr = random_problem(6, 3, 4, seed=0, demonstrations=1, trajectory_comparisons=8, policy_comparisons=2)
    gaps = []
    for its in (100, 400, 4000):
        rep = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, certify=True, config=PDSMConfig(iterations=its, warn=False))
        gaps.append(float(rep.certificate.gap))
    assert gaps[0] > gaps[1] > gaps[2]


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


def test_slater_warning_without_strictly_feasible_reward():
    pr = random_problem(4, 2, 2, seed=2, demonstrations=0, trajectory_comparisons=0, policy_comparisons=0)
    fs = pr.feasible_set
    s = torch.tensor([[0, 0], [1, 1]])
    a = torch.zeros_like(s)
    # G(b) - G(a) <= 0 and G(a) - G(b) <= 0: feasible (equality) but never strictly
    tight = fs.with_feedback(trajectory_comparisons=TrajectoryComparisons(s, a, s.flip(0), a, torch.zeros(2)))
    with pytest.warns(SlaterWarning, match="no strictly feasible"):
        audit(tight, pr.d_pi1, pr.d_pi2, feasibility="check", method="lp")


@pytest.mark.parametrize("method", ["pdsm", "pdhg"])
@pytest.mark.parametrize("H,S,A", [(1, 3, 2), (3, 1, 2), (3, 3, 1), (1, 1, 1)])
def test_degenerate_shapes(H, S, A, method):
    pr = random_problem(S, A, H, seed=3, demonstrations=1, trajectory_comparisons=2, policy_comparisons=1)
    lo, hi = lp_bound(pr.feasible_set, pr.c, "min"), lp_bound(pr.feasible_set, pr.c, "max")
    rep = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method=method)
    assert rep.method == method
    assert abs(float(rep.m - lo.value)) <= 0.01 * H and abs(float(rep.M - hi.value)) <= 0.01 * H


def test_zero_objective_and_identical_trajectories():
    pr = random_problem(4, 2, 3, seed=4, demonstrations=1, trajectory_comparisons=0, policy_comparisons=0)
    fs = pr.feasible_set
    s = torch.tensor([[1, 2, 3]] * 3)
    a = torch.tensor([[0, 1, 0]] * 3)
    same = fs.with_feedback(trajectory_comparisons=TrajectoryComparisons(s, a, s, a, torch.zeros(3)))
    rep = audit(same, pr.d_pi1, pr.d_pi1, certify=True, method="pdsm")  # c = 0
    assert float(rep.m) == 0.0 and float(rep.M) == 0.0
    assert float(rep.certificate.m_lower) <= 0.0 <= float(rep.certificate.M_upper)


def test_nan_inputs_are_rejected_with_a_location():
    pr = random_problem(4, 2, 3, seed=5)
    bad = pr.d_pi1.clone()
    bad[1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite value at \(h, s, a\)=\(1, 2, 0\)"):
        audit(pr.feasible_set, bad, pr.d_pi2)
