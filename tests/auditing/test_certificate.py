"""Certified bounds (auditing/certificate.py): intervals that provably contain m and M, against the exact LP."""

import warnings

import torch
from hypothesis import HealthCheck, given, settings, strategies as st

from robrel_torch import PDSMConfig, TrajectoryComparisons, audit, lp_bound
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
