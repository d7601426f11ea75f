"""Certified bounds (auditing/certificate.py, certified_gap.py through audit()): intervals that provably contain m
and M, against the exact LP (scipy HiGHS, tolerance 1e-7)."""

import warnings

import pytest
import torch
from hypothesis import HealthCheck, example, given, settings, strategies as st

from robrel_torch import ConvergenceWarning, PDHGConfig, PDSMConfig, TrajectoryComparisons, audit
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.auditing.slater_point import slater_point
from robrel_torch.testing import random_problem
from strategies import small_random_problems

problems = small_random_problems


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
    assert float(ce.m_width) == float(ce.m_upper - ce.m_lower) and float(ce.gap) == max(float(ce.m_width),
                                                                                        float(ce.M_width))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pr=problems, method=st.sampled_from(["pdsm", "pdhg"]))
# found by HYPOTHESIS_PROFILE=explore: every comparison row orthogonal to the ones vector, where PDHG's step-size
# power iteration used to start (it stalled at 100,000 iterations, m's interval 0.060 wide against 0.03)
@example(pr=random_problem(2, 3, 3, seed=1400, features=None, demonstrations=0, trajectory_comparisons=4,
                           policy_comparisons=0), method="pdhg")
@example(pr=random_problem(2, 2, 5, seed=643443, demonstrations=2, trajectory_comparisons=7, policy_comparisons=0,
                           slack=0.5, features=3), method="pdhg")  # the report's m was outside its certificate
def test_first_order_certificates_contain_the_exact_bounds_and_are_narrow(pr, method):
    """The first-order Slater point (PDSM on the slack problem) and the default certified-gap rule: every interval
    contains the LP's bound and is at most 0.01 H wide (measured: 160 of 160 such audits, 80 problems x 2 methods)."""
    fs = pr.feasible_set
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        point = slater_point(fs, "pdsm")
        lo, hi = lp_bound(fs, pr.c, "min"), lp_bound(fs, pr.c, "max")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rep = audit(fs, pr.d_pi1, pr.d_pi2, method=method, certify=True, slater=point)
    ce = rep.certificate
    m, M = float(lo.value), float(hi.value)
    tol = 1e-7 * (1 + abs(m) + abs(M))
    assert float(ce.m_lower) <= m + tol <= float(ce.m_upper) + 2 * tol
    assert float(ce.M_lower) - tol <= M + tol <= float(ce.M_upper) + 2 * tol
    H = fs.space.shape[0]
    assert float(ce.m_width) <= 0.01 * H and float(ce.M_width) <= 0.01 * H
    assert not [w for w in caught if issubclass(w.category, ConvergenceWarning)]
    assert bool(fs.contains(ce.theta_min, 0.0)) and bool(fs.contains(ce.theta_max, 0.0))
    # the report's own m and M lie in their certificate (so within its width of the exact ones), x_robust with them;
    # 1e-12: a certificate whose two ends meet can come out inverted by a rounding unit (m_lower > m_upper)
    assert float(ce.m_lower) - 1e-12 <= float(rep.m) <= float(ce.m_upper) + 1e-12
    assert float(ce.M_lower) - 1e-12 <= float(rep.M) <= float(ce.M_upper) + 1e-12
    assert float(rep.x_robust) == pytest.approx((float(rep.m) + float(rep.M)) / 2, abs=1e-15)
    for value, inner, reward in ((rep.m, ce.m_upper, rep.reward_min), (rep.M, ce.M_lower, rep.reward_max)):
        if float(value) == float(inner):  # came down to the inner bound: the certified reward attains it
            assert bool(fs.contains(reward, 0.0))
            assert float((fs.space.pullback(pr.c) * reward).sum()) == pytest.approx(float(value), abs=1e-12)


def test_a_certified_first_order_report_keeps_m_and_M_in_their_certificate():
    """With the solver's own stopping rule off, PDHG's returned reward at ``seed=643443`` was a feasible one of value
    -0.2897, worse than the certified inner bound -0.3274 found at a check: the report said ``m = -0.2897`` beside
    ``m in [-0.3474, -0.3274]`` (0.0146 tolerance units from the LP's -0.3425).  In 150 random certified audits 54
    (PDSM) and 56 (PDHG) reports had a value outside its own certificate, PDHG's up to 0.0215 units off."""
    pr = random_problem(2, 2, 5, seed=643443, demonstrations=2, trajectory_comparisons=7, policy_comparisons=0,
                        slack=0.5, features=3)
    fs = pr.feasible_set
    rep = audit(fs, pr.d_pi1, pr.d_pi2, method="pdhg", certify=True)
    ce = rep.certificate
    assert float(rep.min_result.value) > float(ce.m_upper) + 0.01  # the case: the solver's value is outside
    assert float(rep.m) == float(ce.m_upper)
    assert torch.equal(rep.reward_min, ce.theta_min.to(rep.reward_min))
    m = float(lp_bound(fs, pr.c, "min").value)
    assert abs(float(rep.m) - m) <= float(ce.m_width) <= 0.01 * fs.space.tolerance_unit()


def test_certified_gap_shrinks_with_iterations():
    pr = random_problem(6, 3, 4, seed=0, demonstrations=1, trajectory_comparisons=8, policy_comparisons=2)
    gaps = []
    for its in (100, 400, 4000):  # a target no budget reaches: the iteration count decides
        rep = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, certify=True, certify_tol=1e-12,
                    config=PDSMConfig(iterations=its, warn=False))
        gaps.append(float(rep.certificate.gap))
    assert gaps[0] > gaps[1] > gaps[2]


def test_the_certified_gap_rule_stops_the_solve_at_its_target():
    """The rule, not the solver's tolerances, stops the solve: the widths meet the target (a looser target stops no
    later); a budget too small for the target gives a ConvergenceWarning."""
    pr = random_problem(6, 3, 4, seed=0, demonstrations=2, trajectory_comparisons=12, policy_comparisons=3)
    fs = pr.feasible_set
    H = fs.space.shape[0]
    its = {}
    for tol in (0.01, 0.05):
        rep = audit(fs, pr.d_pi1, pr.d_pi2, method="pdhg", certify=True, certify_tol=tol)
        assert rep.min_result.status == "stopped"
        assert float(rep.certificate.m_width) <= tol * H and float(rep.certificate.M_width) <= tol * H
        its[tol] = rep.min_result.iterations
    assert its[0.05] <= its[0.01]
    m, M = float(lp_bound(fs, pr.c, "min").value), float(lp_bound(fs, pr.c, "max").value)
    ce = rep.certificate
    assert float(ce.m_lower) <= m <= float(ce.m_upper) + 1e-7 and float(ce.M_lower) - 1e-7 <= M <= float(ce.M_upper)
    with pytest.warns(ConvergenceWarning, match="certify: pdhg stopped"):
        audit(fs, pr.d_pi1, pr.d_pi2, certify=True, config=PDHGConfig(iterations=64))


@pytest.mark.parametrize("iterations", [64, 320, 384, 512])
def test_the_budget_warning_says_exactly_when_an_interval_is_wider_than_the_target(iterations):
    """A certified audit warns (``ConvergenceWarning``) exactly when its budget ran out with some certified interval
    wider than ``certify_tol`` times the unit: at 64 PDHG iterations the gap is about 26x the target, at 320 and 384
    2.8x and 1.7x (within 10x: a rule loosened tenfold would keep quiet), at 512 0.67x (no warning)."""
    pr = random_problem(6, 3, 4, seed=0, demonstrations=2, trajectory_comparisons=12, policy_comparisons=3)
    fs = pr.feasible_set
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rep = audit(fs, pr.d_pi1, pr.d_pi2, certify=True, config=PDHGConfig(iterations=iterations))
    warned = [w for w in caught if issubclass(w.category, ConvergenceWarning) and "certify: pdhg stopped" in str(w.message)]
    wide = float(rep.certificate.gap) > 0.01 * fs.space.tolerance_unit()
    assert len(warned) == int(wide), (iterations, float(rep.certificate.gap))
    assert wide is (iterations < 512)


def test_zero_objective_and_identical_trajectories():
    pr = random_problem(4, 2, 3, seed=4, demonstrations=1, trajectory_comparisons=0, policy_comparisons=0)
    fs = pr.feasible_set
    s = torch.tensor([[1, 2, 3]] * 3)
    a = torch.tensor([[0, 1, 0]] * 3)
    same = fs.with_feedback(trajectory_comparisons=TrajectoryComparisons(s, a, s, a, torch.zeros(3)))
    rep = audit(same, pr.d_pi1, pr.d_pi1, certify=True, method="pdsm")  # c = 0
    assert float(rep.m) == 0.0 and float(rep.M) == 0.0
    assert float(rep.certificate.m_lower) <= 0.0 <= float(rep.certificate.M_upper)


def test_certificate_of_a_batch_contains_each_elements_exact_bounds():
    """A stacked batch: each element's certified interval contains its own LP bounds (tolerance 1e-7: HiGHS')."""
    from robrel_torch import FeasibleSet

    pr = random_problem(4, 2, 3, seed=6, demonstrations=1, trajectory_comparisons=3, policy_comparisons=1)
    fs = pr.feasible_set
    s = torch.tensor([[0, 1, 2]])
    a = torch.tensor([[1, 0, 1]])
    r = fs.space.reward(pr.theta_star)
    G = float(r[torch.arange(3), s[0], a[0]].sum())
    others = torch.tensor([[3, 3, 3]])
    G2 = float(r[torch.arange(3), others[0], torch.zeros(3, dtype=torch.long)].sum())
    # one extra comparison, oriented so that theta_star stays feasible
    pref, rej = ((s, a), (others, torch.zeros_like(others))) if G >= G2 else ((others, torch.zeros_like(others)), (s, a))
    extra = fs.with_feedback(trajectory_comparisons=TrajectoryComparisons(pref[0], pref[1], rej[0], rej[1],
                                                                          torch.tensor([0.05])))
    sets = [fs, extra]
    rep = audit(FeasibleSet.stack(sets), pr.d_pi1, pr.d_pi2, certify=True, config=PDSMConfig(iterations=500, warn=False))
    ce = rep.certificate
    assert ce.m_lower.shape == (2,) and ce.theta_min.shape == (2, fs.space.dim)
    for b, one in enumerate(sets):
        m, M = float(lp_bound(one, pr.c, "min").value), float(lp_bound(one, pr.c, "max").value)
        tol = 1e-7 * (1 + abs(m) + abs(M))
        assert float(ce.m_lower[b]) <= m + tol and float(ce.m_upper[b]) >= m - tol
        assert float(ce.M_lower[b]) <= M + tol and float(ce.M_upper[b]) >= M - tol
        assert bool(one.contains(ce.theta_min[b], 0.0)) and bool(one.contains(ce.theta_max[b], 0.0))


def test_the_certificates_page_runs():
    """docs/certificates.md: its python block runs as written (its asserts against the exact LP included)."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "certificates.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks
    for code in blocks:
        exec(compile(code, "docs/certificates.md", "exec"), {})


def test_an_offered_reward_gives_the_inner_bound_of_the_smallest_feasible_mix():
    """``CertifiedBounds.offer_inner`` moves an infeasible reward towards the Slater point just far enough
    (``FINAL_ROUNDS`` rounds of the grid: ``beta*`` to ``6e-8`` of its bracket): its inner bounds equal, to 1e-8 of
    the segment's objective change, the better of the Slater point's value and the value at ``beta*`` found by
    80 bisections on the exact constraint values (the feasible part of the segment is an interval ending at the
    Slater point: the set is convex).  Two rounds would leave errors of 3e-6 to 6e-5 here."""
    from robrel_torch.auditing.certificate import CertifiedBounds
    from robrel_torch.solvers.slack_problem import exact_values

    pr = random_problem(5, 3, 4, seed=2, demonstrations=2, trajectory_comparisons=6, policy_comparisons=2)
    fs = pr.feasible_set
    point = slater_point(fs, "lp")
    ts, ct = point.theta, fs.space.pullback(pr.c)
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        th = fs.space.project(ts + 0.6 * torch.randn(2, fs.space.dim, generator=gen, dtype=torch.float64))
        assert bool((exact_values(fs, th).amax(-1) > 0).all())  # both infeasible: the line search has work to do
        lo, hi = torch.zeros(2, dtype=torch.float64), torch.ones(2, dtype=torch.float64)
        for _ in range(80):
            mid = (lo + hi) / 2
            ok = exact_values(fs, th + mid.unsqueeze(-1) * (ts - th)).amax(-1) <= 0
            hi, lo = torch.where(ok, mid, hi), torch.where(ok, lo, mid)
        at_beta = (ct * (th + hi.unsqueeze(-1) * (ts - th))).sum(-1)
        at_slater = (ct * ts).sum(-1)
        want = torch.stack([torch.minimum(at_beta[0], at_slater), torch.maximum(at_beta[1], at_slater)])
        bounds = CertifiedBounds(fs, pr.c, point)
        bounds.offer_inner(th)
        scale = (ct * (ts - th)).sum(-1).abs()
        assert bool(((bounds.inner - want).abs() <= 1e-8 * scale + 1e-12).all()), (bounds.inner - want) / scale
