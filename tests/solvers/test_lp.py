"""The exact LP against brute force: a fine grid over a small feature box."""

import types

import pytest
import torch

from robrel_torch import FeasibleSet, InfeasibleFeedbackError, InputDataError
from robrel_torch.errors import RobrelError
from robrel_torch.solvers.lp import LPConfig, lp_bound, lp_bounds, slater_slack
from robrel_torch.solvers.pdsm import pdsm_bounds
from robrel_torch.model.feedback import TrajectoryComparisons
from robrel_torch.testing import random_problem


def grid_bounds(fs, c, step):
    k = fs.space.dim
    axes = [torch.arange(0, 1 + 1e-9, step, dtype=torch.float64)] * k
    pts = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, k)
    feasible = fs.values(pts).max(-1).values <= 1e-12
    obj = (fs.space.pullback(c) * pts).sum(-1)[feasible]
    return float(obj.min()), float(obj.max()), int(feasible.sum())


@pytest.mark.parametrize("seed,k", [(0, 2), (1, 2), (2, 3), (3, 3)])
def test_lp_matches_grid(seed, k):
    pr = random_problem(4, 2, 3, seed=seed, features=k, demonstrations=1, trajectory_comparisons=3,
                        policy_comparisons=1, slack=0.3)
    fs, c = pr.feasible_set, pr.c
    step = 0.01 if k == 2 else 0.025
    gmin, gmax, count = grid_bounds(fs, c, step)
    assert count > 0
    lo, hi = lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
    # grid points are feasible, so they can never beat the exact optimum ...
    assert float(lo.value) <= gmin + 1e-9 and gmax <= float(hi.value) + 1e-9
    # ... and the grid gets within its resolution: |<c_theta, delta>| <= ||c_theta||_1 * step
    res = float(fs.space.pullback(c).abs().sum()) * step
    assert gmin - float(lo.value) <= res and float(hi.value) - gmax <= res
    assert float(lo.max_violation) < 1e-7 and float(hi.max_violation) < 1e-7


def test_lp_infeasible_raises():
    pr = random_problem(4, 2, 3, seed=0, demonstrations=0, trajectory_comparisons=1, policy_comparisons=0)
    fs = pr.feasible_set
    # the same pair in both directions with negative thresholds: G(b)-G(a) <= -1 and G(a)-G(b) <= -1
    tc = TrajectoryComparisons(torch.tensor([[0, 0, 0], [1, 1, 1]]), torch.zeros(2, 3, dtype=torch.long),
                               torch.tensor([[1, 1, 1], [0, 0, 0]]), torch.zeros(2, 3, dtype=torch.long),
                               torch.tensor([-1.0, -1.0]))
    bad = FeasibleSet(fs.space, trajectory_comparisons=tc)
    with pytest.raises(InfeasibleFeedbackError, match="feasible set is empty"):
        lp_bound(bad, pr.c, "min")
    assert slater_slack(bad).xi < 0
    slack = slater_slack(fs)
    assert slack.xi > 0 and bool(fs.contains(slack.theta))


def test_lp_algorithms_agree():
    """Interior point (the default above 2,000 variables), dual simplex and HiGHS' choice reach the same optimum."""
    from robrel_torch import InputDataError
    from robrel_torch.solvers.lp import LPConfig, lp_size

    pr = random_problem(45, 3, 10, seed=1, demonstrations=2, trajectory_comparisons=10, policy_comparisons=3)
    fs, c = pr.feasible_set, pr.c
    assert lp_size(fs) > 2000  # "auto" runs interior point
    for sense in ("min", "max"):
        ref = float(lp_bound(fs, c, sense, LPConfig(solver="highs-ds")).value)
        for solver in ("auto", "highs", "highs-ipm"):
            res = lp_bound(fs, c, sense, LPConfig(solver=solver))
            # HiGHS' primal/dual feasibility tolerances are 1e-7; crossover ends at a vertex
            assert abs(float(res.value) - ref) <= 1e-6 * (1 + abs(ref))
            assert float(res.max_violation) <= 1e-6
    with pytest.raises(InputDataError, match="solver must be one of"):
        LPConfig(solver="simplex")


@pytest.mark.parametrize("features,successors,linear", [(None, None, 0), (3, None, 0), (None, 2, 0), (3, None, 4),
                                                        (None, None, 3)])
def test_lp_nonzeros_counts_the_built_matrix(features, successors, linear):
    from robrel_torch.solvers.lp import _build, lp_nonzeros

    pr = random_problem(6, 3, 4, seed=2, features=features, successors=successors, demonstrations=2,
                        trajectory_comparisons=5, policy_comparisons=2, linear_feedback=linear)
    built = _build(pr.feasible_set).A.nnz
    est = lp_nonzeros(pr.feasible_set)
    # exact up to entries that cancel or merge in the built matrix (a trajectory visiting a pair twice)
    assert built <= est <= built * 1.2 + 10


# ---------------------------------------------------------------------------------------- linear feedback
def vertex_bounds(fs, c):
    """Exact min / max of a linear objective over a polytope in k = 2 or 3 dimensions by enumerating its vertices:
    every k of the rows ``[comparison_rows; I; -I]`` (the box) that meet in one point satisfying all rows."""
    import itertools

    rows, rhs = fs.comparison_rows()
    k = fs.space.dim
    eye = torch.eye(k, dtype=torch.float64)
    A = torch.cat([rows, eye, -eye])
    b = torch.cat([rhs, fs.space.upper, -fs.space.lower])
    obj = fs.space.pullback(c)
    values = []
    for idx in itertools.combinations(range(A.shape[0]), k):
        sub = A[list(idx)]
        if abs(float(torch.linalg.det(sub))) < 1e-10:
            continue
        v = torch.linalg.solve(sub, b[list(idx)])
        if bool((A @ v <= b + 1e-9).all()):
            values.append(float(obj @ v))
    return min(values), max(values), len(values)


@pytest.mark.parametrize("seed,k", [(0, 2), (1, 3), (2, 3)])
def test_lp_with_linear_feedback_matches_vertex_enumeration(seed, k):
    """No demonstration, so the feasible set is a polytope: its exact bounds are attained at a vertex (1e-9)."""
    pr = random_problem(4, 2, 3, seed=seed, features=k, demonstrations=0, trajectory_comparisons=2,
                        policy_comparisons=1, linear_feedback=4, slack=0.3)
    fs, c = pr.feasible_set, pr.c
    vmin, vmax, count = vertex_bounds(fs, c)
    assert count >= k + 1
    lo, hi = lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
    assert abs(float(lo.value) - vmin) <= 1e-9 and abs(float(hi.value) - vmax) <= 1e-9
    # the linear rows are not redundant: without them the bounds widen
    loose = FeasibleSet(fs.space, trajectory_comparisons=[], policy_comparisons=[])
    assert float(lp_bound(loose, c, "min").value) < vmin - 1e-6 or float(lp_bound(loose, c, "max").value) > vmax + 1e-6


@pytest.mark.parametrize("seed,k", [(0, 2), (3, 3)])
def test_lp_with_linear_feedback_and_a_demonstration_matches_grid(seed, k):
    pr = random_problem(4, 2, 3, seed=seed, features=k, demonstrations=1, trajectory_comparisons=3,
                        policy_comparisons=1, linear_feedback=3, slack=0.3)
    fs, c = pr.feasible_set, pr.c
    assert fs.n_linear_feedback == 3
    step = 0.01 if k == 2 else 0.025
    gmin, gmax, count = grid_bounds(fs, c, step)
    assert count > 0
    lo, hi = lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
    assert float(lo.value) <= gmin + 1e-9 and gmax <= float(hi.value) + 1e-9
    res = float(fs.space.pullback(c).abs().sum()) * step
    assert gmin - float(lo.value) <= res and float(hi.value) - gmax <= res
    assert float(lo.max_violation) < 1e-7 and float(hi.max_violation) < 1e-7
    assert lo.multipliers.shape == (fs.n_constraints,)


@pytest.mark.parametrize("batched", [False, True])
def test_lp_bounds_build_each_lp_once_for_both_senses(batched, spy, tmp_path):
    """Both senses of a set share one built LP: one ``_build`` per set (not per sense), and the bounds equal,
    bit for bit, those of one-sense solves (each building its own)."""
    import robrel_torch.solvers.lp as lp
    from robrel_torch.io import read_bundle
    from robrel_torch.io.generated_bundle import write_many_audits

    bundle = read_bundle(write_many_audits(tmp_path / "bundle", 2, seed=0))  # shared demonstrations
    sets, c = list(bundle.audits.values()), bundle.c
    fs = FeasibleSet.stack(sets) if batched else sets[0]
    calls = spy(lp, "_build", lambda f: f.batch_shape)
    lo, hi = lp.lp_bounds(fs, c)
    assert calls == [()] * (2 if batched else 1)
    for b, one in enumerate(sets if batched else sets[:1]):
        ref_lo, ref_hi = lp_bound(one, c, "min"), lp_bound(one, c, "max")
        got_lo, got_hi = (lo.value[b], hi.value[b]) if batched else (lo.value, hi.value)
        assert torch.equal(got_lo, ref_lo.value) and torch.equal(got_hi, ref_hi.value)
        assert float(ref_lo.value) < float(ref_hi.value)
    assert float(lo.seconds) > 0 and float(hi.seconds) > 0


# Three exactly optimal demonstrations (t = 0) and comparisons at the true reward's values: the set has an empty
# interior (found by a sweep of PDSM's dual bound against the LP: the bound was 0.002 above HiGHS' default "m").
EMPTY_INTERIOR = dict(S=5, A=3, H=3, seed=23305, features=None, demonstrations=3, trajectory_comparisons=6,
                      policy_comparisons=2, slack=0.0)


def test_a_set_with_an_empty_interior_gets_its_exact_minimum_not_a_tolerance_artefact():
    """References: the exact violation of the returned reward (backward induction) and PDSM's weak-duality bound,
    an independent lower bound on ``m``. At HiGHS' default tolerance (1e-7) the reward lies outside the set and its
    value below that bound; at :data:`~robrel_torch.solvers.lp.LP_FEASIBILITY_TOLERANCE` it lies in the set (to
    rounding) and above the bound."""
    pr = random_problem(**EMPTY_INTERIOR)
    fs = pr.feasible_set
    with pytest.raises(InfeasibleFeedbackError):  # the case: every threshold 1e-7 tighter empties the set
        lp_bound(fs.with_thresholds(torch.full((fs.n_constraints,), -1e-7, dtype=torch.float64)), pr.c, "min")
    certified, _ = pdsm_bounds(fs, pr.c)
    lo = lp_bound(fs, pr.c, "min")
    assert float(lo.max_violation) <= 1e-12
    assert float(certified.dual_bound) <= float(lo.value) + 1e-9
    loose = lp_bound(fs, pr.c, "min", LPConfig(feasibility_tolerance=1e-7))
    assert float(loose.max_violation) > 1e-10 and float(loose.value) < float(certified.dual_bound) - 1e-3


@pytest.mark.parametrize("bad", [0, 0.0, -1e-9, 1.0, float("nan"), True, "1e-9"])
def test_the_feasibility_tolerance_is_checked(bad):
    with pytest.raises(InputDataError, match="feasibility_tolerance"):
        LPConfig(feasibility_tolerance=bad)


def test_numerical_difficulties_fall_back_to_the_other_algorithm(monkeypatch):
    """HiGHS status 4 ("numerical difficulties") had ended the audit in "LP solver stopped without an optimal
    solution"; the LP now tries the other algorithm, then both at ten times the tolerances, and keeps the first
    answer that is not status 4."""
    import scipy.optimize

    real = scipy.optimize.linprog
    calls = []

    def flaky(*args, method, options, **kw):
        calls.append((method, options["primal_feasibility_tolerance"]))
        if len(calls) % 3 != 0:  # the first two tries of each solve fail
            return types.SimpleNamespace(status=4, message="(HiGHS Status 0: Not Set)")
        return real(*args, method=method, options=options, **kw)

    pr = random_problem(4, 2, 3, seed=0, features=3)
    exact = lp_bounds(pr.feasible_set, pr.c)
    monkeypatch.setattr(scipy.optimize, "linprog", flaky)
    lo, hi = lp_bounds(pr.feasible_set, pr.c)
    assert calls[:3] == [("highs", 1e-10), ("highs-ipm", 1e-10), ("highs", 1e-9)]
    assert float(lo.value) == pytest.approx(float(exact[0].value), abs=1e-9)
    assert float(hi.value) == pytest.approx(float(exact[1].value), abs=1e-9)
    calls.clear()
    monkeypatch.setattr(scipy.optimize, "linprog", lambda *a, method, options, **kw: (
        calls.append(method), types.SimpleNamespace(status=4, message="(HiGHS Status 0: Not Set)"))[1])
    with pytest.raises(RobrelError, match="HiGHS status 4"):
        lp_bounds(pr.feasible_set, pr.c)
    assert calls == ["highs", "highs-ipm", "highs", "highs-ipm"]  # four tries, then the error


def test_the_coordinate_bound_that_stopped_highs_simplex():
    """The LP of stop 38's `bench_deployment_accuracy.py` run: under one torch thread one of the 32 coordinate bounds
    of this deployment stopped HiGHS' simplex with status 4; with the fallback every bound is optimal."""
    from robrel_torch.auditing.reward_deployment import deploy_reward

    before = torch.get_num_threads()
    torch.set_num_threads(1)  # the data are built as in the benchmark (the summation order moves the last bits)
    try:
        pr = random_problem(12, 3, 8, seed=2, demonstrations=1, trajectory_comparisons=60, policy_comparisons=2,
                            features=16, slack=0.02)
        dep = deploy_reward(pr.feasible_set, method="lp")
    finally:
        torch.set_num_threads(before)
    assert dep.lower_result.status == "optimal" and float(dep.max_violation) <= 1e-12
    assert bool((dep.lower <= dep.upper + 1e-12).all())
