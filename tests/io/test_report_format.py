"""Report format robrel-report/1 (io/report_format.py): the one serializer of an AuditReport, the JSON
document, CSV rows and tables."""

import json

import pytest
import torch

from robrel_torch import FeasibleSet, InfeasibleFeedbackError, audit
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.io.named_audits import solve_audits
from robrel_torch.auditing.pipeline import audit_objective
from robrel_torch.io import read_bundle
from robrel_torch.io.report_format import (CSV_COLUMNS, audit_entries, build_report, csv_rows, csv_text, error_entry,
                                           format_tables)

from conftest import Problem


def _entry(name, estimates):
    return {"audit": name, "m": -1.0, "M": 2.0, "x_robust": 0.5, "uninformativeness": 1.5, "estimates": estimates,
            "solver": {"method": "lp", "iterations": None, "max_violation": 0.0, "seconds": 0.1},
            "reward_min": [0.0], "reward_max": [1.0]}


def test_report_rows_and_tables():
    ests = [{"x": 0.0, "source": "estimate", "worst_case_loss": 2.0, "in_feasible_set": None},
            {"x": 1.0, "source": "m.csv", "worst_case_loss": 2.0, "in_feasible_set": True}]
    bad = {"audit": "bad", "error": {"type": "InfeasibleFeedbackError", "message": "empty"}}
    rep = build_report("b", [_entry("a", ests), _entry("none", []), bad], 1.0)
    assert rep["format"] == "robrel-report/1" and json.loads(json.dumps(rep)) == rep
    rows = csv_rows(rep)
    assert [r["audit"] for r in rows] == ["a", "a", "none", "bad"]
    assert all(list(r) == list(CSV_COLUMNS) for r in rows)
    assert rows[0]["in_feasible_set"] == "" and rows[1]["in_feasible_set"] == "true"
    assert rows[3]["m"] == "" and rows[2]["x"] == ""
    assert csv_text(rep).splitlines()[0] == ",".join(CSV_COLUMNS)
    text = format_tables(rep)
    assert "audit bad" in text and "FAILED" in text and "m.csv" in text


# ---------------------------------------------------------------------------------------- the one serializer


def _reference_entry(name, fs, c, estimates, reward_models):
    """A robrel-report/1 entry written out by hand from two exact LP solves (the format as the pre-pipeline
    batch code produced it: plain estimates first, then each reward model)."""
    lo, hi = lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
    m, M = float(lo.value), float(hi.value)
    ests = [{"x": float(x), "source": "estimate", "worst_case_loss": max(x - m, M - x), "in_feasible_set": None}
            for x in estimates]
    for src, theta in reward_models:
        x = float((c * fs.space.reward(theta)).sum())
        inside = bool(fs.contains(theta, 1e-6))
        ests.append({"x": x, "source": src, "worst_case_loss": max(x - m, M - x), "in_feasible_set": inside})
    as_json = (lambda t: t.reshape(fs.space.shape).tolist()) if fs.space.is_tabular else (lambda t: t.tolist())
    return {"audit": name, "m": m, "M": M, "x_robust": (M + m) / 2, "uninformativeness": (M - m) / 2,
            "estimates": ests,
            "solver": {"method": "lp", "iterations": None,
                       "max_violation": float(torch.maximum(lo.max_violation, hi.max_violation)), "seconds": None},
            "reward_min": as_json(lo.theta), "reward_max": as_json(hi.theta)}


def _same(got, want, path="entry"):
    """Same keys in the same order, same types; numbers to 1e-9 (the same HiGHS solves, up to summation order)."""
    if isinstance(want, dict):
        assert list(got) == list(want), path
        for k in want:
            if k != "seconds":
                _same(got[k], want[k], f"{path}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), path
        for i, (g, w) in enumerate(zip(got, want)):
            _same(g, w, f"{path}[{i}]")
    elif isinstance(want, float):
        assert type(got) is float and got == pytest.approx(want, abs=1e-9), path
    else:
        assert type(got) is type(want) and got == want, path


@pytest.mark.parametrize("features", [False, True])
def test_entries_are_todays_format_with_the_exact_lp_numbers(tmp_path, features):
    p = Problem(tmp_path / "b", features=features, audits=("a", "b", "c"), bad_audit="b")
    b = read_bundle(p.path)
    entries = solve_audits(list(b.audits.items()), b.c, method="lp", estimates=b.estimates,
                           reward_models=b.reward_models)
    assert json.loads(json.dumps(entries)) == entries
    for entry, (name, fs) in zip(entries, b.audits.items()):
        if name == "b":
            assert list(entry) == ["audit", "error"] and list(entry["error"]) == ["type", "message", "conflicting"]
            continue
        _same(entry, _reference_entry(name, fs, b.c, b.estimates, b.reward_models))
        assert isinstance(entry["solver"]["seconds"], float) and entry["solver"]["seconds"] >= 0
        # and the numbers audit() reports on the same audit
        direct = audit(fs, b.d1, b.d2, x=b.estimates, rewards=[t for _, t in b.reward_models], method="lp")
        assert (entry["m"], entry["M"]) == (float(direct.m), float(direct.M))
        assert entry["x_robust"] == float(direct.x_robust)
        assert [e["worst_case_loss"] for e in entry["estimates"]] == \
            direct.estimate_losses.tolist() + [float(r.worst_case_loss) for r in direct.reward_estimates]


def test_a_batched_report_serializes_as_its_elements_alone(tmp_path):
    b = read_bundle(Problem(tmp_path / "b", audits=("a", "b", "c")).path)
    names, sets = list(b.audits), list(b.audits.values())
    sources = [src for src, _ in b.reward_models]
    rewards = [t for _, t in b.reward_models]
    batch = audit_objective(FeasibleSet.stack(sets), b.c, b.estimates, rewards=rewards, method="lp")
    entries = audit_entries(batch, names, b.space, sources)
    for name, fs, entry in zip(names, sets, entries):
        one = audit_objective(fs, b.c, b.estimates, rewards=rewards, method="lp")
        _same(entry, audit_entries(one, [name], b.space, sources)[0])
    assert entries[0]["solver"]["seconds"] == pytest.approx(batch.seconds / 3)
    with pytest.raises(ValueError, match="2 names"):
        audit_entries(batch, names[:2], b.space, sources)
    with pytest.raises(ValueError, match="0 sources"):
        audit_entries(batch, names, b.space)


def test_error_entry_lists_conflicts_only_when_known():
    assert error_entry("x", ValueError("bad")) == {"audit": "x", "error": {"type": "ValueError", "message": "bad"}}
    e = error_entry("y", InfeasibleFeedbackError("empty", ("row 2", "row 3")))
    assert e["error"]["conflicting"] == ["row 2", "row 3"]


def test_reward_entries_rows_and_tables():
    from robrel_torch import LinearFeedback, RewardSpace
    from robrel_torch.auditing.reward_deployment import deploy_reward
    from robrel_torch.io.report_format import reward_entries

    space = RewardSpace.tabular(1, 1, 3, lower=-1.0, upper=1.0)
    fs = FeasibleSet(space, linear_feedback=LinearFeedback(torch.tensor([[-1.0, -1.0, -1.0]]), torch.tensor([-1.0])))
    dep = deploy_reward(FeasibleSet.stack([fs, fs]), rewards=[torch.zeros(3), torch.ones(3)], method="lp")
    entries = reward_entries(dep, ["t1", "t2"], ["center.csv", "vertex.csv"])
    e = entries[1]
    assert e["audit"] == "t2" and e["center"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert e["lower"] == pytest.approx([-1.0] * 3, abs=1e-9) and e["upper"] == pytest.approx([1.0] * 3, abs=1e-9)
    assert e["radius"] == pytest.approx(1.0, abs=1e-9) and e["diameter"] == pytest.approx(2.0, abs=1e-9)
    assert e["center_in_feasible_set"] is False
    assert [(x["source"], round(x["worst_case_loss"], 9), x["in_feasible_set"]) for x in e["estimates"]] == [
        ("center.csv", 1.0, False), ("vertex.csv", 2.0, True)]
    assert e["solver"]["method"] == "lp" and e["solver"]["iterations"] is None
    rep = build_report("b", entries, 0.5)
    assert json.loads(json.dumps(rep)) == rep
    rows = csv_rows(rep)
    assert len(rows) == 4 and rows[0]["m"] == rows[0]["M"] == rows[0]["x_robust"] == rows[0]["x"] == ""
    assert float(rows[0]["uninformativeness"]) == pytest.approx(1.0, abs=1e-9)  # the Chebyshev radius
    assert rows[1]["source"] == "vertex.csv" and rows[1]["in_feasible_set"] == "true"
    assert csv_text(rep).splitlines()[0] == ",".join(CSV_COLUMNS)
    text = format_tables(rep)
    assert "reward deployment (L_inf): radius = 1" in text and "centre OUTSIDE the feasible set" in text
    assert "vertex.csv" in text
    with pytest.raises(ValueError, match="1 names for a deployment of batch shape"):
        reward_entries(dep, ["t1"], ["center.csv", "vertex.csv"])


def test_a_certified_report_entry_the_csv_and_the_tables(tmp_path):
    """audit_entries writes the certificate of each element (null where no feasible reward was certified); the CSV
    gains its four columns and the tables say certified."""
    from dataclasses import replace

    from robrel_torch.io.report_format import CERTIFICATE_KEYS, csv_columns

    p = Problem(tmp_path / "b")
    fs = FeasibleSet.stack([p.feasible_set("a"), p.feasible_set("b")])
    rep = audit_objective(fs, p.d1 - p.d2, [0.25], certify=True, method="pdsm")
    ce = rep.certificate
    entries = audit_entries(rep, ["a", "b"], fs.space)
    for b, e in enumerate(entries):
        assert list(e)[-1] == "certificate" and tuple(e["certificate"]) == CERTIFICATE_KEYS
        assert e["certificate"]["m_upper"] == float(ce.m_upper[b]) and e["certificate"]["M_upper"] == float(ce.M_upper[b])
        assert e["estimates"][0]["worst_case_loss"] == pytest.approx(max(0.25 - float(ce.m_lower[b]),
                                                                         float(ce.M_upper[b]) - 0.25))
    # an element without a certified inner bound: null in JSON, an empty CSV cell, "?" in the table
    missing = replace(ce, m_upper=torch.tensor([float(ce.m_upper[0]), float("inf")], dtype=torch.float64))
    entries = audit_entries(replace(rep, certificate=missing), ["a", "b"], fs.space)
    assert entries[1]["certificate"]["m_upper"] is None
    report = build_report("bundle", entries, 1.0)
    assert json.loads(json.dumps(report)) == report
    assert csv_columns(report) == CSV_COLUMNS + CERTIFICATE_KEYS
    rows = csv_rows(report)
    assert rows[1]["m_upper"] == "" and float(rows[0]["m_upper"]) == float(ce.m_upper[0])
    text = format_tables(report)
    assert "certified: m in [" in text and ", ?]" in text and "certified worst-case loss" in text

