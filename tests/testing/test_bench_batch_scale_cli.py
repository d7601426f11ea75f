"""The batch benchmark's command line: ``--audits 0`` runs the solver part alone (no command part, no crash after
the solves), and a negative count is refused before anything runs."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_batch_scale.py"


def test_audits_zero_runs_the_solver_part_alone(tmp_path):
    out = tmp_path / "r.json"
    run = subprocess.run([sys.executable, str(SCRIPT), "--sizes", "3", "--methods", "pdsm", "--audits", "0",
                          "--repeats", "1", "--no-history", "--out", str(out)], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    data = json.loads(out.read_text())
    assert data["command"] == [] and "robrel audit" not in run.stdout
    (row,) = data["solver"]
    assert row["audits"] == 3 and row["member_iterations_batched"] == row["member_iterations_one_by_one"]
    assert row["max_abs_diff_batched_vs_alone"] < 1e-6  # a member runs exactly what it runs alone (float64 here)


def test_a_negative_count_is_refused_before_any_solve(tmp_path):
    run = subprocess.run([sys.executable, str(SCRIPT), "--audits", "-1", "--out", str(tmp_path / "r.json")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "--audits must be >= 0" in run.stderr
    assert not (tmp_path / "r.json").exists()


def test_a_failing_command_part_keeps_the_solver_part(tmp_path):
    """``--command-methods nosuch``: ``robrel audit`` refuses the method (exit 2), the benchmark fails, and the
    solver part's results are on disk already."""
    out = tmp_path / "r.json"
    run = subprocess.run([sys.executable, str(SCRIPT), "--sizes", "2", "--methods", "pdsm", "--audits", "2",
                          "--command-methods", "nosuch", "--repeats", "1", "--no-history", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode != 0
    data = json.loads(out.read_text())
    assert [r["audits"] for r in data["solver"]] == [2] and data["command"] == []
