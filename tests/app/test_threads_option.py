"""``robrel audit --threads N``; without it the command chooses by size (one thread for small bundles)."""

import torch


from app_helpers import run


def test_the_command_chooses_and_takes_threads(problem, capsys, four_threads, record_threads):
    assert run(capsys, "audit", problem.path, "--method", "lp", "--quiet")[0] == 0
    assert set(record_threads) == {1} and torch.get_num_threads() == 4
    record_threads.clear()
    assert run(capsys, "audit", problem.path, "--method", "lp", "--quiet", "--threads", "2")[0] == 0
    assert set(record_threads) == {2} and len(record_threads) == len(problem.audit_names)
    rc, _, err = run(capsys, "audit", problem.path, "--threads", "0")
    assert rc == 2 and "--threads: expected a positive integer" in err


def test_a_thread_count_beyond_eight_per_cpu_is_a_usage_error(problem, capsys, monkeypatch):
    """``--threads 1000000000`` once reached ``torch.set_num_threads``, and libgomp aborted the process trying to
    allocate 216 GB (exit 1, no message)."""
    import os

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    for command in ("audit", "plot"):
        rc, _, err = run(capsys, command, problem.path, "--threads", "1000000000")
        assert rc == 2 and err.strip().splitlines()[-1].endswith(
            "--threads: expected at most 16 threads (8 per CPU here), got '1000000000'")
    assert run(capsys, "audit", problem.path, "--method", "lp", "--quiet", "--threads", "16")[0] == 0
