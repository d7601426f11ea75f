"""Rob-ReL from data: end to end against the exact-data answer, known transitions, bad input, seeding."""

import numpy as np
import pytest
import torch

from robrel_torch.auditing.pipeline import audit
from robrel_torch.errors import InputDataError
from robrel_torch.finite_sample.estimation import TrajectoryData
from robrel_torch.finite_sample.from_data import DemonstrationData, PolicyComparisonData, audit_from_data, feasible_set_from_data
from robrel_torch.finite_sample.synthetic_problem import synthetic_problem


@pytest.fixture(scope="module")
def problem():
    prob = synthetic_problem(seed=0)
    rep = audit(prob.exact_feasible_set(), *prob.exact_occupancies(), method="lp")
    return prob, float(rep.x_robust), float(rep.uninformativeness)


def _run(prob, data, seed, **kw):
    return audit_from_data(data.d1, data.d2, space=prob.space, demonstrations=data.demonstrations,
                           trajectory_comparisons=data.trajectory_comparisons,
                           policy_comparisons=data.policy_comparisons, method="lp", seed=seed, progress=False, **kw)


def test_end_to_end_errors_shrink(problem):
    prob, x, I = problem
    table = {}
    for n, reps in ((100, 3), (1000, 2), (10000, 1)):
        ex, ei = [], []
        for rep in range(reps):
            r = _run(prob, prob.sample(n, seed=rep), rep)
            ex.append(abs(r.x_hat - x)); ei.append(abs(r.uninformativeness - I))
        table[n] = (np.mean(ex), np.mean(ei))
    e = {n: a + b for n, (a, b) in table.items()}
    assert e[100] > e[1000] > e[10000], table
    assert e[10000] < e[100] / 4, table


def test_worst_case_loss_and_identities(problem):
    prob, _, _ = problem
    r = _run(prob, prob.sample(300, seed=0), 0, x=[0.0, 1.0])
    assert r.x_hat == pytest.approx((r.M_hat + r.m_hat) / 2)
    assert r.uninformativeness == pytest.approx((r.M_hat - r.m_hat) / 2)
    np.testing.assert_allclose(r.worst_case_loss(torch.tensor([0.0, 1.0])).numpy(),
                               [max(v - r.m_hat, r.M_hat - v) for v in (0.0, 1.0)])
    assert float(r.worst_case_loss(r.x_hat)) == pytest.approx(r.uninformativeness)
    # the estimated set holds exactly the empirical quantities
    est = r.estimated
    torch.testing.assert_close(est.feasible_set.demo_expert[0], est.expert_occupancies[0].occupancy)
    torch.testing.assert_close(est.feasible_set.demo_transitions[0], est.explorations[0].transitions)


def test_known_transitions_and_exact_occupancies_recover_exact_answer(problem):
    # with the true MDP for the demonstration and huge datasets the answer is (nearly) exact
    prob, x, I = problem
    data = prob.sample(20000, episodes=1, seed=1)
    demos = [DemonstrationData(d.expert, d.t, mdp=m) for d, m in zip(data.demonstrations, prob.demo_mdps)]
    r = audit_from_data(data.d1, data.d2, space=prob.space, demonstrations=demos,
                        trajectory_comparisons=data.trajectory_comparisons, policy_comparisons=data.policy_comparisons,
                        method="lp", progress=False)
    assert abs(r.x_hat - x) < 0.03 and abs(r.uninformativeness - I) < 0.03
    assert r.estimated.explorations == (None,)


def test_seeded(problem):
    prob, _, _ = problem
    data = prob.sample(200, seed=4)
    a, b = _run(prob, data, 11), _run(prob, data, 11)
    assert a.x_hat == b.x_hat and a.uninformativeness == b.uninformativeness
    assert torch.equal(a.estimated.explorations[0].data.states, b.estimated.explorations[0].data.states)


def test_pdsm_close_to_lp(problem):
    prob, _, _ = problem
    data = prob.sample(500, seed=2)
    lp = _run(prob, data, 0)
    pd = audit_from_data(data.d1, data.d2, space=prob.space, demonstrations=data.demonstrations,
                         trajectory_comparisons=data.trajectory_comparisons, policy_comparisons=data.policy_comparisons,
                         method="pdsm", seed=0, progress=False)
    assert abs(pd.x_hat - lp.x_hat) < 0.05 and abs(pd.uninformativeness - lp.uninformativeness) < 0.05


def test_bad_input(problem):
    prob, _, _ = problem
    data = prob.sample(50, seed=0)
    H = prob.space.shape[0]
    empty = TrajectoryData(torch.zeros(0, H, dtype=torch.long), torch.zeros(0, H, dtype=torch.long))
    with pytest.raises(InputDataError, match=r"D1 \(rollouts of pi1\): the dataset has zero trajectories"):
        _run(prob, type(data)(empty, data.d2, data.demonstrations, data.policy_comparisons,
                              data.trajectory_comparisons), 0)
    long = TrajectoryData(torch.zeros(3, H + 1, dtype=torch.long), torch.zeros(3, H + 1, dtype=torch.long))
    with pytest.raises(InputDataError, match="policy comparison 1 preferred dataset: trajectories have 4 steps, longer"):
        feasible_set_from_data(prob.space, policy_comparisons=[PolicyComparisonData(long, data.d1)], progress=False)
    bad = TrajectoryData(torch.full((2, H), 99), torch.zeros(2, H, dtype=torch.long))
    with pytest.raises(InputDataError, match="demonstration 1 expert dataset .*state 99"):
        feasible_set_from_data(prob.space, demonstrations=[DemonstrationData(bad, 0.1, mdp=prob.demo_mdps[0])],
                               progress=False)
    with pytest.raises(InputDataError, match="exactly one of"):
        DemonstrationData(data.d1, 0.1)
    with pytest.raises(InputDataError, match="needs an RF-Express budget"):
        DemonstrationData(data.d1, 0.1, model=data.demonstrations[0].model)


def test_docs_example_runs(capsys):
    import pathlib
    import re

    text = (pathlib.Path(__file__).parents[2] / "docs" / "finite-sample.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    exec(compile(code, "docs/finite-sample.md", "exec"), {})
    assert "x_hat =" in capsys.readouterr().out


def test_default_method_is_auto(problem):
    from robrel_torch.solvers.table import choose_method

    prob, _, _ = problem
    data = prob.sample(300, seed=0)
    r = audit_from_data(data.d1, data.d2, space=prob.space, demonstrations=data.demonstrations,
                        trajectory_comparisons=data.trajectory_comparisons,
                        policy_comparisons=data.policy_comparisons, seed=0, progress=False)
    assert r.report.method == choose_method(r.feasible_set) == "lp"  # a small problem: auto runs the exact LP
    exact = _run(prob, data, 0)  # the same data and seed, method="lp"
    assert (r.m_hat, r.M_hat) == (exact.m_hat, exact.M_hat)
