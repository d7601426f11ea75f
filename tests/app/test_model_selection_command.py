"""``robrel compare-assertions``: the table, JSON, CSV and figure of model selection, and its usage errors."""

import json

import pytest

from robrel_torch.auditing.model_selection import (as_recorded, btl_comparisons, compare_assertions,
                                                   comparisons_with_margin, hard_comparisons, optimal_expert,
                                                   relaxed_comparisons, suboptimal_expert)
from robrel_torch.io import read_bundle

from app_helpers import run


def test_json_rows_are_the_api_table(problem, capsys):
    rc, out, err = run(capsys, "compare-assertions", problem.path, "--audit", "b", "--method", "lp", "--json", "-",
                       "--suboptimal", "0.5", "2", "--margin", "0.1", "--relax", "0.3", "--btl", "0.6")
    assert rc == 0
    doc = json.loads(out)
    assert doc["format"] == "robrel-assertions/1" and doc["audit"] == "b" and doc["method"] == "lp"
    b = read_bundle(problem.path)
    want = compare_assertions(b.audits["b"], b.c, [as_recorded(), optimal_expert(), suboptimal_expert(0.5),
                                                   suboptimal_expert(2), hard_comparisons(),
                                                   comparisons_with_margin(0.1), relaxed_comparisons(0.3),
                                                   btl_comparisons(0.6)],
                              method="lp")
    assert [r["assertion"] for r in doc["assertions"]] == [r.name for r in want.rows]
    for got, row in zip(doc["assertions"], want.rows):
        assert got["feasible"] == row.feasible and got["slater_slack"] == pytest.approx(row.slater_slack, abs=1e-12)
        if row.feasible:
            assert got["m"] == pytest.approx(row.m, abs=1e-12) and got["M"] == pytest.approx(row.M, abs=1e-12)
            assert got["uninformativeness"] == pytest.approx(row.uninformativeness, abs=1e-12)
        else:
            assert got["m"] is None and got["M"] is None
    assert "audit b under 8 assertions" in err and "optimal expert" in err  # the table goes to stderr


def test_csv_figure_and_table(problem, capsys, tmp_path):
    fig, csv_path = tmp_path / "ms.png", tmp_path / "ms.csv"  # (a missing output folder is an error, exit 2)
    rc, out, _ = run(capsys, "compare-assertions", problem.path, "--method", "lp", "--csv", csv_path,
                     "--figure", fig, "--suboptimal", "1", "--margin", "50")
    assert rc == 0
    lines = csv_path.read_text().splitlines()
    assert lines[0] == "assertion,feasible,slater_slack,m,M,x_robust,uninformativeness"
    margin = next(line for line in lines if line.startswith("comparisons with margin 50,"))
    assert margin.split(",")[1] == "false" and margin.endswith(",,,,")  # contradicts the data: empty, no bounds
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "EMPTY" in out and "as recorded" in out


def test_a_margin_beyond_the_lp_solvers_range_is_an_empty_row(problem, capsys):
    """``--margin 1e300`` makes every comparison's threshold -1e300, which HiGHS reads as -inf (a model error, once
    exit 2 "slack LP failed"): the set is empty, and the row says so."""
    rc, out, _ = run(capsys, "compare-assertions", problem.path, "--method", "lp", "--margin", "1e300", "--json", "-")
    assert rc == 0
    row = next(r for r in json.loads(out)["assertions"] if r["assertion"].startswith("comparisons with margin"))
    assert row["feasible"] is False and row["slater_slack"] == pytest.approx(-1e300, rel=1e-9) and row["m"] is None


def test_usage_errors_are_one_line(problem, capsys, tmp_path):
    rc, _, err = run(capsys, "compare-assertions", problem.path, "--audit", "nope")
    assert rc == 2 and err.strip().splitlines()[-1] == "robrel: error: --audit nope: no such audit (audits: a, b)"
    rc, _, err = run(capsys, "compare-assertions", problem.path, "--json", problem.path / "x.json")
    assert rc == 2 and "refusing to write inside the bundle directory" in err
    rc, _, err = run(capsys, "compare-assertions", problem.path, "--suboptimal", "-1")
    assert rc == 2 and "expected a finite number >= 0" in err
    toml = problem.path / "bundle.toml"
    text = toml.read_text()
    start = text.index("[application]")
    end = text.index("\n[", start + 1)
    toml.write_text(text[:start] + '[application]\nkind = "reward"\nloss = "linf"\n' + text[end:])
    rc, _, err = run(capsys, "compare-assertions", problem.path)
    assert rc == 2 and 'needs [application] kind "policy" or "trajectory", not "reward"' in err
    rc, out, _ = run(capsys, "--help")
    assert rc == 0 and "compare-assertions" in out
