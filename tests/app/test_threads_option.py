"""``robrel audit --threads N``; without it the command chooses by size (one thread for small bundles)."""

import pytest
import torch

from robrel_torch.auditing import pipeline

from app_helpers import run


@pytest.fixture
def four_threads(monkeypatch):
    """The caller runs 4 intra-op threads, OMP_NUM_THREADS unset; restored afterwards."""
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    before = torch.get_num_threads()
    torch.set_num_threads(4)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def record_threads(monkeypatch):
    """The thread count each solve ran with."""
    seen = []
    real = pipeline.solve_bounds

    def solve(*a, **k):
        seen.append(torch.get_num_threads())
        return real(*a, **k)

    monkeypatch.setattr(pipeline, "solve_bounds", solve)
    return seen


def test_the_command_chooses_and_takes_threads(problem, capsys, four_threads, record_threads):
    assert run(capsys, "audit", problem.path, "--method", "lp", "--quiet")[0] == 0
    assert set(record_threads) == {1} and torch.get_num_threads() == 4
    record_threads.clear()
    assert run(capsys, "audit", problem.path, "--method", "lp", "--quiet", "--threads", "2")[0] == 0
    assert set(record_threads) == {2} and len(record_threads) == len(problem.audit_names)
    rc, _, err = run(capsys, "audit", problem.path, "--threads", "0")
    assert rc == 2 and "--threads: expected a positive integer" in err
