"""Assessing a trajectory preference (auditing/trajectory_preference.py): against the exact LP built by hand,
PDSM, batches, certified losses."""

import pytest
import torch

from robrel_torch import FeasibleSet, InputDataError, PDSMConfig, Trajectory
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.auditing.trajectory_preference import audit_trajectories, trajectory_objective
from robrel_torch.testing import random_policy, random_problem, sample_trajectories


def _problem(seed=0, features=None):
    pr = random_problem(S=4, A=2, H=3, seed=seed, features=features)
    g = torch.Generator().manual_seed(seed + 10)
    st, ac = sample_trajectories(pr.mdp, random_policy(4, 2, 3, generator=g), 4, generator=g)
    return pr, st, ac


@pytest.mark.parametrize("features", [None, 3])
def test_bounds_are_those_of_the_return_difference(features):
    pr, st, ac = _problem(features=features)
    fs = pr.feasible_set
    w1, w2 = Trajectory(st[0], ac[0]), Trajectory(st[1], ac[1])
    rep = audit_trajectories(fs, w1, w2, x=[0.0, 0.3], rewards=[pr.theta_star], method="lp")
    # the objective G(w1) - G(w2) written out: +1 on w1's (h, s, a), -1 on w2's
    c = torch.zeros(fs.space.shape, dtype=torch.float64)
    for h in range(3):
        c[h, st[0, h], ac[0, h]] += 1.0
        c[h, st[1, h], ac[1, h]] -= 1.0
    m, M = float(lp_bound(fs, c, "min").value), float(lp_bound(fs, c, "max").value)
    assert float(rep.m) == pytest.approx(m, abs=1e-9) and float(rep.M) == pytest.approx(M, abs=1e-9)
    r_star = fs.space.reward(pr.theta_star)
    x_star = float(w1.ret(r_star) - w2.ret(r_star))
    est = rep.reward_estimates[0]
    assert float(est.x) == pytest.approx(x_star, abs=1e-12) and bool(est.in_feasible_set)
    assert m - 1e-9 <= x_star <= M + 1e-9  # the target lies in the feasible set
    for q, x in enumerate((0.0, 0.3)):
        assert float(rep.estimate_losses[q]) == pytest.approx(max(x - m, M - x), abs=1e-9)
    pd = audit_trajectories(fs, (st[0], ac[0]), (st[1], ac[1]), method="pdsm", config=PDSMConfig(warn=False))
    assert float(pd.m) == pytest.approx(m, abs=2e-2) and float(pd.M) == pytest.approx(M, abs=2e-2)


def test_a_batch_takes_one_pair_per_element_and_certified_losses_contain_the_exact_ones():
    pr, st, ac = _problem(seed=2)
    sets = [pr.feasible_set, pr.feasible_set.select(torch.arange(pr.feasible_set.n_constraints) != 1)]
    batch = FeasibleSet.stack(sets)
    pairs = ((st[:2], ac[:2]), (st[2:], ac[2:]))
    rep = audit_trajectories(batch, *pairs, x=[0.2], rewards=[pr.theta_star], method="lp", certify=True)
    for b, fs in enumerate(sets):
        one = audit_trajectories(fs, (st[b], ac[b]), (st[2 + b], ac[2 + b]), x=[0.2], rewards=[pr.theta_star],
                                 method="lp")
        assert float(rep.m[b]) == pytest.approx(float(one.m), abs=1e-9)
        assert float(rep.M[b]) == pytest.approx(float(one.M), abs=1e-9)
        exact_x, exact_r = float(one.estimate_losses[0]), float(one.reward_estimates[0].worst_case_loss)
        cert_x, cert_r = float(rep.estimate_losses[0, b]), float(rep.reward_estimates[0].worst_case_loss[b])
        # certified: from the certificate's outer bounds (the LP's optimum widened by its tolerance), so strictly
        # above the exact loss, and within that tolerance of it
        cert = rep.certificate
        lo, hi = float(cert.m_lower[b]), float(cert.M_upper[b])
        x_r = float(rep.reward_estimates[0].x[b])
        assert cert_r == pytest.approx(max(x_r - lo, hi - x_r), abs=1e-15)
        assert cert_x == pytest.approx(max(0.2 - lo, hi - 0.2), abs=1e-15)
        assert exact_x < cert_x <= exact_x + 1e-6 and exact_r < cert_r <= exact_r + 1e-6
        assert float(rep.worst_case_loss(0.2)[b]) == pytest.approx(cert_x, abs=1e-15)


def test_wrong_trajectories_are_clear_errors():
    pr, st, ac = _problem()
    fs = pr.feasible_set
    with pytest.raises(InputDataError, match=r"omega2: states and actions must both have shape \(\*B, H=3\)"):
        trajectory_objective(fs, (st[0], ac[0]), (st[0, :2], ac[0, :2]))
    with pytest.raises(InputDataError, match=r"2 trajectories each, for a feasible set of batch shape \(\)"):
        trajectory_objective(fs, (st[:2], ac[:2]), (st[2:], ac[2:]))
    with pytest.raises(InputDataError, match="omega1: expected a Trajectory"):
        trajectory_objective(fs, "w1", (st[0], ac[0]))
