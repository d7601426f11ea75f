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
