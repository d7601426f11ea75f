"""RobustAuditor (warm refresh, buffers, state_dict), differentiable bounds, callbacks, the PbRL loop."""

import csv
import sys
from pathlib import Path

import pytest
import torch

from robrel_torch import TrajectoryComparisons
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.training.auditor import RobustAuditor
from robrel_torch.training.callbacks import CSVRoundLogger
from robrel_torch.auditing.envelope import differentiable_bounds
from robrel_torch.testing import random_problem

ROOT = Path(__file__).resolve().parents[2]


def _split(fs):
    """The feasible set's trajectory comparisons as index tensors (preferred/rejected states and actions)."""
    H, S, A = fs.space.shape
    base = torch.arange(H) * S * A

    def unflat(idx):
        rem = idx - base
        return rem // A, rem % A

    ps, pa = unflat(fs.tc_preferred)
    rs, ra = unflat(fs.tc_rejected)
    return ps, pa, rs, ra, fs.tc_t


def make(seed=0):
    pr = random_problem(8, 3, 4, seed=seed, demonstrations=1, trajectory_comparisons=12, policy_comparisons=2)
    fs = pr.feasible_set
    ps, pa, rs, ra, t = _split(fs)
    demo = [__import__("robrel_torch").Demonstration(
        __import__("robrel_torch").TabularMDP(fs.demo_transitions[0], fs.demo_initial[0]), fs.demo_expert[0],
        float(fs.demo_t[0]))]
    return pr, fs, (ps, pa, rs, ra, t), demo


def test_auditor_matches_lp_and_warm_refresh_is_cheaper():
    pr, fs, (ps, pa, rs, ra, t), demo = make()
    auditor = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, demonstrations=demo)
    auditor.add_trajectory_comparisons(ps[:-1], pa[:-1], rs[:-1], ra[:-1], t[:-1])
    m, M = auditor.refresh()
    cold_first = auditor.last_iterations
    # one more comparison: warm refresh versus a cold solve of the same set
    auditor.add_trajectory_comparisons(ps[-1:], pa[-1:], rs[-1:], ra[-1:], t[-1:])
    m, M = auditor.refresh()
    warm = auditor.last_iterations
    full = auditor.feasible_set
    lo, hi = lp_bound(full, pr.c, "min"), lp_bound(full, pr.c, "max")
    H = 4
    assert abs(float(m - lo.value)) <= 0.01 * H and abs(float(M - hi.value)) <= 0.01 * H
    cold = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, demonstrations=demo)
    cold.add_trajectory_comparisons(ps, pa, rs, ra, t)
    cold.refresh()
    assert warm < cold.last_iterations, (warm, cold.last_iterations, cold_first)
    # forward: the worst-case loss, differentiable in x
    x = torch.tensor([0.0, float(m)], dtype=torch.float64, requires_grad=True)
    loss = auditor(x)
    assert torch.allclose(loss.detach(), torch.maximum(x.detach() - m, M - x.detach()))
    loss.sum().backward()
    assert x.grad is not None
    rep = auditor.report(x=[0.0])
    assert float(rep.m) == float(m) and rep.estimate_losses.shape == (1,)


def test_penalty_is_zero_on_the_target_and_positive_outside():
    pr, fs, (ps, pa, rs, ra, t), demo = make(1)
    auditor = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, trajectory_comparisons=TrajectoryComparisons(ps, pa, rs, ra, t))
    assert float(auditor.penalty(pr.theta_star)) == 0.0
    bad = pr.theta_star.clone()
    assert float(auditor.penalty(torch.zeros_like(bad) + 5)) > 0  # far outside: comparisons violated
    theta = pr.theta_star.clone().requires_grad_(True)
    auditor.penalty(theta * 0 + 3).backward()


def test_penalty_is_the_sum_of_the_violations_written_out():
    """``penalty(theta) = sum_i max(0, G_rej_i - G_pref_i - t_i)``, the returns summed from the index tensors by hand.
    The thresholds put ``theta_0`` exactly on every comparison, then move it: 1e-6 inside (adds 0), or outside by
    0.25, 0.5, 1 (adds those): a penalty that shifted or smoothed the hinge would be off by more than 1e-12."""
    pr, fs, (ps, pa, rs, ra, _), _ = make(1)
    theta0 = pr.theta_star.to(torch.float64)
    r = fs.space.reward(theta0)
    H = r.shape[0]
    h = torch.arange(H)

    def returns(theta, s, a):
        return fs.space.reward(theta)[h, s, a].sum(-1)

    on = returns(theta0, rs, ra) - returns(theta0, ps, pa)  # (m,) G_rej - G_pref at theta_0
    outside = torch.tensor([0.25, 0.5, 1.0], dtype=torch.float64)
    move = torch.full_like(on, 1e-6)
    move[:3] = -outside
    auditor = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2,
                            trajectory_comparisons=TrajectoryComparisons(ps, pa, rs, ra, on + move))
    assert float(auditor.penalty(theta0)) == pytest.approx(float(outside.sum()), abs=1e-12)
    g = torch.Generator().manual_seed(3)
    thetas = torch.rand(5, theta0.numel(), generator=g, dtype=torch.float64)
    direct = torch.stack([torch.relu(returns(th, rs, ra) - returns(th, ps, pa) - (on + move)).sum() for th in thetas])
    torch.testing.assert_close(auditor.penalty(thetas), direct, rtol=0, atol=1e-12)


def test_state_dict_round_trip_and_device_move():
    pr, fs, (ps, pa, rs, ra, t), demo = make(2)
    a = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, trajectory_comparisons=TrajectoryComparisons(ps, pa, rs, ra, t))
    m, M = a.refresh()
    sd = a.state_dict()
    b = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2)
    b.load_state_dict(sd)
    assert b.feasible_set.n_trajectory_comparisons == len(t)
    assert torch.equal(b.m_hat, m)
    b.to("cpu")
    m2, M2 = b.refresh()  # warm from the loaded state
    assert abs(float(m2 - m)) <= 0.04 and abs(float(M2 - M)) <= 0.04


def test_buffers_are_the_constraint_tensors_and_round_trip_exactly():
    """One buffer per ConstraintTensors field; a loaded auditor rebuilds the very same feasible set, and a
    checkpoint written before the linear-feedback block (no ``lf_*`` keys) still loads strictly."""
    from robrel_torch.model.constraint_tensors import ConstraintTensors

    pr, fs, (ps, pa, rs, ra, t), demo = make(3)
    a = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, demonstrations=demo)
    a.add_trajectory_comparisons(ps, pa, rs, ra, t)
    sd = a.state_dict()
    names = ConstraintTensors.field_names()
    assert set(names) <= set(sd) and "lf_coef" in names
    for name in names:  # state_dict detaches: the same storage
        assert sd[name].data_ptr() == getattr(a.feasible_set.tensors, name).data_ptr()
    assert a.feasible_set is a.feasible_set  # cached while the buffers are the same
    b = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2)
    b.load_state_dict(sd)
    for name in names:
        x, y = getattr(a.feasible_set, name), getattr(b.feasible_set, name)
        assert x.dtype == y.dtype and torch.equal(x, y), name
    assert b.labels == a.labels
    theta = torch.rand(2, fs.space.dim, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert torch.equal(a.penalty(theta), b.penalty(theta))
    old = {key: v for key, v in sd.items() if not key.startswith("lf_")}
    c = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2)
    c.load_state_dict(old)  # strict
    assert c.feasible_set.n_constraints == a.feasible_set.n_constraints and c.feasible_set.n_linear_feedback == 0
    first = c.feasible_set
    c.to(torch.float32)  # new buffers: a new set over them
    assert c.feasible_set is not first and c.feasible_set.tc_t.dtype == torch.float32
    # a checkpoint from before bad demonstrations (no demo_sign) loads strictly: every demonstration an expert
    older = {key: v for key, v in old.items() if key != "demo_sign"}
    e = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2)
    e.load_state_dict(older)
    assert e.feasible_set.demo_sign.tolist() == [1.0] and torch.equal(e.penalty(theta), a.penalty(theta))


def test_differentiable_bounds_match_finite_differences_of_the_lp():
    # features: the LP optimum is a unique vertex (with tabular rewards, entries where c = 0 make the
    # minimiser non-unique and the one-sided derivatives differ, so no gradient exists there)
    pr = random_problem(5, 2, 3, seed=4, demonstrations=1, trajectory_comparisons=4, policy_comparisons=1, features=3)
    fs = pr.feasible_set
    d1 = pr.d_pi1.clone().requires_grad_(True)
    m, M = differentiable_bounds(fs, d1, pr.d_pi2)
    (m + 2 * M).backward()
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        v = torch.randn(d1.shape, generator=g, dtype=torch.float64)
        eps = 1e-6
        f = lambda d: float(lp_bound(fs, d - pr.d_pi2, "min").value) + 2 * float(lp_bound(fs, d - pr.d_pi2, "max").value)  # noqa: E731
        fd = (f(pr.d_pi1 + eps * v) - f(pr.d_pi1 - eps * v)) / (2 * eps)
        assert abs(fd - float((d1.grad * v).sum())) < 1e-5


def test_csv_round_logger(tmp_path):
    pr, fs, (ps, pa, rs, ra, t), demo = make(3)
    a = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, trajectory_comparisons=TrajectoryComparisons(ps, pa, rs, ra, t))
    log = CSVRoundLogger(tmp_path / "r.csv", estimate=lambda: 0.25)
    log.on_round(a, 1)
    rows = list(csv.DictReader((tmp_path / "r.csv").open()))
    m, M = (float(v) for v in a.bounds())
    assert rows[0]["round"] == "1" and float(rows[0]["m"]) == m
    assert float(rows[0]["worst_case_loss"]) == pytest.approx(max(0.25 - m, M - 0.25))
    assert rows[0]["labels"] == str(a.feasible_set.n_constraints)  # default: the constraints
    counted = CSVRoundLogger(tmp_path / "l.csv", estimate=lambda: 0.25, labels=lambda: 7)
    counted.on_round(a, 1)
    assert next(csv.DictReader((tmp_path / "l.csv").open()))["labels"] == "7"


def test_pbrl_loop_example(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "audits"))
    try:
        import pbrl_loop
    finally:
        sys.path.pop(0)
    hist = pbrl_loop.run(rounds=3, per_round=4, threshold=0.0, out=tmp_path, plot=True)
    assert len(hist) == 3 and (tmp_path / "interval.png").stat().st_size > 1000
    # one label = one annotated pair (two comparisons): the screen, the plot's data and rounds.csv agree
    shown = capsys.readouterr().out
    logged = [int(r["labels"]) for r in csv.DictReader((tmp_path / "rounds.csv").open())]
    assert [h["labels"] for h in hist] == logged == [4, 8, 12]
    for h in hist:
        assert f"round {h['round']:2d} labels {h['labels']:3d} ({2 * h['labels']} comparisons)" in shown
    assert shown.strip().splitlines()[-1] == f"wrote {tmp_path / 'rounds.csv'} and {tmp_path / 'interval.png'}"
    for h in hist:
        # the hidden reward is feasible, so the truth lies in the interval (PDSM accuracy 0.01 H)
        assert h["m"] - 0.05 <= h["true"] <= h["M"] + 0.05
        assert h["worst_case_loss"] >= h["uninformativeness"] - 1e-9
    # more labels never widen the interval (beyond solver accuracy)
    assert hist[-1]["M"] - hist[-1]["m"] <= hist[0]["M"] - hist[0]["m"] + 0.05
    assert len((tmp_path / "rounds.csv").read_text().splitlines()) == 4
    # the stopping rule: with a threshold above the first round's uninformativeness, one round only
    first = hist[0]["uninformativeness"]
    stopped = pbrl_loop.run(rounds=3, per_round=4, threshold=first + 1e-6, out=tmp_path / "again", plot=False)
    assert len(stopped) == 1


def test_suggest_queries_ranks_like_the_exact_lp_and_warm_starts_from_the_auditor():
    from robrel_torch.auditing.active_queries import rank_queries
    from robrel_torch.testing import random_policy, sample_trajectories

    pr = random_problem(4, 2, 3, seed=2, demonstrations=1, trajectory_comparisons=3, policy_comparisons=0, features=3)
    fs = pr.feasible_set
    ps, pa, rs, ra, t = _split(fs)
    demo = [__import__("robrel_torch").Demonstration(
        __import__("robrel_torch").TabularMDP(fs.demo_transitions[0], fs.demo_initial[0]), fs.demo_expert[0],
        float(fs.demo_t[0]))]
    aud = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, demonstrations=demo,
                        trajectory_comparisons=TrajectoryComparisons(ps, pa, rs, ra, t))
    g = torch.Generator().manual_seed(3)
    st, ac = sample_trajectories(pr.mdp, random_policy(4, 2, 3, generator=g), 16, generator=g)
    pool = TrajectoryComparisons(st[:8], ac[:8], st[8:], ac[8:], torch.zeros(8, dtype=torch.float64))
    aud.refresh()
    ranking = aud.rank_queries(pool)
    exact = rank_queries(aud.feasible_set, pr.c, pool, method="lp")
    assert ranking.method == "pdsm" and torch.allclose(ranking.gains, exact.gains, atol=1.5e-2)
    top = aud.suggest_queries(pool, k=3)
    assert top.shape == (3,) and torch.equal(top, ranking.order[:3])
    warm = aud.rank_queries(pool, warm_start=True)  # the answers' batch from the auditor's own PDSM state
    assert torch.allclose(warm.gains, exact.gains, atol=1.5e-2)
    # the suggested queries are among the best by the exact gains (PDSM's bounds are 6e-3-accurate)
    assert float(exact.gains[top].min()) >= float(exact.gains.sort(descending=True).values[2]) - 3e-2
    assert aud.m_hat == pytest.approx(float(exact.m), abs=1e-2)  # suggest_queries leaves the auditor's bounds alone


def _separating(space, inside, outside):
    """A trajectory comparison (index tensors and threshold) that holds at ``inside`` and fails at ``outside``: per
    stage the rejected path takes the entry where ``r(outside) - r(inside)`` is largest, the preferred the smallest,
    and ``t`` is half-way between the two return differences."""
    H, S, A = space.shape
    w = (space.reward(outside) - space.reward(inside)).reshape(H, S * A)
    rej, pref = w.argmax(-1), w.argmin(-1)

    def diff(theta):
        r = space.reward(theta).reshape(H, S * A)
        return float(r[torch.arange(H), rej].sum() - r[torch.arange(H), pref].sum())

    t = (diff(inside) + diff(outside)) / 2
    return (pref // A).unsqueeze(0), (pref % A).unsqueeze(0), (rej // A).unsqueeze(0), (rej % A).unsqueeze(0), \
        torch.tensor([t])


@pytest.mark.parametrize("slater_method", ["lp", "pdsm"])
def test_certified_refreshes_reuse_the_slater_point_until_new_feedback_cuts_it(slater_method):
    """Every certified refresh contains the LP's m and M; the Slater point is computed once, re-verified at each
    refresh, kept while the new rows leave it its slack, and recomputed when a new row makes it infeasible."""
    pr, fs, (ps, pa, rs, ra, t), demo = make(1)
    auditor = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, demonstrations=demo, certify=True,
                            slater_method=slater_method)
    sources = []
    for lo, hi, loosen in ((0, 8, 0.0), (8, 10, 9.0), (10, 12, 9.0)):  # feedback only grows; 2H + 1: slack >= 1
        auditor.add_trajectory_comparisons(ps[lo:hi], pa[lo:hi], rs[lo:hi], ra[lo:hi], t[lo:hi] + loosen)
        auditor.refresh()
        sources.append(auditor.slater_source)
        full = auditor.feasible_set
        m, M = float(lp_bound(full, pr.c, "min").value), float(lp_bound(full, pr.c, "max").value)
        ce = auditor.certificate
        tol = 1e-7 * (1 + abs(m) + abs(M))
        assert float(ce.m_lower) <= m + tol and float(ce.m_upper) >= m - tol
        assert float(ce.M_lower) <= M + tol and float(ce.M_upper) >= M - tol
        m_hat, M_hat = auditor.bounds()  # in their certificate (Certificate.clamp), as the report's are
        assert float(ce.m_lower) <= float(m_hat) <= float(ce.m_upper)
        assert float(ce.M_lower) <= float(M_hat) <= float(ce.M_upper)
        assert float(auditor.slater_slack) == pytest.approx(
            float(-full.values(auditor.slater_theta).max()), abs=1e-12) and float(auditor.slater_slack) > 0
        assert float(auditor(torch.tensor(0.0))) == pytest.approx(max(-float(ce.m_lower), float(ce.M_upper)))
    assert sources == [slater_method, "reused", "reused"]
    # a new comparison that the kept point violates and theta_star satisfies (the set stays non-empty)
    kept = auditor.slater_theta.clone()
    auditor.add_trajectory_comparisons(*_separating(fs.space, pr.theta_star, kept))
    assert float(-auditor.feasible_set.values(kept).max()) < 0
    auditor.refresh()
    assert auditor.slater_source == slater_method  # rejected by re-verification, computed again
    assert not torch.equal(auditor.slater_theta, kept) and float(auditor.slater_slack) > 0
    assert bool(auditor.feasible_set.contains(auditor.slater_theta, 0.0))
    rep = auditor.report([0.0])
    assert rep.certificate is auditor.certificate
    assert float(rep.estimate_losses[0]) == pytest.approx(max(-float(rep.certificate.m_lower),
                                                              float(rep.certificate.M_upper)))
    # the point travels with the state_dict and is re-verified after loading
    clone = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, certify=True, slater_method=slater_method)
    clone.load_state_dict(auditor.state_dict())
    assert torch.equal(clone.slater_theta, auditor.slater_theta)
    clone.refresh()
    assert clone.slater_source == "reused"


def test_a_comparison_that_cannot_hold_is_refused_and_the_auditor_keeps_its_state():
    """A label whose threshold lies below what its comparison can take (here ``-1e25``, beyond the LP's range)
    would empty the set, and PDSM would run to its budget: it is named when added, and nothing is appended."""
    from robrel_torch import InfeasibleFeedbackError, InputDataError

    pr, fs, (ps, pa, rs, ra, t), demo = make()
    auditor = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, demonstrations=demo)
    auditor.add_trajectory_comparisons(ps[:3], pa[:3], rs[:3], ra[:3], t[:3])
    before = (auditor.tc_t.clone(), list(auditor.labels))
    m, M = auditor.refresh()
    bad_t = t[3:5].clone()
    bad_t[1] = -1e25
    with pytest.raises(InfeasibleFeedbackError, match="trajectory comparison 5 .threshold -1e\\+25") as info:
        auditor.add_trajectory_comparisons(ps[3:5], pa[3:5], rs[3:5], ra[3:5], bad_t)
    assert info.value.conflicting == ("trajectory comparison 5",)
    assert torch.equal(auditor.tc_t, before[0]) and auditor.labels == before[1]
    assert auditor.bounds() == (m, M)  # not stale: the refused rows changed nothing
    with pytest.raises(InfeasibleFeedbackError, match="trajectory comparison 1"):
        RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, trajectory_comparisons=TrajectoryComparisons(
            ps[:1], pa[:1], rs[:1], ra[:1], torch.tensor([-1e25], dtype=torch.float64)))
    with pytest.raises(InputDataError, match="space must be a RewardSpace"):
        RobustAuditor(None, pr.d_pi1, pr.d_pi2)
    with pytest.raises(InputDataError, match="config must be a PDSMConfig"):
        RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, config={"tol": 1e-3})
    with pytest.raises(InputDataError, match="preferred_states: expected a tensor of numbers, got NoneType"):
        auditor.add_trajectory_comparisons(None, None, None, None)  # was AttributeError: no attribute 'shape'
    with pytest.raises(InputDataError, match="t: expected a tensor of numbers, got str"):
        auditor.add_trajectory_comparisons(ps[3:5], pa[3:5], rs[3:5], ra[3:5], "0.1")
