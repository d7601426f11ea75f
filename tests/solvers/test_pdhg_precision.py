"""PDHG's precision choice (float32 iterations on large problems) and its float64 check."""

import dataclasses

import pytest
import torch

from robrel_torch.solvers import pdhg as pdhg_module
from robrel_torch.solvers import pdhg_precision
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.solvers.pdhg import PDHGConfig, pdhg_bounds
from robrel_torch.solvers.pdhg_precision import iteration_dtype, missing_members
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
    assert not missing_members((lo, hi), H, PDHGConfig().tol, PDHGConfig().feasibility_tol).any()


def test_a_float32_answer_that_misses_in_float64_is_solved_again(problem, monkeypatch):
    """When the float64 check fails, the answer is the float64 run's, with both runs' iterations counted."""
    fs, c = problem.feasible_set, problem.c
    monkeypatch.setattr(pdhg_precision, "FLOAT32_FROM", 1)
    lo32, _ = pdhg_bounds(fs, c, PDHGConfig(dtype=torch.float32))
    lo64, _ = pdhg_bounds(fs, c, PDHGConfig(dtype=torch.float64))
    monkeypatch.setattr(pdhg_module, "missing_members", lambda results, *args: torch.ones_like(results[0].value,
                                                                                               dtype=torch.bool))
    again, _ = pdhg_bounds(fs, c, PDHGConfig(dtype=torch.float32))
    assert torch.equal(again.theta, lo32.theta) and again.iterations == lo32.iterations  # asked for: kept
    lo, _ = pdhg_bounds(fs, c)
    assert torch.equal(lo.theta, lo64.theta)
    assert lo.iterations == lo32.iterations + lo64.iterations
    assert torch.equal(lo.member_iterations, lo32.member_iterations + lo64.member_iterations)


def test_missing_members_reads_gap_violation_and_status(problem):
    fs, c = problem.feasible_set, problem.c
    lo, hi = pdhg_bounds(fs, c)
    cfg = PDHGConfig()
    gap = float((lo.value - lo.dual_bound).abs())
    assert not missing_members((lo, hi), H, cfg.tol, cfg.feasibility_tol).any()
    assert missing_members((lo,), H, 0.5 * gap / H, cfg.feasibility_tol).all()
    worse = dataclasses.replace(lo, max_violation=torch.tensor(2 * cfg.feasibility_tol * H, dtype=torch.float64))
    assert missing_members((worse,), H, cfg.tol, cfg.feasibility_tol).all()
    stopped = dataclasses.replace(worse, status=Status.MAX_ITERATIONS)  # a limit: solving again would not help
    assert not missing_members((stopped,), H, cfg.tol, cfg.feasibility_tol).any()


def test_the_second_run_gets_what_the_first_left_of_the_budgets(problem, monkeypatch):
    """Iterations and time limit are budgets of the whole call: the float64 run gets what float32 left."""
    fs, c = problem.feasible_set, problem.c
    monkeypatch.setattr(pdhg_precision, "FLOAT32_FROM", 1)
    monkeypatch.setattr(pdhg_module, "missing_members", lambda results, *args: torch.ones_like(results[0].value,
                                                                                               dtype=torch.bool))
    lo32, _ = pdhg_bounds(fs, c, PDHGConfig(dtype=torch.float32))  # an explicit dtype is never solved again
    budget = lo32.iterations + 64  # one check's worth left for float64
    lo, _ = pdhg_bounds(fs, c, PDHGConfig(iterations=budget, warn=False))
    assert lo.iterations == budget and lo.status == Status.MAX_ITERATIONS
    cfg = pdhg_module._remaining(PDHGConfig(time_limit=10.0, iterations=1000), lo32, torch.float64)
    assert cfg.dtype == torch.float64 and cfg.iterations == max(1000 - lo32.iterations, 1)
    assert cfg.time_limit == pytest.approx(10.0 - lo32.seconds)


def test_only_the_members_that_miss_are_solved_again(monkeypatch, spy):
    """In a batch, the float64 re-solve takes only the members whose float64 figures missed: the others keep
    their float32 answer and iterations; a re-solved member gets what it gets alone in float64 (in the batch's
    padded layout: ``fs.take``), its iterations counting both runs."""
    from robrel_torch import FeasibleSet

    base = family_problem("optimal", S=20, A=3, H=H, seed=1)
    n = base.feasible_set.n_constraints
    keeps = [torch.ones(n, dtype=torch.bool), torch.arange(n) % 3 != 1, torch.arange(n) % 4 != 2]
    keeps[1][:2] = keeps[2][:2] = True  # the demonstrations are shared by the batch
    probs = [dataclasses.replace(base, feasible_set=base.feasible_set.select(k)) for k in keeps]
    fs = FeasibleSet.stack([p.feasible_set for p in probs])
    c = torch.stack([p.c for p in probs])
    monkeypatch.setattr(pdhg_precision, "FLOAT32_FROM", 1)
    first = pdhg_bounds(fs, c, PDHGConfig(dtype=torch.float32))
    one = torch.tensor([1])
    alone = pdhg_bounds(fs.take(one), c[one], PDHGConfig(dtype=torch.float64))  # member 1 alone, padding kept
    calls = spy(pdhg_module, "_solve", lambda fs_, *args, **kwargs: fs_.batch_shape)
    monkeypatch.setattr(pdhg_module, "missing_members",
                        lambda results, *args: torch.tensor([False, True, False]))
    got = pdhg_bounds(fs, c)
    assert calls == [(3,), (1,)]  # the batch in float32, then member 1 alone in float64
    for g, f, a in zip(got, first, alone):
        for b in (0, 2):
            assert torch.equal(g.theta[b], f.theta[b]) and int(g.member_iterations[b]) == int(f.member_iterations[b])
        assert torch.equal(g.theta[1], a.theta[0]) and torch.equal(g.multipliers[1], a.multipliers[0])
        assert torch.equal(g.dual_bound[1], a.dual_bound[0]) and torch.equal(g.value[1], a.value[0])
        assert int(g.member_iterations[1]) == int(f.member_iterations[1]) + int(a.member_iterations[0])
        assert g.iterations == f.iterations + a.iterations
    for b, p in enumerate(probs):  # and every member is within the stopping rule of the exact LP
        m, M = float(lp_bound(p.feasible_set, p.c, "min").value), float(lp_bound(p.feasible_set, p.c, "max").value)
        assert abs(float(got[0].value[b]) - m) <= 0.01 * H and abs(float(got[1].value[b]) - M) <= 0.01 * H
        assert float(got[0].dual_bound[b]) <= m + 1e-9 and float(got[1].dual_bound[b]) >= M - 1e-9


def test_missing_members_reads_each_member(problem):
    from robrel_torch import FeasibleSet

    fs = FeasibleSet.stack([problem.feasible_set, problem.feasible_set])
    c = torch.stack([problem.c, problem.c])
    lo, hi = pdhg_bounds(fs, c)
    cfg = PDHGConfig()
    assert not bool(missing_members((lo, hi), H, cfg.tol, cfg.feasibility_tol).any())
    bad = lo.max_violation.clone()
    bad[1] = 2 * cfg.feasibility_tol * H
    worse = dataclasses.replace(lo, max_violation=bad)
    got = missing_members((worse, hi), H, cfg.tol, cfg.feasibility_tol)
    assert got.tolist() == [False, True]
