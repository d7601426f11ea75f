"""The exact LP against brute force: a fine grid over a small feature box."""

import pytest
import torch

from robrel_torch import FeasibleSet, InfeasibleFeedbackError, lp_bound, slater_slack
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


@pytest.mark.parametrize("features,successors", [(None, None), (3, None), (None, 2)])
def test_lp_nonzeros_counts_the_built_matrix(features, successors):
    from robrel_torch.solvers.lp import _build, lp_nonzeros

    pr = random_problem(6, 3, 4, seed=2, features=features, successors=successors, demonstrations=2,
                        trajectory_comparisons=5, policy_comparisons=2)
    built = _build(pr.feasible_set).A.nnz
    est = lp_nonzeros(pr.feasible_set)
    # exact up to entries that cancel or merge in the built matrix (a trajectory visiting a pair twice)
    assert built <= est <= built * 1.2 + 10
