"""An ensemble audited as its member mean plus each member (reference: the exact LP bounds and plain arithmetic)."""

import pytest
import torch

from robrel_torch import InputDataError
from robrel_torch.auditing.feasibility import FEASIBILITY_TOLERANCE
from robrel_torch.solvers.lp import lp_bounds
from robrel_torch.testing import random_problem
from robrel_torch.training.ensemble_audit import audit_ensemble
from robrel_torch.training.reward_nets import EnsembleTables


def test_member_mean_and_each_member():
    prob = random_problem(S=4, A=2, H=3, seed=3, demonstrations=0, trajectory_comparisons=6, policy_comparisons=0)
    fs = prob.feasible_set
    g = torch.Generator().manual_seed(0)
    members = torch.rand(4, 3, 4, 2, generator=g, dtype=torch.float64)
    members[0] = prob.feasible_set.space.reward(prob.theta_star)  # one member inside the feasible set
    res = audit_ensemble(fs, prob.d_pi1, prob.d_pi2, EnsembleTables(members, members.mean(0)), method="lp")
    c = prob.d_pi1 - prob.d_pi2
    m, M = (float(b.value) for b in lp_bounds(fs, c))
    x = (members * c).sum((1, 2, 3))
    assert float(res.report.m) == pytest.approx(m, abs=1e-9) and float(res.report.M) == pytest.approx(M, abs=1e-9)
    assert torch.allclose(res.member_x, x, atol=1e-12) and float(res.mean.x) == pytest.approx(float(x.mean()))
    for k, est in enumerate(res.members):
        assert float(est.worst_case_loss) == pytest.approx(max(float(x[k]) - m, M - float(x[k])), abs=1e-9)
        inside = bool(fs.contains(members[k].reshape(-1), FEASIBILITY_TOLERANCE))
        assert bool(est.in_feasible_set) == inside
    assert bool(res.members[0].in_feasible_set) and res.members_inside == sum(bool(e.in_feasible_set)
                                                                              for e in res.members)
    assert res.spread == pytest.approx(float(x.max() - x.min()))
    assert f"spread {res.spread:.4g}" in str(res)
    with pytest.raises(InputDataError, match=r"member tables must have shape \(K, 3, 4, 2\)"):
        audit_ensemble(fs, prob.d_pi1, prob.d_pi2, members[0])
