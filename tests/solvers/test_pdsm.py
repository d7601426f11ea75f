"""PDSM against the exact LP (scipy HiGHS).

Tolerance: the issue's target is |m_hat - m|, |M_hat - M| <= 0.01 H and a reported maximum
violation below 0.01 H with the default settings.  The adaptive schedule stops at a
weak-duality gap and violation of 2e-3 H, so the asserted 0.01 H leaves a 5x margin.
"""

import dataclasses
import warnings

import pytest
import torch

from robrel_torch import ConvergenceWarning, FeasibleSet, InputDataError, PDSMConfig
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.solvers.pdsm import pdsm_bounds, theorem_parameters
from robrel_torch.testing import random_problem

CASES = [
    dict(S=6, A=3, H=4, seed=0),
    dict(S=8, A=2, H=5, seed=1),
    dict(S=10, A=3, H=5, seed=2, features=3),
    dict(S=12, A=3, H=5, seed=3, features=None),
    dict(S=5, A=4, H=6, seed=4, features=5, successors=2),
]


@pytest.mark.parametrize("case", CASES)
def test_default_pdsm_matches_lp(case):
    pr = random_problem(demonstrations=2, trajectory_comparisons=20, policy_comparisons=4, **case)
    fs, c, H = pr.feasible_set, pr.c, case["H"]
    lo, hi = lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        rm, rM = pdsm_bounds(fs, c)
    assert rm.status == "converged" and rM.status == "converged"
    assert abs(float(rm.value - lo.value)) <= 0.01 * H
    assert abs(float(rM.value - hi.value)) <= 0.01 * H
    assert float(rm.max_violation) <= 0.01 * H and float(rM.max_violation) <= 0.01 * H
    # weak duality: the dual bounds are certified outer bounds
    assert float(rm.dual_bound) <= float(lo.value) + 1e-9
    assert float(rM.dual_bound) >= float(hi.value) - 1e-9
    # the reported violation is the exact one of the returned reward
    assert torch.isclose(rm.max_violation, fs.violation(rm.theta))


def test_paper_schedule_runs_the_fixed_step_and_is_less_accurate():
    pr = random_problem(6, 3, 4, seed=0, demonstrations=2, trajectory_comparisons=20, policy_comparisons=4)
    fs, c = pr.feasible_set, pr.c
    lo, hi = lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
    rm, rM = pdsm_bounds(fs, c, PDSMConfig.paper(iterations=300, step_size=0.01))
    assert rm.iterations == 300 and rm.status == "max_iterations"
    assert rm.history.iteration[-1] == 300
    # its dual bound is still certified
    assert float(rm.dual_bound) <= float(lo.value) + 1e-9
    assert float(rM.dual_bound) >= float(hi.value) - 1e-9
    err_paper = max(abs(float(rm.value - lo.value)), abs(float(rM.value - hi.value)))
    am, aM = pdsm_bounds(fs, c)
    err_default = max(abs(float(am.value - lo.value)), abs(float(aM.value - hi.value)))
    assert err_default < err_paper


def test_batched_pdsm_equals_single_solves():
    probs = [random_problem(5, 2, 3, seed=s, demonstrations=0, trajectory_comparisons=4 + s, policy_comparisons=1)
             for s in range(3)]
    # same reward space object for stacking
    space = probs[0].feasible_set.space
    sets = [FeasibleSet(space, (), _tc(p.feasible_set), ()) for p in probs]
    batch = FeasibleSet.stack(sets)
    c = torch.stack([p.c for p in probs])
    bm, bM = pdsm_bounds(batch, c)
    assert bm.value.shape == (3,)
    for b, p in enumerate(probs):
        lo, hi = lp_bound(sets[b], p.c, "min"), lp_bound(sets[b], p.c, "max")
        assert abs(float(bm.value[b] - lo.value)) <= 0.01 * 3
        assert abs(float(bM.value[b] - hi.value)) <= 0.01 * 3


def _tc(fs):
    from robrel_torch.model.feedback import TrajectoryComparisons
    H, S, A = fs.space.shape
    def unflat(idx):
        rem = idx - torch.arange(H) * S * A
        return rem // A, rem % A
    ps, pa = unflat(fs.tc_preferred)
    rs, ra = unflat(fs.tc_rejected)
    return TrajectoryComparisons(ps, pa, rs, ra, fs.tc_t)


@pytest.mark.parametrize("schedule", ["adaptive", "paper"])
def test_history_off_keeps_no_trace_and_changes_nothing_else(schedule, tmp_path):
    """``history=False``: no :class:`SolverHistory` (``None``), and the same bounds, rewards, multipliers, dual
    bounds and iterations as with the trace, on a batch of audits with shared demonstrations (the adaptive
    schedule freezes members at their own checks)."""
    from robrel_torch.io import read_bundle
    from robrel_torch.io.generated_bundle import write_many_audits

    bundle = read_bundle(write_many_audits(tmp_path / "b", 3, seed=0))
    batch, c = FeasibleSet.stack(list(bundle.audits.values())), bundle.c
    space = batch.space
    base = PDSMConfig(schedule=schedule, iterations=2000 if schedule == "adaptive" else 300, warn=False)
    on = pdsm_bounds(batch, c, base)
    off = pdsm_bounds(batch, c, dataclasses.replace(base, history=False))
    for a, b in zip(on, off):
        assert a.history is not None and a.history.theta.shape[1:] == (3, space.dim)
        assert b.history is None
        for name in ("value", "theta", "multipliers", "dual_bound", "max_violation"):
            assert torch.equal(getattr(a, name), getattr(b, name)), name
        assert a.iterations == b.iterations and a.status == b.status
        if schedule == "adaptive":
            assert torch.equal(a.member_iterations, b.member_iterations)
    with pytest.raises(InputDataError, match="history"):
        PDSMConfig(history="no")


def test_no_constraints_gives_box_extremes():
    pr = random_problem(4, 2, 3, seed=0, demonstrations=0, trajectory_comparisons=0, policy_comparisons=0)
    rm, rM = pdsm_bounds(pr.feasible_set, pr.c)
    c = pr.c
    assert abs(float(rm.value) - float(c.clamp(max=0).sum())) < 1e-6
    assert abs(float(rM.value) - float(c.clamp(min=0).sum())) < 1e-6


def test_theorem_parameters_formula():
    p = theorem_parameters(0.5, 0.2, (5, 12, 3), 6)  # (H, S, A)
    s = 4 * 5 / 0.2 + ((4 * 5 / 0.2) ** 2 + 12 * 3 * 5 / 4) ** 0.5
    assert p.radius == pytest.approx(s)
    assert p.step_size == pytest.approx(0.5 / (16 * 5 * (1 + s * 6 ** 0.5) ** 2))
    with pytest.raises(ValueError):
        theorem_parameters(11.0, 0.2, (5, 12, 3), 6)


def test_config_rejects_unknown_keys():
    with pytest.raises(ValueError, match="unknown PDSM option"):
        PDSMConfig.from_dict({"iterations": 10, "stepsize": 0.1})
    with pytest.raises(ValueError, match="schedule"):
        PDSMConfig(schedule="fast")


# ---------------------------------------------------------------------------------------- linear feedback
@pytest.mark.parametrize("k,dense_limit", [(2, None), (3, None), (3, 0)])
def test_pdsm_with_linear_feedback_matches_lp(k, dense_limit, monkeypatch):
    """PDSM takes linear feedback through ``comparison_rows`` (dense rows) or, above ``DENSE_LIMIT``, through
    ``values`` / ``jvp`` (``dense_limit=0`` forces that path); the same 0.01 H tolerance as above."""
    import robrel_torch.solvers.linear_part as linear_part

    if dense_limit is not None:
        monkeypatch.setattr(linear_part, "DENSE_LIMIT", dense_limit)
    pr = random_problem(5, 2, 3, seed=k, features=k, demonstrations=1, trajectory_comparisons=6,
                        policy_comparisons=1, linear_feedback=4, slack=0.3)
    fs, c, H = pr.feasible_set, pr.c, 3
    lo, hi = lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        rm, rM = pdsm_bounds(fs, c)
    assert abs(float(rm.value - lo.value)) <= 0.01 * H and abs(float(rM.value - hi.value)) <= 0.01 * H
    assert float(rm.max_violation) <= 0.01 * H and float(rM.max_violation) <= 0.01 * H
    assert float(rm.dual_bound) <= float(lo.value) + 1e-9 and float(rM.dual_bound) >= float(hi.value) - 1e-9
    assert rm.multipliers.shape == (fs.n_constraints,)
    # the linear rows bind: without them the LP bounds differ
    free = FeasibleSet(fs.space, [], [], [])
    assert (float(lp_bound(free, c, "min").value) < float(lo.value) - 1e-6
            or float(lp_bound(free, c, "max").value) > float(hi.value) + 1e-6)


def test_batched_pdsm_pads_linear_feedback():
    """Three subsets of one problem's comparisons and linear rows (so all share its space), as one padded batch."""
    pr = random_problem(5, 2, 3, seed=0, features=2, demonstrations=0, trajectory_comparisons=6, policy_comparisons=0,
                        linear_feedback=5, slack=0.3)
    fs = pr.feasible_set
    masks = [[i < 2 or 6 <= i < 9 for i in range(11)], [i < 4 or 6 <= i < 8 for i in range(11)],
             [i < 7 for i in range(11)]]
    sets = [fs.select(torch.tensor(m)) for m in masks]
    batch = FeasibleSet.stack(sets)
    assert batch.n_linear_feedback == 3 and [bs[3] for bs in batch.block_sizes] == [3, 2, 1]
    cs = torch.stack([pr.c, -pr.c, 0.5 * pr.c])
    bm, bM = pdsm_bounds(batch, cs)
    for b, s in enumerate(sets):
        lo, hi = lp_bound(s, cs[b], "min"), lp_bound(s, cs[b], "max")
        assert abs(float(bm.value[b] - lo.value)) <= 0.01 * 3 and abs(float(bM.value[b] - hi.value)) <= 0.01 * 3


@pytest.mark.parametrize("S", [4, 30])  # dense rows (4 states) and sparse CSR rows (30 states)
def test_pdsm_with_linear_feedback_on_tabular_rewards_matches_lp(S):
    """Tabular rewards build their rows from the supports (LinearPart._tabular_rows), linear feedback included."""
    pr = random_problem(S, 2, 3, seed=0, demonstrations=1, trajectory_comparisons=4, linear_feedback=3, slack=0.3)
    fs, c = pr.feasible_set, pr.c
    lo, hi = lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        rm, rM = pdsm_bounds(fs, c)
    assert abs(float(rm.value - lo.value)) <= 0.01 * 3 and abs(float(rM.value - hi.value)) <= 0.01 * 3


@pytest.mark.parametrize("tol", [2e-3, 0.1, 10.0])
def test_paper_schedule_warns_exactly_when_it_misses_the_tolerance(tol):
    """Like the adaptive schedule, the fixed step says when its returned rewards miss tol * H: the exact
    violation or the gap to the certified dual bound, recomputed here from the results."""
    pr = random_problem(6, 3, 4, seed=0, demonstrations=2, trajectory_comparisons=20, policy_comparisons=4)
    fs, c = pr.feasible_set, pr.c
    H = fs.space.shape[0]
    assert fs.space.tolerance_unit() == H  # rewards in [0, 1]: the unit is H
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rm, rM = pdsm_bounds(fs, c, PDSMConfig(iterations=150, schedule="paper", step_size=0.01, tol=tol))
    worst = max(float(rm.max_violation), float(rM.max_violation), float(rm.value - rm.dual_bound),
                float(rM.dual_bound - rM.value))
    said = [w for w in caught if issubclass(w.category, ConvergenceWarning)]
    assert len(said) == (1 if worst > tol * H else 0), (worst, tol * H)
    if said:
        assert "paper schedule" in str(said[0].message) and f"tol={tol} x the tolerance unit" in str(said[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pdsm_bounds(fs, c, PDSMConfig(iterations=150, schedule="paper", step_size=0.01, tol=tol, warn=False))

