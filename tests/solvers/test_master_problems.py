"""solvers/master_problems.py: the box master (with and without the Slater cap) against scipy's HiGHS; the L2-ball
master against its closed form (Clarabel, when installed) or the clear error naming the missing extra."""

import importlib.util

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from robrel_torch.errors import InputDataError
from robrel_torch.model.rewards import RewardSpace
from robrel_torch.solvers.master_problems import solve_master

HAS_CLARABEL = importlib.util.find_spec("clarabel") is not None


def _space(k, seed=0):
    g = torch.Generator().manual_seed(seed)
    return RewardSpace.linear(torch.rand(2, 2, 2, k, generator=g, dtype=torch.float64), lower=-1.0, upper=1.0)


def _rows(m, n, seed):
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(m, n, generator=g, dtype=torch.float64)
    b = torch.rand(m, generator=g, dtype=torch.float64)  # theta = 0 (xi = 0) is strictly feasible
    q = torch.randn(n, generator=g, dtype=torch.float64)
    return q, A, b


@pytest.mark.parametrize("seed", [0, 1])
def test_box_master_matches_highs(seed):
    space = _space(4, seed)
    q, A, b = _rows(12, 4, seed)
    out = solve_master(space, q, A, b, None, 1e-10)
    ref = linprog(q.numpy(), A_ub=A.numpy(), b_ub=b.numpy(), bounds=[(-1, 1)] * 4, method="highs")
    assert out.status == "optimal" and out.x.shape == (4,) and out.z.shape == (12,)
    # interior point to tol 1e-10 against HiGHS' 1e-7 feasibility: 1e-7 on the optimum
    assert abs(float(q @ out.x) - ref.fun) <= 1e-7
    assert bool((out.z >= 0).all()) and np.allclose(out.z.numpy(), -ref.ineqlin.marginals, atol=1e-6)


def test_box_master_with_cap_matches_highs():
    # the Slater problem: x = (theta, xi), min xi s.t. A theta - xi <= b, xi <= cap (xi free below)
    space = _space(3, 2)
    _, A, b = _rows(10, 3, 2)
    b = b - 0.8  # theta = 0 no longer feasible: xi must move
    A1 = torch.cat([A, -torch.ones(10, 1, dtype=torch.float64)], 1)
    q = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    for cap in (5.0, -0.05):
        out = solve_master(space, q, A1, b, cap, 1e-10)
        ref = linprog(q.numpy(), A_ub=A1.numpy(), b_ub=b.numpy(), bounds=[(-1, 1)] * 3 + [(None, cap)],
                      method="highs")
        if ref.status == 0:
            assert out.status == "optimal" and abs(float(out.x[3]) - ref.fun) <= 1e-7
            assert float(out.x[3]) <= cap + 1e-9
        else:  # the cap below the optimum empties the problem
            assert ref.status == 2 and out.status == "infeasible"


@pytest.mark.skipif(not HAS_CLARABEL, reason="clarabel not installed")
def test_ball_master_closed_form():
    # no active rows: min <q, theta> over ||theta|| <= R is -R ||q|| at -R q / ||q||
    space = RewardSpace.l2_ball(torch.rand(2, 2, 2, 3, dtype=torch.float64), radius=2.0)
    q = torch.tensor([1.0, -2.0, 2.0], dtype=torch.float64)
    A = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    out = solve_master(space, q, A, torch.tensor([10.0], dtype=torch.float64), None, 1e-10)
    assert out.status == "optimal"
    assert torch.allclose(out.x, -2.0 * q / q.norm(), atol=1e-6) and abs(float(out.z[0])) <= 1e-6


@pytest.mark.skipif(HAS_CLARABEL, reason="clarabel installed: the error path is not reachable")
def test_ball_master_without_clarabel_names_the_extra():
    space = RewardSpace.l2_ball(torch.rand(2, 2, 2, 3, dtype=torch.float64), radius=1.0)
    q, A, b = _rows(2, 3, 0)
    with pytest.raises(InputDataError, match="Clarabel: pip install clarabel"):
        solve_master(space, q, A, b, None, 1e-9)
