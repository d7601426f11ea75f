"""Intra-op threads: chosen from the problem's size (one for small problems), ``threads=`` / ``--threads``
override, ``OMP_NUM_THREADS`` is respected, and the caller's setting comes back after audit()."""

import math

import pytest
import torch

from robrel_torch import InputDataError, audit
from robrel_torch.auditing import pipeline, threads
from robrel_torch.auditing.threads import choose_threads, intra_op_threads, iteration_work
from robrel_torch.io import read_bundle
from robrel_torch.io.examples import example_bundle
from robrel_torch.model.sparse_dynamics import SparseTransitions
from robrel_torch.testing import random_problem


def test_iteration_work_counts_the_tensors_an_iteration_reads():
    pr = random_problem(6, 3, 4, seed=0, demonstrations=2, trajectory_comparisons=5, policy_comparisons=3)
    fs = pr.feasible_set
    H, S, A = fs.space.shape
    assert iteration_work(fs) == 2 * H * S * A * S + H * S * A + 2 * 5 * H + 3 * H * S * A
    batch = type(fs).stack([fs, fs, fs])
    assert iteration_work(batch) == 3 * (2 * H * S * A * S + H * S * A) + 3 * (2 * 5 * H + 3 * H * S * A)
    sparse = fs.with_dynamics(True)
    K = sparse.demo_dynamics.index.shape[-1]
    assert isinstance(sparse.demo_dynamics, SparseTransitions)
    assert iteration_work(sparse) == 2 * H * S * A * K + H * S * A + 2 * 5 * H + 3 * H * S * A


def test_one_thread_for_the_road_more_for_large_work(four_threads, monkeypatch):
    road = read_bundle(example_bundle()).audits["default"]
    assert iteration_work(road) < threads.THREAD_WORK and choose_threads(road) == 1
    fs = random_problem(6, 3, 4, seed=0).feasible_set
    work = iteration_work(fs)
    for per_thread, want in ((work, 1), (work // 2, 2), (work // 3, 3), (1, 4)):  # capped at the caller's 4
        monkeypatch.setattr(threads, "THREAD_WORK", per_thread)
        assert choose_threads(fs) == want == min(4, max(1, work // per_thread))


def test_explicit_threads_and_omp_num_threads(four_threads, monkeypatch):
    fs = random_problem(6, 3, 4, seed=0).feasible_set
    assert choose_threads(fs, 3) == 3
    monkeypatch.setattr(threads, "THREAD_WORK", 1)
    monkeypatch.setenv("OMP_NUM_THREADS", "2")  # set by the user: nothing is chosen, the current count stays
    assert choose_threads(fs) == torch.get_num_threads() == 4
    for bad in (0, -1, 1.5, "2", True):
        with pytest.raises(InputDataError, match="threads: expected a positive integer"):
            choose_threads(fs, bad)


def test_audit_runs_with_the_chosen_count_and_restores_the_callers(four_threads, record_threads):
    pr = random_problem(6, 3, 4, seed=0)
    rep = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method="lp")
    assert record_threads == [1] and torch.get_num_threads() == 4
    ref = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method="lp", threads=2)
    assert record_threads == [1, 2] and torch.get_num_threads() == 4
    assert float(rep.m) == pytest.approx(float(ref.m), abs=1e-12)


def test_the_callers_count_comes_back_after_an_error(four_threads, monkeypatch):
    def boom(*a, **k):
        assert torch.get_num_threads() == 3
        raise InputDataError("boom")

    monkeypatch.setattr(pipeline, "solve_bounds", boom)
    pr = random_problem(6, 3, 4, seed=0)
    with pytest.raises(InputDataError, match="boom"):
        audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method="lp", threads=3)
    assert torch.get_num_threads() == 4
    with pytest.raises(InputDataError):
        with intra_op_threads(0):
            pass


def test_threads_beyond_eight_per_cpu_are_refused(monkeypatch):
    """``threads=10**9`` reached ``torch.set_num_threads`` and libgomp aborted the process (216 GB)."""
    import os

    monkeypatch.setattr(os, "cpu_count", lambda: 3)
    pr = random_problem(6, 3, 4, seed=0)
    before = torch.get_num_threads()
    with pytest.raises(InputDataError, match=r"threads: at most 24 \(8 per CPU of this machine's 3\), got 10+$"):
        audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method="lp", threads=10**9)
    assert torch.get_num_threads() == before
    assert choose_threads(pr.feasible_set, 24) == 24


def test_work_grows_with_the_problem():
    small = random_problem(6, 3, 4, seed=0).feasible_set
    big = random_problem(24, 3, 8, seed=0).feasible_set
    assert iteration_work(big) > 8 * iteration_work(small) and math.prod(big.space.shape) > math.prod(small.space.shape)
