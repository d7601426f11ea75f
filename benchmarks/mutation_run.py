"""Mutation run: do the tests catch deliberate bugs in the numbers?  Prints and saves killed / survived per mutant.

    python benchmarks/mutation_run.py [--mutants benchmarks/mutants.json] [--only ID ...] [--out FILE]
                                      [--timeout S]

Each mutant of ``--mutants`` (a JSON list of ``{"id", "file", "old", "new", "tests"}``) replaces the one occurrence
of the snippet ``old`` in ``file`` by ``new`` (a wrong constant, a dropped check, a changed sign) in a copy of the
working tree (the files git tracks or would track), runs its ``tests`` there (``pytest -x``), and restores the file.

- ``killed``: the tests failed (or ran past ``--timeout``): a test pins that number down;
- ``survived``: they passed: a test gap (write the test) or an equivalent mutant (drop it from the list);
- ``stale``: ``old`` is not in the file exactly once (the code moved on: update the mutant).

The tests of every mutant are first run once unmutated (the baseline): a test that fails there would call every
mutant killed, so the run stops.  Exit status 0 when every mutant is killed, 1 otherwise, 2 on bad arguments or a
failing baseline.  The mutants are what earlier runs found the suite blind to, and the constants and formulas a
reported figure rests on (docs/trust.md, "How the tests are checked").
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MUTANTS = ROOT / "benchmarks" / "mutants.json"
MUTANT_KEYS = ("id", "file", "old", "new", "tests")


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str
    old: str
    new: str
    tests: tuple[str, ...]


def read_mutants(path: Path) -> list[Mutant]:
    """The mutants of ``path``; a malformed entry is an error naming it."""
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise SystemExit(f"mutation_run: cannot read {path}: {exc}") from None
    if not isinstance(raw, list):
        raise SystemExit(f"mutation_run: {path}: expected a JSON list of mutants")
    out = []
    for i, m in enumerate(raw):
        if not (isinstance(m, dict) and set(m) >= set(MUTANT_KEYS) and all(isinstance(m[k], str) for k in MUTANT_KEYS[:4])
                and isinstance(m["tests"], list) and m["tests"] and all(isinstance(t, str) for t in m["tests"])):
            raise SystemExit(f"mutation_run: {path} entry {i}: expected {{{', '.join(MUTANT_KEYS)}}} "
                             "(strings; tests a non-empty list of paths)")
        out.append(Mutant(m["id"], m["file"], m["old"], m["new"], tuple(m["tests"])))
    ids = [m.id for m in out]
    if len(set(ids)) != len(ids):
        raise SystemExit(f"mutation_run: {path}: duplicate ids {sorted({i for i in ids if ids.count(i) > 1})}")
    return out


def copy_tree(dest: Path) -> None:
    """The working tree's files (tracked, and untracked ones git does not ignore) copied under ``dest``."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, listed):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def run_tests(tree: Path, tests: tuple[str, ...], timeout: float) -> tuple[int | None, str]:
    """``pytest -q -x`` on ``tests`` in ``tree`` (its package first on the path): ``(exit code or None on a timeout,
    the last lines of the output)``."""
    env = dict(os.environ, PYTHONPATH=str(tree) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    try:
        run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests], cwd=tree,
                             env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, f"timed out after {timeout:g} s"
    lines = [ln for ln in run.stdout.splitlines() if ln.strip()]
    failed = [ln for ln in lines if ln.startswith(("FAILED", "ERROR"))][:1]
    return run.returncode, " | ".join(failed + lines[-1:])


def apply(tree: Path, m: Mutant) -> str | None:
    """Write the mutant into ``tree``; the original text, or ``None`` when ``old`` is not there exactly once."""
    path = tree / m.file
    if not path.is_file():
        return None
    text = path.read_text(encoding="utf-8")
    if text.count(m.old) != 1:
        return None
    path.write_text(text.replace(m.old, m.new), encoding="utf-8")
    return text


def mutate(tree: Path, m: Mutant, timeout: float) -> dict:
    """One mutant's record: ``status`` killed / survived / stale, the seconds and what pytest said."""
    t0 = time.perf_counter()
    original = apply(tree, m)
    if original is None:
        return {"id": m.id, "status": "stale", "seconds": 0.0, "pytest": f"'old' is not in {m.file} exactly once"}
    try:
        code, said = run_tests(tree, m.tests, timeout)
    finally:
        (tree / m.file).write_text(original, encoding="utf-8")
    status = "survived" if code == 0 else "killed"
    return {"id": m.id, "status": status, "seconds": round(time.perf_counter() - t0, 1), "pytest": said}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mutants", type=Path, default=DEFAULT_MUTANTS)
    ap.add_argument("--only", nargs="+", metavar="ID", help="run these mutants only")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "mutation_run.json")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per pytest run (past it: killed)")
    args = ap.parse_args(argv)
    if not args.timeout > 0:
        ap.error("--timeout must be positive")
    mutants = read_mutants(args.mutants)
    if args.only:
        unknown = sorted(set(args.only) - {m.id for m in mutants})
        if unknown:
            ap.error(f"--only: unknown mutant ids {unknown}")
        mutants = [m for m in mutants if m.id in args.only]
    with tempfile.TemporaryDirectory(prefix="mutation_run_") as d:
        tree = Path(d)
        copy_tree(tree)
        tests = tuple(dict.fromkeys(t for m in mutants for t in m.tests))
        code, said = run_tests(tree, tests, args.timeout)
        if code != 0:
            print(f"mutation_run: the unmutated tests fail ({said}); fix them first", file=sys.stderr)
            return 2
        records = []
        for m in mutants:
            rec = mutate(tree, m, args.timeout)
            records.append(rec)
            print(f"{rec['status']:9s} {rec['seconds']:6.1f} s  {m.id}  ({rec['pytest']})", flush=True)
    counts = {s: sum(r["status"] == s for r in records) for s in ("killed", "survived", "stale")}
    print(f"{len(records)} mutants: {counts['killed']} killed, {counts['survived']} survived, {counts['stale']} stale")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"mutants": str(args.mutants), "counts": counts, "records": records}, indent=1) + "\n")
    return 0 if counts["killed"] == len(records) else 1


if __name__ == "__main__":
    sys.exit(main())
