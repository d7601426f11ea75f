"""The PDSM check-interval benchmark: its summary's ratios against the first interval, a small run end to end, and
bad arguments refused before any solve."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from script_module import load_script

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_pdsm_checks.py"


def _module():
    return load_script(SCRIPT)


def test_summary_ratios_are_against_the_first_interval_on_the_same_problem():
    rows = [dict(size=[5, 2, 3], family="a", check_every=100, seconds=2.0, error=1e-3, converged=True),
            dict(size=[5, 2, 3], family="b", check_every=100, seconds=1.0, error=2e-3, converged=False),
            dict(size=[5, 2, 3], family="a", check_every=50, seconds=1.0, error=4e-3, converged=True),
            dict(size=[5, 2, 3], family="b", check_every=50, seconds=3.0, error=1e-4, converged=True)]
    base, half = _module().summary(rows, [100, 50])
    assert (base["median_time_ratio"], base["worst_time_ratio"], base["converged"]) == (1.0, 1.0, 1)
    assert half["median_time_ratio"] == pytest.approx(1.75) and half["worst_time_ratio"] == pytest.approx(3.0)
    assert (half["converged"], half["problems"], half["worst_error"]) == (2, 2, 4e-3)
    assert half["total_seconds"] == pytest.approx(4.0)


def test_a_small_run_writes_every_interval_and_the_bundle(tmp_path):
    out = tmp_path / "r.json"
    run = subprocess.run([sys.executable, str(SCRIPT), "--sizes", "6,2,3", "--families", "optimal", "--checks", "100",
                          "50", "--bundle", "2", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    data = json.loads(out.read_text())
    assert [r["check_every"] for r in data["rows"]] == [100, 50]
    assert all(r["error"] < 0.01 * 3 for r in data["rows"])  # the solver's 0.01 H accuracy against the LP
    assert [b["check_every"] for b in data["bundle"]] == [100, 50]
    assert all(b["member_iterations"] >= b["batch_iterations"] for b in data["bundle"])


@pytest.mark.parametrize("args,needle", [(["--sizes", "6,0,3"], "--sizes"), (["--checks", "0"], "--checks >= 1"),
                                         (["--families", "nosuch"], "families must be among")])
def test_bad_arguments_are_refused_before_any_solve(tmp_path, args, needle):
    out = tmp_path / "r.json"
    run = subprocess.run([sys.executable, str(SCRIPT), *args, "--out", str(out)], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 2 and needle in run.stderr
    assert not out.exists()
