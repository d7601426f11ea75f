"""solvers/dense_lp.py: the dense interior-point LP against scipy's HiGHS on random LPs (bounded, one-sided and free
variables), its infeasibility verdict, and its input checks."""

import math

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from robrel_torch.errors import InputDataError
from robrel_torch.solvers.dense_lp import dense_lp


def _random_lp(seed, m, k, bounds="box"):
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(m, k, generator=g, dtype=torch.float64)
    x0 = torch.rand(k, generator=g, dtype=torch.float64) - 0.5  # a strictly feasible point
    b = A @ x0 + torch.rand(m, generator=g, dtype=torch.float64)
    c = torch.randn(k, generator=g, dtype=torch.float64)
    lo, hi = -torch.ones(k, dtype=torch.float64), torch.ones(k, dtype=torch.float64)
    if bounds == "mixed":  # one free, one lower-only and one upper-only variable, kept bounded by box rows
        lo[0], hi[0] = -math.inf, math.inf
        hi[1] = math.inf
        lo[2] = -math.inf
        eye = torch.eye(k, dtype=torch.float64)
        A = torch.cat([A, eye, -eye])
        b = torch.cat([b, torch.full((2 * k,), 3.0, dtype=torch.float64)])
    return c, A, b, lo, hi


def _highs(c, A, b, lo, hi):
    bnds = [(None if math.isinf(a) else a, None if math.isinf(z) else z) for a, z in zip(lo.tolist(), hi.tolist())]
    return linprog(c.numpy(), A_ub=A.numpy(), b_ub=b.numpy(), bounds=bnds, method="highs")


@pytest.mark.parametrize("seed,m,k,bounds", [(0, 30, 5, "box"), (1, 80, 8, "box"), (2, 20, 6, "mixed"),
                                             (3, 0, 4, "box")])
def test_dense_lp_matches_highs(seed, m, k, bounds):
    c, A, b, lo, hi = _random_lp(seed, m, k, bounds)
    out = dense_lp(c, A, b, lo, hi)
    ref = _highs(c, A, b, lo, hi)
    assert ref.status == 0 and out.status == "optimal"
    # tol=1e-10 relative gap and residuals: the optimum agrees with HiGHS' to 1e-7 (HiGHS' own 1e-7 feasibility)
    assert abs(out.value - ref.fun) <= 1e-7 * (1 + abs(ref.fun))
    assert abs(out.dual_value - out.value) <= 1e-8 * (1 + abs(out.value))
    x = out.x
    assert (float((A @ x - b).max()) if m else -1.0) <= 1e-8
    assert bool((x >= lo - 1e-8).all()) and bool((x <= hi + 1e-8).all())
    assert out.z.shape == (A.shape[0],) and bool((out.z >= -1e-12).all())
    if m:  # the row multipliers are HiGHS' (the optimum is unique for random data): marginals are <= 0 there
        assert np.allclose(out.z.numpy(), -ref.ineqlin.marginals, atol=1e-6)


def test_dense_lp_reports_infeasible_rows():
    # x1 + x2 <= -3 with x in [-1, 1]^2 admits no point
    A = torch.tensor([[1.0, 1.0], [1.0, 0.0]], dtype=torch.float64)
    b = torch.tensor([-3.0, 5.0], dtype=torch.float64)
    c = torch.tensor([1.0, -1.0], dtype=torch.float64)
    lo, hi = -torch.ones(2, dtype=torch.float64), torch.ones(2, dtype=torch.float64)
    assert _highs(c, A, b, lo, hi).status == 2  # HiGHS: infeasible
    assert dense_lp(c, A, b, lo, hi).status == "infeasible"


def test_dense_lp_max_iterations_status():
    c, A, b, lo, hi = _random_lp(4, 40, 6)
    out = dense_lp(c, A, b, lo, hi, max_iterations=2)
    assert out.status == "max_iterations" and out.iterations == 2


def test_dense_lp_stops_on_a_stall_with_its_best_iterate():
    """A tolerance it cannot reach (1e-18, below float64's) ran all 200 iterations; on some master problems the
    normal matrix overflowed first and ``torch.linalg.lstsq`` failed with an internal assertion.  Now the run stops
    10 iterations after its best residual and returns that iterate."""
    from robrel_torch.solvers.dense_lp import MAX_ITERATIONS, STALL_ITERATIONS

    c, A, b, lo, hi = _random_lp(1, 80, 8)
    ref = _highs(c, A, b, lo, hi).fun
    out = dense_lp(c, A, b, lo, hi, tol=1e-18)
    assert out.status == "max_iterations" and out.iterations < MAX_ITERATIONS // 4
    assert STALL_ITERATIONS == 10
    assert abs(out.value - ref) <= 1e-12 and bool((A @ out.x <= b + 1e-12).all())
    assert bool(((out.x >= lo - 1e-12) & (out.x <= hi + 1e-12)).all()) and bool((out.z >= -1e-12).all())


def test_dense_lp_solves_float32_input_in_float64():
    """Float32 data (a float32 feasible set's master problem) is solved in float64 and returned in float32; in
    float32 the run could not reach ``tol = 1e-10`` and took all 200 iterations."""
    c, A, b, lo, hi = _random_lp(1, 80, 8)
    ref = _highs(c, A, b, lo, hi).fun
    out = dense_lp(c.float(), A.float(), b.float(), lo.float(), hi.float())
    assert out.status == "optimal" and out.x.dtype == torch.float32 and out.z.dtype == torch.float32
    assert abs(out.value - ref) <= 1e-6  # the data's float32 rounding


def test_dense_lp_rejects_bad_shapes_and_bounds():
    c, A, b, lo, hi = _random_lp(0, 5, 3)
    with pytest.raises(InputDataError, match=r"dense_lp: shapes c \(3,\), A \(5, 3\), b \(4,\)"):
        dense_lp(c, A, b[:4], lo, hi)
    with pytest.raises(InputDataError, match="lower bound exceeds its upper bound"):
        dense_lp(c, A, b, hi, lo)
