"""The audit pipeline (auditing/pipeline.py): the API, the paper's properties (hypothesis) with the exact LP as
the solver, input checks, and one default method ("auto") at every entry point."""

import inspect

import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st

from robrel_torch import FeasibleSet, InputDataError, TrajectoryComparisons, audit, worst_case_loss
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.auditing.pipeline import audit_objective
from robrel_torch.testing import random_problem

problems = st.builds(
    lambda seed, S, A, H, feats, nd, nt, npc: random_problem(S, A, H, seed=seed, features=feats, demonstrations=nd,
                                                             trajectory_comparisons=nt, policy_comparisons=npc),
    seed=st.integers(0, 100_000), S=st.integers(2, 5), A=st.integers(1, 3), H=st.integers(1, 4),
    feats=st.sampled_from([None, 2, 3]), nd=st.integers(0, 2), nt=st.integers(0, 6), npc=st.integers(0, 2),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pr=problems)
def test_paper_properties(pr):
    rep = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method="lp")
    m, M = float(rep.m), float(rep.M)
    assert m <= M + 1e-9
    x_star = float((pr.c * pr.feasible_set.space.reward(pr.theta_star)).sum())
    assert m - 1e-7 <= x_star <= M + 1e-7  # the generating reward is feasible
    xs = torch.linspace(m - 1, M + 1, 11, dtype=torch.float64)
    assert torch.all(rep.worst_case_loss(xs) >= rep.uninformativeness - 1e-12)
    assert float(rep.worst_case_loss(rep.x_robust)) == pytest.approx(float(rep.uninformativeness), abs=1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 100_000), t=st.floats(-0.5, 0.5))
def test_adding_a_constraint_never_widens(seed, t):
    pr = random_problem(4, 2, 3, seed=seed, demonstrations=1, trajectory_comparisons=2, policy_comparisons=1)
    fs = pr.feasible_set
    base = audit(fs, pr.d_pi1, pr.d_pi2, method="lp")
    g = torch.Generator().manual_seed(seed)
    s = torch.randint(4, (2, 3), generator=g)
    a = torch.randint(2, (2, 3), generator=g)
    # orient the new comparison so that theta_star satisfies it (the set stays non-empty)
    r = fs.space.reward(pr.theta_star)
    G = r[torch.arange(3), s, a].sum(-1)
    i, j = (0, 1) if G[0] >= G[1] else (1, 0)
    tc = TrajectoryComparisons(s[i:i + 1], a[i:i + 1], s[j:j + 1], a[j:j + 1],
                               torch.tensor([float(G[j] - G[i]) + abs(t)]))
    more = audit(fs.with_feedback(trajectory_comparisons=tc), pr.d_pi1, pr.d_pi2, method="lp")
    assert float(more.m) >= float(base.m) - 1e-7
    assert float(more.M) <= float(base.M) + 1e-7


def test_audit_reports_estimates_and_rewards():
    pr = random_problem(5, 3, 4, seed=0, features=3)
    rep = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, x=[0.0, 0.1], rewards=[pr.theta_star, torch.full((3,), 9.0)],
                method="lp")
    m, M = float(rep.m), float(rep.M)
    assert torch.allclose(rep.estimate_losses.squeeze(-1) if rep.estimate_losses.dim() > 1 else rep.estimate_losses,
                          torch.tensor([max(0 - m, M - 0), max(0.1 - m, M - 0.1)], dtype=torch.float64))
    good, bad = rep.reward_estimates
    assert good.in_feasible_set and good.max_violation == 0.0
    assert good.x == pytest.approx(float((pr.c * pr.feasible_set.space.reward(pr.theta_star)).sum()))
    assert not bad.in_feasible_set  # outside the box [0, 1]^3
    assert good.worst_case_loss == pytest.approx(max(good.x - m, M - good.x))


def test_pdsm_audit_agrees_with_lp_audit():
    pr = random_problem(6, 3, 4, seed=5)
    a = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method="pdsm")
    b = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method="lp")
    assert a.method == "pdsm" and b.method == "lp"
    assert abs(float(a.m - b.m)) <= 0.04 and abs(float(a.M - b.M)) <= 0.04


def test_worst_case_loss_is_differentiable():
    x = torch.tensor([0.3], dtype=torch.float64, requires_grad=True)
    worst_case_loss(x, -1.0, 1.0).sum().backward()
    assert float(x.grad) == 1.0


def test_audit_bad_occupancy():
    pr = random_problem(4, 2, 3, seed=0)
    with pytest.raises(InputDataError, match="d_pi1"):
        audit(pr.feasible_set, pr.d_pi1[:, :2], pr.d_pi2)
    with pytest.raises(InputDataError, match="method"):
        audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method="simplex")


def test_auto_method_reports_what_ran():
    from robrel_torch.solvers.table import choose_method

    from robrel_torch.solvers.pdhg import PDHGConfig
    from robrel_torch.solvers.pdsm import PDSMConfig

    small = random_problem(4, 2, 3, seed=0)
    rep = audit(small.feasible_set, small.d_pi1, small.d_pi2, method="auto")
    assert rep.method == "lp" == choose_method(small.feasible_set)
    assert audit(small.feasible_set, small.d_pi1, small.d_pi2).method == "lp"  # "auto" is the default
    # a solver's config names the solver
    assert audit(small.feasible_set, small.d_pi1, small.d_pi2, config=PDSMConfig(iterations=50, warn=False)).method \
        == "pdsm"
    assert audit(small.feasible_set, small.d_pi1, small.d_pi2, config=PDHGConfig(iterations=50, warn=False)).method \
        == "pdhg"
    with pytest.raises(InputDataError, match="takes PDSMConfig"):
        audit(small.feasible_set, small.d_pi1, small.d_pi2, method="pdsm", config=PDHGConfig())
    with pytest.raises(InputDataError, match="method must be one of"):
        audit(small.feasible_set, small.d_pi1, small.d_pi2, method="simplex")
    # 3 + 2 demonstrations x H x S = 6,003 LP variables: too many for "lp"
    big_features = random_problem(150, 2, 20, seed=0, features=3, demonstrations=2, trajectory_comparisons=5,
                                  successors=3)
    assert choose_method(big_features.feasible_set) == "pdsm"
    big_tabular = random_problem(150, 2, 20, seed=0, demonstrations=2, trajectory_comparisons=5, successors=3)
    assert choose_method(big_tabular.feasible_set) == "pdhg"


@pytest.mark.parametrize("features", [2, 3])
def test_audit_with_linear_feedback(features):
    """The pipeline takes the linear-feedback block end to end: "auto" (the LP here), PDSM within 0.01 H,
    and certified PDSM bounds that contain the exact ones (to the LP's own 1e-7)."""
    import warnings

    from robrel_torch import PDSMConfig

    pr = random_problem(4, 2, 3, seed=features, features=features, demonstrations=1, trajectory_comparisons=3,
                        policy_comparisons=1, linear_feedback=3, slack=0.3)
    fs, H = pr.feasible_set, 3
    exact = audit(fs, pr.d_pi1, pr.d_pi2, x=[0.0])
    assert exact.method == "lp"
    x_star = float((pr.c * fs.space.reward(pr.theta_star)).sum())
    assert float(exact.m) - 1e-7 <= x_star <= float(exact.M) + 1e-7
    approx = audit(fs, pr.d_pi1, pr.d_pi2, method="pdsm")
    assert abs(float(approx.m - exact.m)) <= 0.01 * H and abs(float(approx.M - exact.M)) <= 0.01 * H
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cert = audit(fs, pr.d_pi1, pr.d_pi2, certify=True, config=PDSMConfig(iterations=300, warn=False)).certificate
    tol = 1e-7 * (1 + abs(float(exact.m)) + abs(float(exact.M)))
    assert float(cert.m_lower) <= float(exact.m) + tol and float(cert.M_upper) >= float(exact.M) - tol
@pytest.mark.parametrize("method", ["pdsm", "pdhg"])
@pytest.mark.parametrize("H,S,A", [(1, 3, 2), (3, 1, 2), (3, 3, 1), (1, 1, 1)])
def test_degenerate_shapes(H, S, A, method):
    pr = random_problem(S, A, H, seed=3, demonstrations=1, trajectory_comparisons=2, policy_comparisons=1)
    lo, hi = lp_bound(pr.feasible_set, pr.c, "min"), lp_bound(pr.feasible_set, pr.c, "max")
    rep = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method=method)
    assert rep.method == method
    assert abs(float(rep.m - lo.value)) <= 0.01 * H and abs(float(rep.M - hi.value)) <= 0.01 * H


def test_nan_inputs_are_rejected_with_a_location():
    pr = random_problem(4, 2, 3, seed=5)
    bad = pr.d_pi1.clone()
    bad[1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite value at \(h, s, a\)=\(1, 2, 0\)"):
        audit(pr.feasible_set, bad, pr.d_pi2)


def test_audit_objective_is_audit_for_a_given_difference_of_occupancies():
    pr = random_problem(4, 2, 3, seed=8, features=2)
    a = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, x=[0.0], rewards=[pr.theta_star], method="lp")
    b = audit_objective(pr.feasible_set, pr.c, [0.0], rewards=[pr.theta_star], method="lp")
    assert (float(a.m), float(a.M)) == (float(b.m), float(b.M))
    assert float(a.reward_estimates[0].x) == float(b.reward_estimates[0].x)
    assert float(a.m) == pytest.approx(float(lp_bound(pr.feasible_set, pr.c, "min").value), abs=1e-12)
    with pytest.raises(InputDataError, match="c: expected shape"):
        audit_objective(pr.feasible_set, pr.c[:2])
    bad = pr.c.clone()
    bad[0, 0, 0] = float("inf")
    with pytest.raises(InputDataError, match="must be finite"):
        audit_objective(pr.feasible_set, bad)
    with pytest.raises(InputDataError, match="x: estimates must be finite"):
        audit_objective(pr.feasible_set, pr.c, [float("nan")])
    with pytest.raises(InputDataError, match="names"):
        audit_objective(pr.feasible_set, pr.c, names=["a"])  # names are for the elements of a batch
    for x in ["0.5", True, [0.1, "a"], object()]:  # not numbers (a str or bool once passed, or raised TypeError)
        with pytest.raises(InputDataError, match="x: estimates must be"):
            audit_objective(pr.feasible_set, pr.c, x, method="lp")
    nan_reward = torch.full_like(pr.theta_star, float("nan"))  # a diverged reward model: once a NaN loss, silently
    with pytest.raises(InputDataError, match=r"rewards\[1\]: non-finite entries"):
        audit_objective(pr.feasible_set, pr.c, rewards=[pr.theta_star, nan_reward], method="lp")
    with pytest.raises(InputDataError, match=r"rewards\[0\]: expected a tensor of numbers"):
        audit_objective(pr.feasible_set, pr.c, rewards=["theta"], method="lp")
    # arguments of the wrong type (each raised AttributeError, TypeError or RuntimeError before)
    wrong = [(dict(rewards=pr.theta_star), "rewards: expected a list"), (dict(certify=torch.ones(2)), "certify:"),
             (dict(names=3), "names: expected a list of strings"), (dict(slater=pr.theta_star), "slater: expected"),
             (dict(config={"tol": 1e-3}), "config: expected an LPConfig")]
    for kwargs, message in wrong:
        with pytest.raises(InputDataError, match=message):
            audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method="lp", **kwargs)
    with pytest.raises(InputDataError, match="feasible_set: expected a FeasibleSet"):
        audit(pr.c, pr.d_pi1, pr.d_pi2)
    empty = FeasibleSet.stack([pr.feasible_set]).take(torch.tensor([], dtype=torch.int64))
    with pytest.raises(InputDataError, match="an empty batch"):  # was a ZeroDivisionError in every solver
        audit(empty, pr.d_pi1, pr.d_pi2, method="lp")
    with pytest.raises(InputDataError, match="d_pi2: expected a tensor of numbers"):
        audit(pr.feasible_set, pr.d_pi1, None)


def test_every_entry_point_defaults_to_auto():
    from robrel_torch.auditing.envelope import differentiable_bounds
    from robrel_torch.io.named_audits import solve_audits
    from robrel_torch.distributed import audit_bundle_distributed
    from robrel_torch.finite_sample.from_data import audit_from_data
    from robrel_torch.solvers.table import choose_method, solve_bounds

    for fn in (audit, audit_objective, solve_audits, audit_from_data, differentiable_bounds, audit_bundle_distributed,
               solve_bounds):
        assert inspect.signature(fn).parameters["method"].default == "auto", fn.__qualname__
    # and "auto" is what runs: the LP on a small problem, the exact LP's numbers
    pr = random_problem(4, 2, 3, seed=9)
    assert choose_method(pr.feasible_set) == "lp"
    d1 = pr.d_pi1.clone().requires_grad_(True)
    m, M = differentiable_bounds(pr.feasible_set, d1, pr.d_pi2)
    assert float(m.detach()) == float(lp_bound(pr.feasible_set, pr.c, "min").value)
    assert float(M.detach()) == float(lp_bound(pr.feasible_set, pr.c, "max").value)


@pytest.mark.parametrize("method", ["lp", "pdsm"])
def test_certify_gives_certified_losses_of_the_audited_rewards_too(method):
    """Under certify=True every worst-case loss (numbers x, audited rewards, report.worst_case_loss) is the certified
    max(x - m_lower, M_upper - x), an upper bound on the exact loss; without it, the solver's bounds."""
    from robrel_torch import PDSMConfig

    pr = random_problem(4, 2, 3, seed=3)
    config = PDSMConfig(iterations=400, warn=False) if method == "pdsm" else None
    rewards = [pr.theta_star, torch.zeros(pr.feasible_set.space.dim)]
    rep = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, x=[0.1], rewards=rewards, method=method, config=config,
                certify=True)
    exact = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, x=[0.1], rewards=rewards, method="lp")
    lo, hi = rep.certificate.m_lower, rep.certificate.M_upper
    for got, want in zip(rep.reward_estimates, exact.reward_estimates):
        assert torch.allclose(got.worst_case_loss, worst_case_loss(got.x, lo, hi), atol=1e-15, rtol=0)
        assert float(got.worst_case_loss) >= float(want.worst_case_loss) - 1e-12
    assert torch.allclose(rep.worst_case_loss(torch.tensor([0.1], dtype=torch.float64)), rep.estimate_losses, atol=1e-15, rtol=0)
    assert float(rep.estimate_losses[0]) >= float(exact.estimate_losses[0]) - 1e-12
    plain = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, rewards=rewards, method="lp")
    for est in plain.reward_estimates:
        assert float(est.worst_case_loss) == pytest.approx(float(worst_case_loss(est.x, plain.m, plain.M)), abs=1e-15)


def test_the_other_audit_entry_points_check_their_argument_types_too():
    """deploy_reward and audit_trajectories raised AttributeError ("'int' object has no attribute 'space'"),
    TypeError or RuntimeError on wrong types; they share audit()'s checks."""
    from robrel_torch import Trajectory
    from robrel_torch.auditing.reward_deployment import deploy_reward
    from robrel_torch.auditing.trajectory_preference import audit_trajectories

    pr = random_problem(4, 2, 3, seed=3, features=3)
    om1 = Trajectory(torch.tensor([0, 1, 2]), torch.tensor([0, 1, 1]))
    om2 = Trajectory(torch.tensor([1, 1, 3]), torch.tensor([1, 0, 1]))
    cases = [(lambda: deploy_reward(3), "feasible_set: expected a FeasibleSet"),
             (lambda: deploy_reward(pr.feasible_set, rewards=1.5), "rewards: expected a list"),
             (lambda: deploy_reward(pr.feasible_set, names=4), "names: expected a list of strings"),
             (lambda: deploy_reward(pr.feasible_set, config={}), "config: expected"),
             (lambda: audit_trajectories(None, om1, om2), "feasible_set: expected a FeasibleSet"),
             (lambda: audit_trajectories(pr.feasible_set, om1, om2, certify="yes"), "certify: expected"),
             (lambda: audit_trajectories(pr.feasible_set, ("x", [0, 1, 1]), om2), "omega1 states: expected a tensor")]
    for build, message in cases:
        with pytest.raises(InputDataError, match=message):
            build()
