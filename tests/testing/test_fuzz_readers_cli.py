"""The reader fuzz benchmark (benchmarks/fuzz_readers.py) runs the fuzz tests where they live and writes its counts
where it is told (here on the suite's fixed draws; the benchmark's default is fresh ones)."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "fuzz_readers.py"


def test_a_short_fuzz_run_generates_inputs_and_passes(tmp_path):
    out = tmp_path / "fuzz.json"
    run = subprocess.run([sys.executable, str(SCRIPT), "--examples", "3", "--out", str(out), "--profile", "reproducible"],
                         capture_output=True, text=True, timeout=600)  # the suite's fixed draws: CI stays reproducible
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    counts = json.loads(out.read_text())
    assert counts["pytest_exit"] == 0 and counts["inputs"] > 0
    assert any(k.startswith("read_bundle:") for k in counts)


def test_a_count_below_one_is_refused(tmp_path):
    run = subprocess.run([sys.executable, str(SCRIPT), "--examples", "0", "--out", str(tmp_path / "f.json")],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "--examples" in run.stderr and not (tmp_path / "f.json").exists()
