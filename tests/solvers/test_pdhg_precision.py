"""PDHG's precision choice (float32 iterations on large problems) and its float64 check."""

import dataclasses

import pytest
import torch

from robrel_torch.solvers import pdhg as pdhg_module
from robrel_torch.solvers import pdhg_precision
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.solvers.pdhg import PDHGConfig, pdhg_bounds
from robrel_torch.solvers.pdhg_precision import iteration_dtype, meets_tolerances
from robrel_torch.solvers.result import Status
from robrel_torch.testing import family_problem

H = 5


@pytest.fixture(scope="module")
def problem():
    return family_problem("optimal", S=20, A=3, H=H, seed=1)  # 2 demonstrations x 5 x 20 x 3 = 600 Bellman rows


def test_iteration_dtype_follows_the_bellman_rows(problem, monkeypatch):
    fs = problem.feasible_set
    assert iteration_dtype(fs, None) == torch.float64  # 600 rows: below FLOAT32_FROM
    monkeypatch.setattr(pdhg_precision, "FLOAT32_FROM", 600)
    assert iteration_dtype(fs, None) == torch.float32
    assert iteration_dtype(fs, torch.float64) == torch.float64  # an explicit dtype wins
    assert iteration_dtype(fs.to(dtype=torch.float32), None) == torch.float32  # a float32 set stays float32


def test_large_problem_iterates_in_float32_and_reports_float64(problem, monkeypatch):
    """Above the threshold the default equals an explicit float32 run, reported in float64 and within the
    stopping rule's tolerances of the exact LP (0.01 H on the values; the certificate valid to 1e-9)."""
    fs, c = problem.feasible_set, problem.c
    monkeypatch.setattr(pdhg_precision, "FLOAT32_FROM", 1)
    lo, hi = pdhg_bounds(fs, c)
    lo32, hi32 = pdhg_bounds(fs, c, PDHGConfig(dtype=torch.float32))
    assert torch.equal(lo.theta, lo32.theta) and torch.equal(hi.theta, hi32.theta)
    assert lo.iterations == lo32.iterations
    m, M = float(lp_bound(fs, c, "min").value), float(lp_bound(fs, c, "max").value)
    assert lo.value.dtype == torch.float64 and lo.status == Status.CONVERGED
    assert abs(float(lo.value) - m) <= 0.01 * H and abs(float(hi.value) - M) <= 0.01 * H
    assert float(lo.dual_bound) <= m + 1e-9 and float(hi.dual_bound) >= M - 1e-9
    assert meets_tolerances((lo, hi), H, PDHGConfig().tol, PDHGConfig().feasibility_tol)


def test_a_float32_answer_that_misses_in_float64_is_solved_again(problem, monkeypatch):
    """When the float64 check fails, the answer is the float64 run's, with both runs' iterations counted."""
    fs, c = problem.feasible_set, problem.c
    monkeypatch.setattr(pdhg_precision, "FLOAT32_FROM", 1)
    lo32, _ = pdhg_bounds(fs, c, PDHGConfig(dtype=torch.float32))
    lo64, _ = pdhg_bounds(fs, c, PDHGConfig(dtype=torch.float64))
    monkeypatch.setattr(pdhg_module, "meets_tolerances", lambda *args: False)
    again, _ = pdhg_bounds(fs, c, PDHGConfig(dtype=torch.float32))
    assert torch.equal(again.theta, lo32.theta) and again.iterations == lo32.iterations  # asked for: kept
    lo, _ = pdhg_bounds(fs, c)
    assert torch.equal(lo.theta, lo64.theta)
    assert lo.iterations == lo32.iterations + lo64.iterations
    assert torch.equal(lo.member_iterations, lo32.member_iterations + lo64.member_iterations)


def test_meets_tolerances_reads_gap_violation_and_status(problem):
    fs, c = problem.feasible_set, problem.c
    lo, hi = pdhg_bounds(fs, c)
    cfg = PDHGConfig()
    gap = float((lo.value - lo.dual_bound).abs())
    assert meets_tolerances((lo, hi), H, cfg.tol, cfg.feasibility_tol)
    assert not meets_tolerances((lo,), H, 0.5 * gap / H, cfg.feasibility_tol)
    worse = dataclasses.replace(lo, max_violation=torch.tensor(2 * cfg.feasibility_tol * H, dtype=torch.float64))
    assert not meets_tolerances((worse,), H, cfg.tol, cfg.feasibility_tol)
    stopped = dataclasses.replace(worse, status=Status.MAX_ITERATIONS)  # a limit: solving again would not help
    assert meets_tolerances((stopped,), H, cfg.tol, cfg.feasibility_tol)


def test_the_second_run_gets_what_the_first_left_of_the_budgets(problem, monkeypatch):
    """Iterations and time limit are budgets of the whole call: the float64 run gets what float32 left."""
    fs, c = problem.feasible_set, problem.c
    monkeypatch.setattr(pdhg_precision, "FLOAT32_FROM", 1)
    monkeypatch.setattr(pdhg_module, "meets_tolerances", lambda *args: False)
    lo32, _ = pdhg_bounds(fs, c, PDHGConfig(dtype=torch.float32))  # an explicit dtype is never solved again
    budget = lo32.iterations + 64  # one check's worth left for float64
    lo, _ = pdhg_bounds(fs, c, PDHGConfig(iterations=budget, warn=False))
    assert lo.iterations == budget and lo.status == Status.MAX_ITERATIONS
    cfg = pdhg_module._remaining(PDHGConfig(time_limit=10.0, iterations=1000), lo32, torch.float64)
    assert cfg.dtype == torch.float64 and cfg.iterations == max(1000 - lo32.iterations, 1)
    assert cfg.time_limit == pytest.approx(10.0 - lo32.seconds)
