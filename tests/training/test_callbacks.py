"""robrel_torch.training.callbacks.CSVRoundLogger: the logged row equals the auditor's own report."""

import csv

import torch

from robrel_torch.finite_sample.synthetic_problem import synthetic_problem
from robrel_torch.model.feedback import Demonstration
from robrel_torch.training.auditor import RobustAuditor
from robrel_torch.training.callbacks import CSVRoundLogger


def test_header_then_one_row_per_round_matching_report(tmp_path):
    prob = synthetic_problem(S=3, A=2, H=2, seed=1, trajectory_comparisons=2, policy_comparisons=1)
    d1, d2 = prob.exact_occupancies()
    demos = [Demonstration(m, m.occupancy(e), t) for m, e, t in zip(prob.demo_mdps, prob.experts, prob.demo_t)]
    aud = RobustAuditor(prob.space, d1, d2, demonstrations=demos,
                        trajectory_comparisons=prob.trajectory_comparisons)
    path = tmp_path / "log.csv"
    path.write_text("stale\n")
    log = CSVRoundLogger(path, estimate=lambda: 0.25)
    assert path.read_text().splitlines() == [",".join(CSVRoundLogger.columns)]  # an existing file is replaced
    log.on_round(aud, 0)
    counts = iter([7, 9])
    log2 = CSVRoundLogger(tmp_path / "l2.csv", estimate=lambda: -0.5, labels=lambda: next(counts))
    log2.on_round(aud, 3)
    log2.on_round(aud, 4)
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == 1
    rep = aud.report(x=[0.25])
    r = rows[0]
    assert r["round"] == "0" and int(r["labels"]) == aud.feasible_set.n_constraints
    # floats are written with repr: exact round trip
    assert float(r["m"]) == float(rep.m) and float(r["M"]) == float(rep.M) and float(r["x"]) == 0.25
    # the worst-case loss of an estimate x in [m, M] is max(x - m, M - x) (closed form)
    want = max(0.25 - float(rep.m), float(rep.M) - 0.25)
    assert abs(float(r["worst_case_loss"]) - want) <= 1e-12  # float64 rounding of one subtraction
    assert float(r["uninformativeness"]) == float(rep.uninformativeness)
    assert int(r["iterations"]) == rep.min_result.iterations
    rows2 = list(csv.DictReader((tmp_path / "l2.csv").open()))
    assert [(x["round"], x["labels"], x["x"]) for x in rows2] == [("3", "7", "-0.5"), ("4", "9", "-0.5")]
    assert torch.isfinite(torch.tensor([float(rows2[0]["m"]), float(rows2[0]["M"])])).all()


def test_wrong_arguments_and_estimates_are_named(tmp_path):
    """`CSVRoundLogger(None, ...)` raised "expected str, bytes or os.PathLike object", a non-callable estimate failed
    only at the first round ("'float' object is not callable"), and an estimate of two numbers or a NaN reached
    `float()` or the report unnamed."""
    import pytest

    from robrel_torch.errors import InputDataError

    prob = synthetic_problem(S=3, A=2, H=2, seed=1, trajectory_comparisons=2, policy_comparisons=1)
    d1, d2 = prob.exact_occupancies()
    aud = RobustAuditor(prob.space, d1, d2, trajectory_comparisons=prob.trajectory_comparisons)
    with pytest.raises(InputDataError, match="CSVRoundLogger: path: expected a path"):
        CSVRoundLogger(None, estimate=lambda: 0.0)
    with pytest.raises(InputDataError, match="CSVRoundLogger: estimate must be a function of no arguments, got float"):
        CSVRoundLogger(tmp_path / "a.csv", estimate=0.25)
    with pytest.raises(InputDataError, match="CSVRoundLogger: labels must be a function of no arguments or None"):
        CSVRoundLogger(tmp_path / "a.csv", estimate=lambda: 0.0, labels=3)
    for bad in (torch.ones(2), float("nan"), "0.5"):
        with pytest.raises(InputDataError):
            CSVRoundLogger(tmp_path / "b.csv", estimate=lambda: bad).on_round(aud, 0)
    with pytest.raises(InputDataError, match=r"CSVRoundLogger: labels\(\) must be an integer >= 0, got 2.5"):
        CSVRoundLogger(tmp_path / "c.csv", estimate=lambda: 0.0, labels=lambda: 2.5).on_round(aud, 0)
    CSVRoundLogger(tmp_path / "d.csv", estimate=lambda: torch.tensor(0.5)).on_round(aud, 1)  # a 0-dim tensor is a number
    assert (tmp_path / "d.csv").read_text().splitlines()[1].split(",")[4] == "0.5"


def test_a_file_that_cannot_be_written_is_named(tmp_path):
    """`CSVRoundLogger` in a missing folder raised Python's bare `FileNotFoundError`; a log file removed and replaced
    by a folder between rounds raised `IsADirectoryError` from `on_round`."""
    import pytest

    from robrel_torch.errors import InputDataError

    missing = tmp_path / "no_such_folder" / "log.csv"
    with pytest.raises(InputDataError, match=r"CSVRoundLogger: cannot write .*no_such_folder.*log\.csv: No such file"):
        CSVRoundLogger(missing, estimate=lambda: 0.0)
    assert not missing.parent.exists()  # never created
    prob = synthetic_problem(S=3, A=2, H=2, seed=1, trajectory_comparisons=2, policy_comparisons=1)
    d1, d2 = prob.exact_occupancies()
    aud = RobustAuditor(prob.space, d1, d2, trajectory_comparisons=prob.trajectory_comparisons)
    path = tmp_path / "log.csv"
    log = CSVRoundLogger(path, estimate=lambda: 0.0)
    path.unlink()
    path.mkdir()
    with pytest.raises(InputDataError, match=r"CSVRoundLogger: cannot write .*log\.csv: Is a directory"):
        log.on_round(aud, 0)
