"""Where a batched PDSM solve's time goes, part by part, against the same audits solved one by one (issue 19).

``bench_batch_scale.py`` gives the whole ratio (one by one / batched). This script splits both runs by the parts of
the adaptive schedule (:mod:`robrel_torch.solvers.pdsm_adaptive`): the steps between two checks (``_steps``), the
check itself (``_check``: exact violations, dual bounds, the demonstrations' cuts), adding cuts, the norm refresh,
the prune, the freeze of converged members, the restarts, and what lies outside them (set-up and results). Each
part's ratio says how well it scales with the batch: a part whose ratio is below the target holds the whole ratio
down, however fast the others are.

The parts are timed by wrapping those module functions for the run (restored afterwards); the wrapper costs about
a microsecond a call, and a call is a whole segment of steps or a whole check, so it moves no part measurably.

Usage: python benchmarks/bench_batch_split.py [--sizes 64 256] [--repeats 3] [--out FILE]
One intra-op thread; batched and one by one alternate ``repeats`` times, each part's seconds are the medians.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robrel_torch import FeasibleSet  # noqa: E402
from robrel_torch.io import read_bundle  # noqa: E402
from robrel_torch.io.generated_bundle import write_many_audits  # noqa: E402
from robrel_torch.solvers import pdsm_adaptive  # noqa: E402
from robrel_torch.solvers.pdsm import PDSMConfig  # noqa: E402
from robrel_torch.solvers.table import solve_bounds  # noqa: E402

#: The parts of the adaptive schedule, by the function that does each.
PARTS = {"steps": "_steps", "check": "_check", "cut adds": "_add_cuts", "norm refresh": "_refresh_norms",
         "prune": "_prune_cuts", "freeze": "_freeze", "restart": "_restart", "dual-ball test": "_segment_radius",
         "start": "_cold_start", "problem set-up": "_setup"}


@contextlib.contextmanager
def timed_parts(seconds: dict[str, float], member_steps: list[int]):
    """Wrap the functions of :data:`PARTS` to add their time to ``seconds``; ``member_steps[0]`` counts the steps
    taken times the problems taking them. The originals are back on exit, even after an error."""
    originals = {name: getattr(pdsm_adaptive, fn) for name, fn in PARTS.items()}

    def wrap(name, fn):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                seconds[name] = seconds.get(name, 0.0) + time.perf_counter() - t0
                if name == "steps":  # _steps(pb, st, eta, radius, n, record)
                    member_steps[0] += args[0].N * args[4]
        return timed

    try:
        for name, fn in originals.items():
            setattr(pdsm_adaptive, PARTS[name], wrap(name, fn))
        yield
    finally:
        for name, fn in originals.items():
            setattr(pdsm_adaptive, PARTS[name], fn)


def run_split(sets: list, c, batched: bool) -> dict:
    """One solve of ``sets`` (batched, or one by one): seconds by part, the whole, and the member steps."""
    config = PDSMConfig(history=False)
    seconds: dict[str, float] = {}
    member_steps = [0]
    with timed_parts(seconds, member_steps):
        t0 = time.perf_counter()
        if batched:
            solve_bounds(FeasibleSet.stack(sets), c, method="pdsm", config=config)
        else:
            for fs in sets:
                solve_bounds(fs, c, method="pdsm", config=config)
        total = time.perf_counter() - t0
    seconds["other"] = total - sum(seconds.values())
    return {"total": total, "parts": seconds, "member_steps": member_steps[0]}


def solver_split(n: int, repeats: int, work: Path) -> dict:
    """Batched and one by one, ``repeats`` times in turn, on ``n`` generated audits: the median seconds of each part
    and of the whole, their ratios (one by one / batched) and each part's share of each run."""
    bundle = read_bundle(write_many_audits(work / f"split{n}", n, seed=0))
    sets = list(bundle.audits.values())
    solve_bounds(sets[0], bundle.c, method="pdsm", config=PDSMConfig(history=False))  # warm-up
    runs: dict[str, list[dict]] = {"batched": [], "one_by_one": []}
    for _ in range(repeats):
        runs["batched"].append(run_split(sets, bundle.c, True))
        runs["one_by_one"].append(run_split(sets, bundle.c, False))
    med = {k: _medians(v) for k, v in runs.items()}
    parts = {}
    for name in [*PARTS, "other"]:
        b, one = med["batched"]["parts"].get(name, 0.0), med["one_by_one"]["parts"].get(name, 0.0)
        parts[name] = {"batched_seconds": b, "one_by_one_seconds": one, "ratio": one / b if b > 0 else None,
                       "batched_share": b / med["batched"]["total"], "one_by_one_share": one / med["one_by_one"]["total"]}
    ratios = sorted(o["total"] / b["total"] for b, o in zip(runs["batched"], runs["one_by_one"]))
    return {"audits": n, "repeats": repeats, "batched_seconds": med["batched"]["total"],
            "one_by_one_seconds": med["one_by_one"]["total"], "ratio": statistics.median(ratios),
            "ratio_range": [ratios[0], ratios[-1]], "parts": parts,
            "member_steps_batched": runs["batched"][0]["member_steps"],
            "member_steps_one_by_one": runs["one_by_one"][0]["member_steps"]}


def _medians(runs: list[dict]) -> dict:
    names = {k for r in runs for k in r["parts"]}
    return {"total": statistics.median(r["total"] for r in runs),
            "parts": {k: statistics.median(r["parts"].get(k, 0.0) for r in runs) for k in names}}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=[64, 256])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_batch_split.json"))
    args = ap.parse_args()
    if args.repeats < 1 or any(n < 1 for n in args.sizes):
        ap.error("--repeats and every --sizes entry must be >= 1")
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    with tempfile.TemporaryDirectory(prefix="bench_batch_split_") as tmp:
        rows = [solver_split(n, args.repeats, Path(tmp)) for n in args.sizes]
    for r in rows:
        print(f"{r['audits']} audits: batched {r['batched_seconds']:.3f} s, one by one {r['one_by_one_seconds']:.3f} s, "
              f"ratio {r['ratio']:.1f}x [{r['ratio_range'][0]:.1f}, {r['ratio_range'][1]:.1f}]; member steps "
              f"{r['member_steps_batched']} / {r['member_steps_one_by_one']}")
        print(f"  {'part':>15} {'batched s':>10} {'share':>6} {'one-by-one s':>13} {'share':>6} {'ratio':>7}")
        for name, p in r["parts"].items():
            ratio = "-" if p["ratio"] is None else f"{p['ratio']:.1f}x"
            print(f"  {name:>15} {p['batched_seconds']:>10.3f} {p['batched_share']:>6.0%} "
                  f"{p['one_by_one_seconds']:>13.3f} {p['one_by_one_share']:>6.0%} {ratio:>7}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"torch": torch.__version__, "machine": platform.processor() or platform.machine(),
                               "cpus": os.cpu_count(), "load_average": os.getloadavg(), "threads": 1,
                               "splits": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
