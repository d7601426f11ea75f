"""The mutation run (benchmarks/mutation_run.py) tells a killed mutant from a surviving and a stale one, and the
shipped list of mutants is well formed and points at code and tests that exist (each snippet occurs once)."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "mutation_run.py"
TESTS = ["tests/auditing/test_audit_report.py::test_report_from_bounds_derives_every_number_from_the_two_results"]


def _run(tmp_path, mutants, *extra):
    spec = tmp_path / "mutants.json"
    spec.write_text(json.dumps(mutants))
    out = tmp_path / "run.json"
    run = subprocess.run([sys.executable, str(SCRIPT), "--mutants", str(spec), "--out", str(out), *extra],
                         capture_output=True, text=True, timeout=600)
    return run, (json.loads(out.read_text()) if out.exists() else None)


def test_a_killed_a_surviving_and_a_stale_mutant(tmp_path):
    """One run (``--only`` leaves the fourth mutant out: it would be killed, and is not run)."""
    mutants = [
        {"id": "robust-estimate", "file": "robrel_torch/auditing/audit_report.py", "old": "x_robust=(M + m) / 2,",
         "new": "x_robust=(M + m) / 2 + 1e-4,", "tests": TESTS},
        {"id": "a-docstring", "file": "robrel_torch/auditing/audit_report.py", "old": "(Proposition 5.1)",
         "new": "(Proposition 5.9)", "tests": TESTS},  # changes no number: the tests pass, the mutant survives
        {"id": "gone", "file": "robrel_torch/auditing/audit_report.py", "old": "no such text", "new": "x",
         "tests": TESTS},
        {"id": "not-selected", "file": "robrel_torch/auditing/audit_report.py",
         "old": "uninformativeness=(M - m) / 2,", "new": "uninformativeness=(M - m),", "tests": TESTS},
    ]
    run, report = _run(tmp_path, mutants, "--only", "robust-estimate", "a-docstring", "gone")
    assert run.returncode == 1, run.stdout[-2000:] + run.stderr[-2000:]
    assert [(r["id"], r["status"]) for r in report["records"]] == [("robust-estimate", "killed"),
                                                                   ("a-docstring", "survived"), ("gone", "stale")]
    assert report["counts"] == {"killed": 1, "survived": 1, "stale": 1}
    assert "test_audit_report.py" in report["records"][0]["pytest"]
    # the working tree is untouched: the mutants were written into a copy
    assert "x_robust=(M + m) / 2," in (ROOT / "robrel_torch/auditing/audit_report.py").read_text()


def test_bad_lists_and_arguments_are_refused(tmp_path):
    run, _ = _run(tmp_path, [{"id": "x", "file": "f.py"}])
    assert run.returncode != 0 and "entry 0: expected" in run.stderr
    run, _ = _run(tmp_path, [{"id": "x", "file": "f.py", "old": "a", "new": "b", "tests": TESTS}], "--only", "y")
    assert run.returncode == 2 and "unknown mutant ids ['y']" in run.stderr


def test_the_shipped_mutants_point_at_code_and_tests_that_exist():
    """Every mutant of benchmarks/mutants.json names a file holding its snippet exactly once and tests that exist,
    so a refactor that moves the code shows up here (update the mutant), not as a silent 'stale' in a later run."""
    mutants = json.loads((ROOT / "benchmarks" / "mutants.json").read_text())
    assert len(mutants) >= 60 and len({m["id"] for m in mutants}) == len(mutants)
    for m in mutants:
        text = (ROOT / m["file"]).read_text(encoding="utf-8")
        assert text.count(m["old"]) == 1, m["id"]
        assert m["new"] != m["old"] and all((ROOT / t.split("::")[0]).exists() for t in m["tests"]), m["id"]
