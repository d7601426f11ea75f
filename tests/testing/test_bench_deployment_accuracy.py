"""The deployment-accuracy benchmark end to end on one small problem, and its refusal of bad counts."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_deployment_accuracy.py"


def test_one_problem_writes_every_column_and_the_summary(tmp_path):
    out = tmp_path / "r.json"
    run = subprocess.run([sys.executable, str(SCRIPT), "--sizes", "3,6,2,4", "--seeds", "1", "--checks", "100",
                          "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    data = json.loads(out.read_text())
    (row,) = data["rows"]
    assert (row["k"], row["H"]) == (3, 4) and row["err_over_H_deploy"] <= 0.01
    assert set(data["summary"]) == {"100", "deploy"} and data["summary"]["deploy"]["problems"] == 1


def test_bad_counts_are_refused(tmp_path):
    run = subprocess.run([sys.executable, str(SCRIPT), "--seeds", "0", "--out", str(tmp_path / "r.json")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "--seeds and --checks must be >= 1" in run.stderr
    assert not (tmp_path / "r.json").exists()
