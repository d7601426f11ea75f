"""``robrel audit``: a failed audit always ends stderr with one line naming it and why (exit 1), whatever
``--json``/``--csv``/``--quiet`` say; ``--relax uniform|total`` audits an empty set's smallest relaxation
(the API's ``feasibility="relax"`` / ``"relax-total"``) and reports what was relaxed and by how much."""

import json

import pytest
import torch

from robrel_torch import audit
from robrel_torch.app.audit_command import RELAX_CHOICES
from robrel_torch.app.common import failure_line
from robrel_torch.io import read_bundle
from robrel_torch.io.report_format import RELAX_MODES
from robrel_torch.solvers.lp import minimum_total_violation, slater_slack

from app_helpers import interrupt_after, run
from conftest import Problem


@pytest.fixture(scope="module")
def bad(tmp_path_factory):
    """Audits a (feasible) and b (preferences.csv row 7 asks for a return gap of 100: empty)."""
    return Problem(tmp_path_factory.mktemp("bad") / "b", bad_audit="b")


def _expected_line(entries, total):
    failed = [e for e in entries if "error" in e]
    named = "; ".join(f"{e['audit']} ({e['error']['type']}: {' '.join(e['error']['message'].split())})"
                      for e in failed)
    return f"robrel: {len(failed)} of {total} audits failed: {named}"


@pytest.mark.parametrize("outputs", [["--quiet"], ["--json", "-"], ["--csv", "-"], ["--json", "FILE", "--quiet"],
                                     ["--csv", "FILE"]])
def test_a_failed_audit_ends_stderr_with_one_line(bad, tmp_path, capsys, outputs):
    argv = [str(tmp_path / "r.out") if a == "FILE" else a for a in outputs]
    rc, out, err = run(capsys, "audit", bad.path, "--method", "lp", *argv)
    assert rc == 1
    rc2, js, _ = run(capsys, "audit", bad.path, "--method", "lp", "--json", "-")
    entries = json.loads(js)["audits"]
    assert [("error" in e) for e in entries] == [False, True]
    from robrel_torch.io.report_entry import entry_problem

    assert [entry_problem(e, "policy") for e in entries] == [None, None]
    last = err.strip().splitlines()[-1]
    assert last == _expected_line(entries, 2)
    assert last.startswith("robrel: 1 of 2 audits failed: b (InfeasibleFeedbackError: the feasible set is empty")
    assert "preferences.csv row 7" in last
    if argv[:2] in (["--json", "-"], ["--csv", "-"]):  # stdout carries only the report
        assert "robrel:" not in out


def test_success_prints_no_failure_line(bad, capsys):
    rc, out, err = run(capsys, "audit", bad.path, "--method", "lp", "--quiet", "--relax", "total")
    assert rc == 0 and "failed" not in err


def test_validate_feasibility_ends_with_the_failure_line(bad, capsys):
    rc, out, err = run(capsys, "validate", bad.path, "--feasibility")
    assert rc == 1
    last = err.strip().splitlines()[-1]
    assert last.startswith("robrel: 1 of 2 audits failed the feasibility check: b (InfeasibleFeedbackError: ")
    assert "preferences.csv row 7" in last and "\n" not in last


def test_failure_line_names_at_most_five():
    failures = [(f"a{i}", "InputDataError", f"bad\n  input {i}") for i in range(7)]
    line = failure_line(failures, 9)
    assert line.startswith("robrel: 7 of 9 audits failed: a0 (InputDataError: bad input 0); a1 ")
    assert line.endswith("a4 (InputDataError: bad input 4); and 2 more (see the report)")
    assert failure_line(failures[:1], 1) == "robrel: 1 of 1 audit failed: a0 (InputDataError: bad input 0)"


def test_relax_choices_are_the_report_modes():
    assert RELAX_CHOICES == tuple(RELAX_MODES)


@pytest.mark.parametrize("mode", ["uniform", "total"])
def test_relax_audits_the_smallest_relaxation(bad, capsys, mode):
    rc, out, err = run(capsys, "audit", bad.path, "--method", "lp", "--relax", mode, "--json", "-")
    assert rc == 0
    good, relaxed = json.loads(out)["audits"]
    assert "relaxation" not in good and "error" not in relaxed
    fs = read_bundle(bad.path).audits["b"]  # the audit's set, with the bundle's constraint labels
    # the references: the relaxation by its own LP, then the exact audit of the relaxed set by the API
    if mode == "uniform":
        delta = torch.full((fs.n_constraints,), -slater_slack(fs).xi, dtype=torch.float64)
    else:
        delta = minimum_total_violation(fs)[1]
    rel = relaxed["relaxation"]
    assert rel["mode"] == mode and rel["total"] == pytest.approx(float(delta.sum()), abs=1e-7)
    want = {lab: float(d) for lab, d in zip(fs.labels, delta.tolist()) if d > 1e-12}
    assert {r["constraint"]: r["delta"] for r in rel["relaxed"]} == pytest.approx(want, abs=1e-7)
    if mode == "total":  # row 7 asks for a gap of 100; the box allows less: it alone is relaxed
        assert [r["constraint"] for r in rel["relaxed"]] == ["preferences.csv row 7"]
    else:
        assert len(rel["relaxed"]) == fs.n_constraints
    ref = audit(fs.with_thresholds(delta), bad.d1, bad.d2, method="lp", feasibility="skip")
    assert relaxed["m"] == pytest.approx(float(ref.m), abs=1e-6)
    assert relaxed["M"] == pytest.approx(float(ref.M), abs=1e-6)
    api = audit(fs, bad.d1, bad.d2, method="lp", feasibility=RELAX_MODES[mode])
    assert relaxed["m"] == pytest.approx(float(api.m), abs=1e-9)
    tables = err  # with --json - the tables go to stderr
    assert f"audit b\n  RELAXED ({mode}): the feasible set is empty; audited with thresholds raised: " in tables
    assert "robrel: warning: audit b: the feasible set is empty" in err


def test_relax_with_a_batched_method_and_the_csv(bad, capsys):
    rc, out, err = run(capsys, "audit", bad.path, "--method", "pdsm", "--relax", "total", "--csv", "-", "--quiet")
    assert rc == 0
    rows = out.strip().splitlines()[1:]
    assert {r.split(",")[0] for r in rows} == {"a", "b"} and all(r.split(",")[1] for r in rows)


def test_relax_is_part_of_the_journal_settings(bad, tmp_path, capsys, monkeypatch):
    """A run with --relax and one without are different computations: --resume refuses to mix them."""
    out = tmp_path / "r.json"
    with monkeypatch.context() as m:
        interrupt_after(m, 1)
        rc = run(capsys, "audit", bad.path, "--quiet", "--json", out, "--method", "lp", "--relax", "uniform")[0]
        assert rc == 130
    header = json.loads(out.with_name("r.json.partial.jsonl").read_text().splitlines()[0])
    assert header["settings"]["relax"] == "uniform"
    rc, _, err = run(capsys, "audit", bad.path, "--quiet", "--json", out, "--method", "lp", "--resume")
    assert rc == 2 and "refusing to resume: the settings changed" in err.strip().splitlines()[-1]
    assert run(capsys, "audit", bad.path, "--quiet", "--json", out, "--method", "lp", "--relax", "uniform",
               "--resume")[0] == 0
    entries = json.loads(out.read_text())["audits"]
    assert "relaxation" in entries[1]
    from robrel_torch.io.report_entry import entry_problem

    assert [entry_problem(e, "policy") for e in entries] == [None, None]  # what a resumed journal's lines must be
