"""auditing/certified_gap.py: CertifiedGapRule on hand-made progress records built from the exact LP (scipy HiGHS):
it stops exactly when both certified widths are at most the target; it passes the caller's callback through;
certified_config scales the solver's own tolerances by 1e-9 and keeps the budget."""

import dataclasses

import pytest
import torch

from robrel_torch.auditing.certificate import CertifiedBounds
from robrel_torch.auditing.certified_gap import CertifiedGapRule, certified_config
from robrel_torch.auditing.slater_point import slater_point
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.solvers.pdhg import PDHGConfig
from robrel_torch.solvers.pdsm import PDSMConfig
from robrel_torch.solvers.result import SolverProgress
from robrel_torch.testing import random_problem


@pytest.fixture(scope="module")
def problem():
    pr = random_problem(4, 2, 3, seed=2, demonstrations=1, trajectory_comparisons=4, policy_comparisons=1)
    fs, c = pr.feasible_set, pr.c
    lo, hi = lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
    return fs, c, lo, hi, slater_point(fs, "lp")


def _progress(lo, hi, dual_lo, dual_hi, senses=("min", "max")):
    f = torch.float64
    return SolverProgress("pdsm", senses, 10, 100, torch.tensor([float(lo.value), float(hi.value)], dtype=f),
                          torch.tensor([dual_lo, dual_hi], dtype=f), torch.zeros(2, dtype=f),
                          torch.stack([lo.theta, hi.theta]), 0.0)


def test_rule_stops_when_both_widths_reach_the_target(problem):
    fs, c, lo, hi, point = problem
    m, M = float(lo.value), float(hi.value)
    # loose outer bounds (1 below m, 1 above M) and the LP's own optimisers as inner candidates: widths ~1
    rule = CertifiedGapRule(CertifiedBounds(fs, c, point), target=0.5)
    assert rule(_progress(lo, hi, m - 1.0, M + 1.0)) is False and not rule.met
    w = rule.widths()
    # the LP's optimisers are feasible to HiGHS' 1e-7: the line search moves them by at most about that
    assert w.shape == (2,) and torch.allclose(w, torch.ones(2, dtype=torch.float64), atol=1e-5)
    # tight outer bounds (the LP's optimum): the widths drop below the target and the rule stops
    assert rule(_progress(lo, hi, m, M)) is True and rule.met
    assert float(rule.widths().max()) <= 1e-5
    # a looser target on a fresh rule stops at the loose record already
    assert CertifiedGapRule(CertifiedBounds(fs, c, point), target=1.0 + 1e-4)(_progress(lo, hi, m - 1.0, M + 1.0))


def test_rule_passes_the_callers_callback_through(problem):
    fs, c, lo, hi, point = problem
    seen = []
    rule = CertifiedGapRule(CertifiedBounds(fs, c, point), target=1e-12, callback=lambda p: seen.append(p) or True)
    rec = _progress(lo, hi, float(lo.value) - 1, float(hi.value) + 1)
    assert rule(rec) is True and seen == [rec] and not rule.met  # the caller asked to stop; target not met
    # one sense only: the rule offers nothing and returns the callback's answer
    quiet = CertifiedGapRule(CertifiedBounds(fs, c, point), target=10.0, callback=lambda p: None)
    one = dataclasses.replace(rec, senses=("min",), dual_bound=rec.dual_bound[:1], theta=rec.theta[:1])
    assert quiet(one) is False and not quiet.met and bool(torch.isinf(quiet.bounds.m_lower))


def test_certified_config_scales_the_tolerances():
    assert certified_config("lp", None) is None
    pd = certified_config("pdsm", PDSMConfig(iterations=123, tol=1e-3))
    assert isinstance(pd, PDSMConfig) and pd.iterations == 123 and pd.warn is False
    assert pd.tol == pytest.approx(1e-12, rel=1e-12)
    default = certified_config("pdhg", None)
    base = PDHGConfig()
    assert default.tol == pytest.approx(base.tol * 1e-9, rel=1e-12)
    assert default.feasibility_tol == pytest.approx(base.feasibility_tol * 1e-9, rel=1e-12)
    assert default.iterations == base.iterations and default.warn is False
