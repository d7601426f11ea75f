import json

from robrel_torch.io.report_format import CSV_COLUMNS, build_report, csv_rows, csv_text, format_tables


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
