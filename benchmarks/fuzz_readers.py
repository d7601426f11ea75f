"""Fuzz the bundle readers with >= 10,000 generated inputs and print the counts.

    PYTHONPATH=. python benchmarks/fuzz_readers.py [--examples N]

Runs ``tests/test_fuzz_bundle.py`` with ``ROBREL_FUZZ_EXAMPLES=N`` per test (mutations and
random bytes: N each; ``robrel validate``: N/5), non-derandomized, and prints the number of
generated inputs and the outcomes by type; saves them to ``benchmarks/results/fuzz_readers.json``.
Any exception other than ``InputDataError`` fails the run (pytest reports the shrunk input).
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


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--examples", type=int, default=4600, help="examples per fuzz test (default 4600: >10,000 inputs)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        rep = Path(d) / "counts.json"
        env = dict(os.environ, ROBREL_FUZZ_EXAMPLES=str(args.examples), ROBREL_FUZZ_REPORT=str(rep),
                   PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                               str(ROOT / "tests" / "test_fuzz_bundle.py"), "-k", "fuzz"], env=env, cwd=ROOT)
        secs = time.perf_counter() - t0
        counts = json.loads(rep.read_text()) if rep.exists() else {}
    counts = {"seconds": round(secs, 1), "pytest_exit": proc.returncode, **counts}
    out = ROOT / "benchmarks" / "results" / "fuzz_readers.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(counts, indent=2, sort_keys=True) + "\n")
    print(json.dumps(counts, indent=2, sort_keys=True))
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
