"""Fuzz the bundle readers with >= 10,000 generated inputs and print the counts.

    PYTHONPATH=. python benchmarks/fuzz_readers.py [--examples N] [--out FILE] [--profile explore|reproducible]

Runs ``tests/io/test_fuzz_bundle.py`` with ``ROBREL_FUZZ_EXAMPLES=N`` per test (mutations and
random bytes: N each; ``robrel validate``: N/5) under hypothesis's ``explore`` profile (fresh
draws each run: the suite's default profile draws the same examples every time), and prints the
number of generated inputs and the outcomes by type; saves them to ``--out``
(``benchmarks/results/fuzz_readers.json``). Any exception other than ``InputDataError`` fails the
run (pytest reports the shrunk input), and so does a run that generated nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FUZZ_TESTS = ROOT / "tests" / "io" / "test_fuzz_bundle.py"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--examples", type=int, default=4600, help="examples per fuzz test (default 4600: >10,000 inputs)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fuzz_readers.json"))
    ap.add_argument("--profile", choices=("explore", "reproducible"), default="explore",
                    help="hypothesis profile (tests/conftest.py): fresh draws (the default) or the suite's fixed ones")
    args = ap.parse_args()
    if args.examples < 1:
        ap.error("--examples must be >= 1")
    with tempfile.TemporaryDirectory() as d:
        rep = Path(d) / "counts.json"
        env = dict(os.environ, ROBREL_FUZZ_EXAMPLES=str(args.examples), ROBREL_FUZZ_REPORT=str(rep),
                   HYPOTHESIS_PROFILE=args.profile, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                               str(FUZZ_TESTS), "-k", "fuzz"], env=env, cwd=ROOT)
        secs = time.perf_counter() - t0
        counts = json.loads(rep.read_text()) if rep.exists() else {}
    counts = {"seconds": round(secs, 1), "pytest_exit": proc.returncode, **counts}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(counts, indent=2, sort_keys=True) + "\n")
    print(json.dumps(counts, indent=2, sort_keys=True))
    if proc.returncode == 0 and not counts.get("inputs"):
        print("fuzz_readers: the fuzz tests ran no generated input", file=sys.stderr)
        return 1
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
