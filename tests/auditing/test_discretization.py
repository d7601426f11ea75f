"""auditing/discretization.py: grid_points against numpy's meshgrid, grid_bounds against the exact LP (scipy HiGHS;
grid points are feasible, so m <= m_grid and M_grid <= M, and within the grid's resolution) and against a direct
numpy scan of the same grid; the documented InputDataErrors."""

import numpy as np
import pytest
import torch

from robrel_torch import FeasibleSet
from robrel_torch.auditing.discretization import grid_bounds, grid_points
from robrel_torch.errors import InputDataError
from robrel_torch.model.feedback import LinearFeedback
from robrel_torch.model.rewards import RewardSpace
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.testing import random_problem


def test_grid_points_cover_the_box_including_the_upper_corner():
    lo = torch.tensor([0.0, -1.0], dtype=torch.float64)
    hi = torch.tensor([0.25, 0.05], dtype=torch.float64)
    pts = grid_points(lo, hi, 0.1)
    # axis 0: 0, .1, .2 and the corner .25; axis 1: -1, -.9, ..., 0 and the corner .05
    a0 = np.array([0.0, 0.1, 0.2, 0.25])
    a1 = np.concatenate([-1 + 0.1 * np.arange(11), [0.05]])
    ref = np.stack(np.meshgrid(a0, a1, indexing="ij"), -1).reshape(-1, 2)
    assert pts.shape == (48, 2) and np.allclose(pts.numpy(), ref, atol=1e-12)


@pytest.mark.parametrize("seed,k", [(0, 2), (2, 3)])
def test_grid_bounds_bracket_the_lp_within_the_resolution(seed, k):
    pr = random_problem(4, 2, 3, seed=seed, features=k, demonstrations=1, trajectory_comparisons=3,
                        policy_comparisons=1, slack=0.3)
    fs, c = pr.feasible_set, pr.c
    step = 0.02 if k == 2 else 0.05
    gb = grid_bounds(fs, c, step=step, keep_points=True)
    m, M = float(lp_bound(fs, c, "min").value), float(lp_bound(fs, c, "max").value)
    assert m <= gb.m + 1e-9 and gb.M <= M + 1e-9
    assert gb.m - m <= gb.resolution and M - gb.M <= gb.resolution
    ct = fs.space.pullback(c)
    assert abs(gb.resolution - float(ct.abs().sum()) * step) <= 1e-12
    # the same scan in numpy: every point of the grid, feasible where every constraint value <= 1e-12
    pts = grid_points(fs.space.lower, fs.space.upper, step)
    ok = (fs.values(pts).detach().amax(-1) <= 1e-12).numpy()
    vals = (pts @ ct).numpy()[ok]
    assert gb.n_points == pts.shape[0] and gb.n_feasible == int(ok.sum()) == gb.feasible.shape[0]
    assert gb.m == pytest.approx(vals.min(), abs=1e-12) and gb.M == pytest.approx(vals.max(), abs=1e-12)
    assert float(gb.theta_min @ ct) == pytest.approx(gb.m, abs=1e-12)
    assert torch.allclose(gb.theta_robust, (gb.theta_min + gb.theta_max) / 2, atol=0)


def test_grid_bounds_on_a_ball_keeps_only_points_inside():
    phi = torch.eye(2, dtype=torch.float64).reshape(1, 1, 2, 2)
    fs = FeasibleSet(RewardSpace.l2_ball(phi, radius=1.0))
    c = torch.tensor([[[1.0, 0.0]]], dtype=torch.float64)
    gb = grid_bounds(fs, c, step=0.01)
    # closed form over the unit disc: min theta_1 = -1 and max = 1, attained at grid points (+-1, 0)
    assert gb.m == pytest.approx(-1.0, abs=1e-12) and gb.M == pytest.approx(1.0, abs=1e-12)
    assert gb.n_feasible < gb.n_points


def test_grid_bounds_errors():
    pr = random_problem(3, 2, 2, seed=0, features=2, demonstrations=0, trajectory_comparisons=2, policy_comparisons=0)
    fs = pr.feasible_set
    with pytest.raises(InputDataError, match="single feasible set"):
        grid_bounds(FeasibleSet.stack([fs, fs]), pr.c)
    with pytest.raises(InputDataError, match="step must be a positive finite number, got 0"):
        grid_bounds(fs, pr.c, step=0)
    big = random_problem(3, 2, 2, seed=0, features=5, demonstrations=0, trajectory_comparisons=1, policy_comparisons=0)
    with pytest.raises(InputDataError, match="k=5 parameters is too large"):
        grid_bounds(big.feasible_set, big.c)
    with pytest.raises(InputDataError, match="exceed 50000000; use a larger step"):
        grid_bounds(fs, pr.c, step=1e-4)
    # theta_1 + theta_2 <= -1 on [0, 1]^2: empty
    empty = FeasibleSet(fs.space, linear_feedback=LinearFeedback(torch.ones(1, 2, dtype=torch.float64),
                                                                  torch.tensor([-1.0], dtype=torch.float64)))
    with pytest.raises(InputDataError, match="no grid point with step 0.1 is feasible"):
        grid_bounds(empty, pr.c, step=0.1)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_size_check_counts_the_grid_exactly(dtype):
    """The point limit is checked on the exact count of :func:`grid_points` (the upper corner included when the steps
    miss it), and the refusal names that count: the check had counted every axis one point too many where the
    steps end on ``upper`` (``[0, 1]`` at step 0.5: 4 points said, 3 built)."""
    from robrel_torch.auditing.discretization import _grid_size

    boxes = [([0.0], [1.0]), ([0.0, -0.5], [1.0, 0.5]), ([0.0, 0.1, -1.0], [1.0, 0.75, 2.0]), ([0.2], [0.2])]
    for lower, upper in boxes:
        lo, hi = torch.tensor(lower, dtype=dtype), torch.tensor(upper, dtype=dtype)
        for step in (0.5, 0.3, 0.1, 0.07, 1 / 3, 2.0):
            assert _grid_size(lo, hi, step) == grid_points(lo, hi, step).shape[0], (lower, upper, step)
    assert _grid_size(torch.tensor([0.0, 0.0]), torch.tensor([1.0, 1.0]), 0.5) == 9
    pr = random_problem(3, 2, 2, seed=0, features=2, demonstrations=0, trajectory_comparisons=2, policy_comparisons=0)
    with pytest.raises(InputDataError, match=r"grid_bounds: 100020001 points exceed 50000000"):
        grid_bounds(pr.feasible_set, pr.c, step=1e-4)  # [0, 1]^2: 10,001 points an axis
