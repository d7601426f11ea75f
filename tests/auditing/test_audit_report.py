"""The report (auditing/audit_report.py): worst-case losses, audited rewards (single and batched), and
report_from_bounds, against the exact LP and per-element audits."""

import pytest
import torch

from robrel_torch import FeasibleSet, audit
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.auditing.audit_report import report_from_bounds, worst_case_loss
from robrel_torch.io import read_bundle

from conftest import Problem


def _bundle(tmp_path, features=False):
    p = Problem(tmp_path / "b", features=features, audits=("a", "b", "c"))
    return read_bundle(p.path)


@pytest.mark.parametrize("features", [False, True])
def test_batched_audited_rewards_match_single_audits_and_the_lp(tmp_path, features):
    b = _bundle(tmp_path, features)
    sets = list(b.audits.values())
    space = sets[0].space
    (_, shared), = b.reward_models  # one reward for every element (k,)
    mins = torch.stack([lp_bound(fs, b.c, "min").theta for fs in sets])  # one per element (B, k)
    rolled = mins.roll(1, 0)  # element b gets the minimiser of element b - 1
    per_element = rolled if features else space.reward(rolled)  # tabular: given as (B, H, S, A)
    batch = FeasibleSet.stack(sets)
    rep = audit(batch, b.d1, b.d2, x=[0.1], rewards=[shared, mins, per_element], method="lp")
    n = batch.n_constraints
    for est in rep.reward_estimates:
        assert est.theta.shape == (3, space.dim) and est.x.shape == (3,) and est.x.dtype == torch.float64
        assert est.in_feasible_set.shape == (3,) and est.in_feasible_set.dtype == torch.bool
        assert est.max_violation.shape == (3,) and est.values.shape == (3, n) and est.worst_case_loss.shape == (3,)
    own = rep.reward_estimates[1]
    for i, fs in enumerate(sets):
        # the LP minimiser of element i implies x = m_i and lies in its own feasible set (HiGHS' 1e-7 < 1e-6)
        assert float(own.x[i]) == pytest.approx(float(lp_bound(fs, b.c, "min").value), abs=1e-9)
        assert bool(own.in_feasible_set[i])
        one = audit(fs, b.d1, b.d2, x=[0.1], rewards=[shared, mins[i], rolled[i]], method="lp")
        for got, want in zip(rep.reward_estimates, one.reward_estimates):
            assert want.x.shape == () and want.values.shape == (fs.n_constraints,)
            assert float(got.x[i]) == pytest.approx(float(want.x), abs=1e-12)
            assert bool(got.in_feasible_set[i]) == bool(want.in_feasible_set)
            assert float(got.max_violation[i]) == pytest.approx(float(want.max_violation), abs=1e-12)
            assert float(got.worst_case_loss[i]) == pytest.approx(float(want.worst_case_loss), abs=1e-12)
            # the batch's constraints are the element's, then padding (value exactly 0)
            nT, nD = fs.n_trajectory_comparisons, fs.n_demonstrations
            padded = torch.cat([got.values[i, :nD + nT], got.values[i, nD + batch.n_trajectory_comparisons:]])
            assert torch.allclose(padded, want.values, atol=1e-12)
            assert torch.all(got.values[i, nD + nT:nD + batch.n_trajectory_comparisons] == 0)
        assert float(rep.estimate_losses[0, i]) == pytest.approx(float(one.estimate_losses[0]), abs=1e-12)


def test_batched_rewards_of_the_wrong_shape_are_rejected(tmp_path):
    b = _bundle(tmp_path)
    batch = FeasibleSet.stack(list(b.audits.values()))
    with pytest.raises(ValueError, match=r"rewards\[0\]: expected shape"):
        audit(batch, b.d1, b.d2, rewards=[torch.zeros(2, batch.space.dim)], method="lp")


def test_report_from_bounds_derives_every_number_from_the_two_results():
    from robrel_torch.testing import random_problem

    pr = random_problem(4, 2, 3, seed=3)
    fs = pr.feasible_set
    lo, hi = lp_bound(fs, pr.c, "min"), lp_bound(fs, pr.c, "max")
    rep = report_from_bounds(lo, hi, estimates=torch.tensor([0.0, 0.2], dtype=torch.float64), seconds=1.5)
    m, M = float(lo.value), float(hi.value)
    assert float(rep.x_robust) == (M + m) / 2 and float(rep.uninformativeness) == (M - m) / 2
    assert rep.estimate_losses.tolist() == [max(0.0 - m, M - 0.0), max(0.2 - m, M - 0.2)]
    assert rep.method == "lp" and rep.seconds == 1.5 and rep.slater_slack is None and rep.certificate is None
    assert rep.m.dtype == torch.float64 and rep.max_violation.shape == ()


def test_worst_case_loss_broadcasts_over_estimates_and_batches():
    m = torch.tensor([-1.0, 0.0], dtype=torch.float64)
    M = torch.tensor([1.0, 2.0], dtype=torch.float64)
    x = torch.tensor([[0.0], [1.5]], dtype=torch.float64)
    assert worst_case_loss(x, m, M).tolist() == [[1.0, 2.0], [2.5, 1.5]]
    assert float(worst_case_loss(0.25, -1.0, 1.0)) == 1.25
