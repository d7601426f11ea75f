"""solvers/result.py: Status as a str enum, the frozen result records, and HistoryRecorder against hand-stacked
records."""

import dataclasses
import json

import pytest
import torch

from robrel_torch.solvers.result import BoundResult, HistoryRecorder, SolverHistory, SolverProgress, Status


def test_status_is_a_string_enum():
    assert Status.CONVERGED == "converged" and f"{Status.TIME_LIMIT}" == "time_limit"
    assert str(Status.STOPPED) == "stopped" and json.dumps({"s": Status.OPTIMAL}) == '{"s": "optimal"}'
    assert Status("max_iterations") is Status.MAX_ITERATIONS
    with pytest.raises(ValueError):
        Status("done")


def test_results_are_frozen():
    z = torch.zeros(2)
    r = BoundResult("min", z, z, z, z, z, Status.OPTIMAL, "lp", None, 0.0, z)
    assert r.history is None and r.member_iterations is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.value = torch.ones(2)
    p = SolverProgress("pdsm", ("min",), 1, 10, z, z, z, z, 0.1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.iteration = 2


def test_history_recorder_stacks_copies_and_indexes_problems():
    rec = HistoryRecorder()
    g = torch.Generator().manual_seed(0)
    objs = [torch.randn(2, 3, generator=g) for _ in range(3)]
    vios = [torch.rand(2, 3, generator=g) for _ in range(3)]
    ths = [torch.randn(2, 3, 4, generator=g) for _ in range(3)]
    for it, (o, v, t) in enumerate(zip(objs, vios, ths)):
        rec.record(10 * (it + 1), o, v, t)
    orig0 = objs[0].clone()
    objs[0].fill_(99.0)  # records are copies: mutating the caller's tensor changes nothing
    filled = torch.full((2, 3), 7.0)
    rec.set_violation(30, filled)    # the last record: replaced
    rec.set_violation(10, torch.zeros(2, 3))  # not the last: ignored
    h = rec.history()
    assert isinstance(h, SolverHistory) and h.iteration.tolist() == [10, 20, 30]
    assert h.objective.shape == (3, 2, 3) and torch.equal(h.objective[0], orig0)
    assert torch.equal(h.objective[1:], torch.stack(objs[1:]))
    assert torch.equal(h.violation, torch.stack([vios[0], vios[1], filled]))
    assert torch.equal(h.theta, torch.stack(ths))
    one = rec.history(1)
    assert torch.equal(one.objective, torch.stack([o[1] for o in [orig0, objs[1], objs[2]]]))
    assert torch.equal(one.theta, torch.stack([t[1] for t in ths])) and one.violation.shape == (3, 3)


def test_history_is_stacked_once_and_fresh_records_are_not_copied():
    """Both senses' histories are views of one stacked trace; a record after a history call is in the next
    one; a ``fresh`` record keeps the caller's tensor (the adaptive PDSM builds its records for the trace)."""
    rec = HistoryRecorder()
    th = torch.arange(24.0).reshape(2, 3, 4)
    rec.record(10, torch.zeros(2, 3), torch.zeros(2, 3), th, fresh=True)
    assert rec.theta[0].data_ptr() == th.data_ptr()  # the same storage: no copy
    lo, hi = rec.history(0), rec.history(1)
    assert lo.theta.data_ptr() == rec.history().theta.data_ptr() and torch.equal(hi.theta[0], th[1])
    rec.record(20, torch.ones(2, 3), torch.ones(2, 3), th + 1)
    assert rec.history(0).iteration.tolist() == [10, 20] and torch.equal(rec.history(0).theta[1], th[0] + 1)
    rec.set_violation(20, torch.full((2, 3), 5.0))
    assert float(rec.history(1).violation[1, 0]) == 5.0


def test_set_violation_on_an_empty_recorder_is_a_no_op():
    rec = HistoryRecorder()
    rec.set_violation(1, torch.zeros(1))
    assert rec.iteration == [] and rec.violation == []
