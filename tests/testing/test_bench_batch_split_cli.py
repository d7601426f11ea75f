"""The batch split benchmark (benchmarks/bench_batch_split.py): its parts add up to each run's time, the batched and
one-by-one runs take the same member steps, and the timed functions are put back, even after an error."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from script_module import load_script

from robrel_torch.solvers import pdsm_adaptive

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_batch_split.py"


def _module():
    return load_script(SCRIPT)


def test_the_split_adds_up_and_both_runs_take_the_same_member_steps(tmp_path):
    out = tmp_path / "split.json"
    run = subprocess.run([sys.executable, str(SCRIPT), "--sizes", "3", "--repeats", "1", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    (row,) = json.loads(out.read_text())["splits"]
    assert row["audits"] == 3 and row["member_steps_batched"] == row["member_steps_one_by_one"] > 0
    parts = row["parts"]
    assert set(parts) >= {"steps", "check", "cut adds", "norm refresh", "freeze", "other"}
    for key, total in (("batched_seconds", row["batched_seconds"]), ("one_by_one_seconds", row["one_by_one_seconds"])):
        assert all(p[key] >= 0 for name, p in parts.items() if name != "other")
        assert sum(p[key] for p in parts.values()) == pytest.approx(total, rel=1e-9)
        assert parts["steps"][key] > 0 and parts["check"][key] > 0
    assert "steps" in run.stdout and "ratio" in run.stdout


def test_the_timed_functions_are_put_back_even_after_an_error():
    mod = _module()
    before = {fn: getattr(pdsm_adaptive, fn) for fn in mod.PARTS.values()}
    seconds, steps = {}, [0]
    with pytest.raises(RuntimeError):
        with mod.timed_parts(seconds, steps):
            assert pdsm_adaptive._steps is not before["_steps"]  # wrapped inside
            raise RuntimeError("a failing solve")
    assert {fn: getattr(pdsm_adaptive, fn) for fn in mod.PARTS.values()} == before


def test_bad_sizes_are_refused_before_any_solve(tmp_path):
    run = subprocess.run([sys.executable, str(SCRIPT), "--sizes", "0", "--out", str(tmp_path / "r.json")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "--sizes" in run.stderr and not (tmp_path / "r.json").exists()
