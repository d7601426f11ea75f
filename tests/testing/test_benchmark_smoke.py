"""The cheap benchmark scripts run end to end on tiny settings and write their JSON where they are told (a script
nobody runs rots: the reader fuzz benchmark named a moved test file for weeks). Timings are not checked here: speed
is measured by running the benchmarks, not asserted in tests."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"

RUNS = {
    "bench_batch.py": ["--iterations", "20", "--sizes", "4"],
    "bench_families.py": ["--sizes", "8,30,4", "--families", "optimal", "--no-pdlp", "--lp-limit", "60",
                          "--pdhg-limit", "60"],
    "bench_warm_start.py": ["--seeds", "1"],
    "bench_applications.py": ["--features", "3", "--pool", "4"],
    "bench_certify.py": ["--quick", "--family", "2", "--reps", "1", "--sizes", "6,2,3", "--lp-limit", "60"],
    "active_query_curves.py": ["--problems", "1", "--rounds", "2", "--pool", "4", "--orders", "1", "--figure",
                               "FIGURE"],
}


@pytest.mark.parametrize("script", sorted(RUNS))
def test_the_benchmark_runs_on_tiny_settings(script, tmp_path):
    out = tmp_path / "out.json"
    args = [str(tmp_path / "figure.png") if a == "FIGURE" else a for a in RUNS[script]]
    run = subprocess.run([sys.executable, str(BENCH / script), *args, "--out", str(out)], capture_output=True,
                         text=True, timeout=600, cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data, f"{script} wrote an empty JSON"
    if "FIGURE" in RUNS[script]:  # the tracked figure is left alone: the one asked for is written
        assert (tmp_path / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
