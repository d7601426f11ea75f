"""What the command imports (one fresh interpreter, commands run in turn): ``robrel --help`` and ``robrel
validate`` load neither scipy nor matplotlib, and ``robrel audit`` on the road example not torch's
symbolic-shape machinery (sympy: 0.4 s of a 2-3 s run), nor matplotlib."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
WATCHED = ("scipy", "matplotlib", "sympy", "torch.fx.experimental.symbolic_shapes")
CODE = """
import contextlib, io, json, sys
from robrel_torch.app.cli import main
for argv in {runs!r}:
    with contextlib.redirect_stdout(io.StringIO()):
        rc = main(argv)
    print(json.dumps({{"argv": argv, "rc": rc, "loaded": [m for m in {watched!r} if m in sys.modules]}}))
"""


def test_what_each_command_loads(problem):
    runs = [["--help"], ["audit", "--help"], ["validate", str(problem.path)], ["audit", "--quiet"]]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", CODE.format(runs=runs, watched=WATCHED)], capture_output=True,
                       text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    got = [json.loads(line) for line in r.stdout.strip().splitlines()]
    assert [g["argv"] for g in got] == runs and all(g["rc"] == 0 for g in got), got
    assert [g["loaded"] for g in got] == [[], [], [], ["scipy"]]  # the audit's feasibility check is scipy's HiGHS
