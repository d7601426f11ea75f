"""The Slater point of an audit (auditing/slater_point.py): exact LP or first-order, one per distinct element of a
batch, re-verified and reused, recomputed where new feedback makes it infeasible."""

import pytest
import torch

from robrel_torch import FeasibleSet, InputDataError, TrajectoryComparisons, audit
from robrel_torch.solvers.lp import slater_slack
from robrel_torch.auditing import slater_point as sp_module
from robrel_torch.auditing.slater_point import SLATER_LP_VARIABLES, slater_point, verify_slater_point
from robrel_torch.solvers.lp import lp_size
from robrel_torch.solvers.slack_problem import exact_slack
from robrel_torch.testing import random_problem


def _problem(seed=0, **kw):
    args = dict(demonstrations=1, trajectory_comparisons=5, policy_comparisons=1)
    args.update(kw)
    return random_problem(5, 2, 3, seed=seed, **args)


def _comparison(fs, theta, margin):
    """A trajectory comparison that holds at ``theta`` with slack ``margin`` (violated by ``-margin`` if negative)."""
    H = fs.space.shape[0]
    s = torch.tensor([[0] * H, [1] * H])
    a = torch.zeros_like(s)
    r = fs.space.reward(theta)
    G = [float(r[torch.arange(H), row, torch.zeros(H, dtype=torch.long)].sum()) for row in s]
    pref, rej = (0, 1) if G[0] >= G[1] else (1, 0)
    t = (G[rej] - G[pref]) + margin  # G(rej) - G(pref) <= t
    return TrajectoryComparisons(s[pref:pref + 1], a[:1], s[rej:rej + 1], a[:1], torch.tensor([t]))


def test_auto_is_the_exact_lp_on_small_sets_and_first_order_above():
    pr = _problem()
    fs = pr.feasible_set
    assert lp_size(fs) <= SLATER_LP_VARIABLES
    exact = slater_point(fs)
    assert exact.method == "lp" and bool(exact.exact)
    assert float(exact.xi) == pytest.approx(slater_slack(fs).xi, abs=1e-12)
    assert float(exact.slack) == pytest.approx(float(exact.xi), abs=1e-6)  # verified at HiGHS' point
    big = random_problem(30, 4, 6, seed=1, demonstrations=2, trajectory_comparisons=20, policy_comparisons=4)
    assert lp_size(big.feasible_set) > SLATER_LP_VARIABLES
    fo = slater_point(big.feasible_set)
    assert fo.method == "pdsm" and not bool(fo.exact)
    assert float(fo.slack) > 0 and float(fo.xi) == float(fo.slack) <= float(fo.upper)
    assert float(fo.slack) == float(exact_slack(big.feasible_set, fo.theta))


def test_one_point_per_distinct_element_of_a_batch(spy):
    """Identical elements (the same feedback audited twice) are solved once, in one batched solve."""
    a, b = _problem(0).feasible_set, _problem(0, trajectory_comparisons=3).feasible_set  # same demonstrations
    batch = FeasibleSet.stack([a, b, a, a])
    seen = spy(sp_module, "slater_solve", lambda fs, *args, **kw: fs.batch_shape)
    point = slater_point(batch, "pdsm")
    assert seen == [(2,)]  # one solve, of the two distinct elements
    assert torch.equal(point.theta[0], point.theta[2]) and torch.equal(point.theta[0], point.theta[3])
    for e, one in enumerate([a, b, a, a]):
        assert float(point.slack[e]) == float(exact_slack(one, point.theta[e])) > 0


def test_reuse_re_verifies_and_recomputes_only_where_the_new_feedback_cuts(spy):
    a = _problem(2).feasible_set
    first = slater_point(a, "pdsm")
    calls = spy(sp_module, "slater_solve", lambda fs, *x, **k: fs.batch_shape)
    # the same set: re-verified, nothing solved
    again = slater_point(a, "pdsm", previous=first)
    assert again.method == "reused" and calls == [] and torch.equal(again.theta, first.theta)
    # a comparison the point violates (the set stays non-empty): rejected, a new point for the new set
    cut = a.with_feedback(trajectory_comparisons=_comparison(a, first.theta, -0.05))
    assert slater_slack(cut).xi > 0 and float(exact_slack(cut, first.theta)) < 0
    new = slater_point(cut, "pdsm", previous=first)
    assert new.method == "pdsm" and calls == [()] and float(new.slack) > 0
    assert float(new.slack) == float(exact_slack(cut, new.theta))
    # in a batch, only the element that lost its point is solved again
    previous = slater_point(FeasibleSet.stack([a, a]), "pdsm")
    loose = _comparison(a, previous.theta[0], 1.0)  # holds with slack 1 there: the point keeps its slack
    both = FeasibleSet.stack([a.with_feedback(trajectory_comparisons=loose), cut])
    kept = verify_slater_point(both, previous)
    assert float(kept.slack[0]) == pytest.approx(float(previous.slack[0])) and float(kept.slack[1]) < 0
    calls.clear()
    mixed = slater_point(both, "pdsm", previous=previous)
    assert calls == [(1,)] and mixed.method == "mixed"
    assert torch.equal(mixed.theta[0], previous.theta[0]) and float(mixed.slack[1]) > 0
    assert float(mixed.slack[1]) == float(exact_slack(cut, mixed.theta[1]))


@pytest.mark.parametrize("kept_fraction, reused", [(0.7, True), (0.3, False), (0.02, False)])
def test_a_point_is_reused_only_with_half_of_its_slack_left(spy, kept_fraction, reused):
    """New feedback that leaves the previous point strictly feasible with ``kept_fraction`` of its slack: kept
    (``"reused"``, nothing solved) at 0.7, solved again at 0.3 or 0.02 (``REUSE_FRACTION = 0.5``: a point with
    little slack left makes the certificates' line searches and the guarantees weak)."""
    a = _problem(2).feasible_set
    first = slater_point(a, "pdsm")
    calls = spy(sp_module, "slater_solve", lambda fs, *x, **k: fs.batch_shape)
    cut = a.with_feedback(trajectory_comparisons=_comparison(a, first.theta, kept_fraction * float(first.slack)))
    assert float(exact_slack(cut, first.theta)) == pytest.approx(kept_fraction * float(first.slack), rel=1e-5)
    again = slater_point(cut, "pdsm", previous=first)
    assert (again.method == "reused") is reused and (calls == []) is reused
    assert float(again.slack) == float(exact_slack(cut, again.theta)) > 0


def test_audits_reuse_a_point_and_bad_points_are_rejected():
    pr = _problem(3)
    fs = pr.feasible_set
    rep = audit(fs, pr.d_pi1, pr.d_pi2, certify=True, method="pdsm")
    again = audit(fs, pr.d_pi2, pr.d_pi1, certify=True, method="pdsm", slater=rep.slater)  # another application
    assert again.slater.method == "reused" and torch.equal(again.slater.theta, rep.slater.theta)
    with pytest.raises(InputDataError, match="slater point: expected theta"):
        verify_slater_point(FeasibleSet.stack([fs, fs]), rep.slater)
    with pytest.raises(InputDataError, match="method must be one of"):
        slater_point(fs, "simplex")


def test_the_feasibility_step_above_the_lp_size_decides_by_the_first_order_point():
    """Above SLATER_LP_VARIABLES: a strictly feasible element is decided by its verified point (no LP), an empty one
    by the dual bound, and a feasible one without a strictly feasible reward falls back to the exact LP."""
    import warnings

    from robrel_torch import InfeasibleFeedbackError, SlaterWarning
    from robrel_torch.auditing import feasibility as feas_module
    from robrel_torch.auditing.feasibility import check_feasibility

    pr = random_problem(30, 3, 5, seed=4, demonstrations=1, trajectory_comparisons=6, policy_comparisons=1)
    fs = pr.feasible_set
    assert lp_size(fs) > SLATER_LP_VARIABLES
    H = fs.space.shape[0]
    s = torch.tensor([[0] * H, [1] * H])
    a = torch.zeros_like(s)
    tight = fs.with_feedback(trajectory_comparisons=TrajectoryComparisons(s, a, s.flip(0), a, torch.zeros(2)))
    empty = fs.with_feedback(trajectory_comparisons=TrajectoryComparisons(s, a, s.flip(0), a, -torch.ones(2)))
    lp_calls = []
    real = feas_module.exact_point
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(feas_module, "exact_point", lambda f: lp_calls.append(f.batch_shape) or real(f))
        feas = check_feasibility(fs, "check")
        assert lp_calls == [] and feas.slater.method == "pdsm" and float(feas.slack) > 0
        assert float(feas.slack) == float(exact_slack(fs, feas.slater_point))
        with pytest.raises(InfeasibleFeedbackError, match=r"\(audit empty\)") as err:
            check_feasibility(FeasibleSet.stack([fs, empty]), "check", names=["ok", "empty"])
        assert err.value.elements == (1,)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            feas = check_feasibility(tight, "check")
        assert any(issubclass(w.category, SlaterWarning) for w in caught)
        limit = 1e-6 * H  # SLATER_TOLERANCE * H: decided by the dual bound, or else by the LP
        assert (float(feas.slater.upper) < limit and not lp_calls) or lp_calls
        assert -1e-9 <= float(feas.slack) < limit
        # a first-order solve that decides nothing (budget spent): the exact LP decides
        from robrel_torch.solvers.slater import SlaterSolve

        inconclusive = SlaterSolve(tight.space.center(), torch.tensor(-1.0, dtype=torch.float64),
                                   torch.tensor(1.0, dtype=torch.float64), "pdsm", "max_iterations", 1, 0.0)
        mp.setattr(sp_module, "slater_solve", lambda *a, **k: inconclusive)
        lp_calls.clear()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            feas = check_feasibility(tight, "check")
        assert lp_calls == [()] and feas.slater.method == "lp" and bool(feas.slater.exact)
        assert float(feas.slack) == pytest.approx(slater_slack(tight).xi, abs=1e-12)
        assert any(issubclass(w.category, SlaterWarning) for w in caught)
