"""Batch audits that scale (issue 19): per-audit stopping, and the command on a dask cluster.

Part 1, solver time to convergence: ``n`` audits of a generated bundle (S=6, A=3, H=5; each audit its own
4-10 trajectory comparisons plus the bundle's 2 shared demonstrations and 2 policy comparisons,
:func:`robrel_torch.io.generated_bundle.write_many_audits`) solved as one batch (``FeasibleSet.stack``,
each member frozen when it meets the stopping rule) vs one by one, default settings, both in this run;
the ratio batched / one-by-one is the target (<= 0.1 at 64 audits, >= 20x at 256).

Part 2, the command: ``robrel audit BUNDLE`` on 1,000 generated audits in one process vs
``--scheduler local:2`` (wall time of the whole command, cluster start included; audits per second),
and the largest difference of m, M between the two reports.

Usage: python benchmarks/bench_batch_scale.py [--sizes 64 256] [--methods pdsm pdhg] [--audits 1000]
       [--command-methods pdsm lp] [--repeats 3] [--no-history]   (--audits 0: part 1 only)
One intra-op thread (torch.set_num_threads(1)); the machine's load is what it is: compare ratios, not seconds.
The JSON is written after part 1 and again after part 2, so a failure in part 2 keeps part 1's results.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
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
from robrel_torch.solvers.lp import lp_bounds  # noqa: E402
from robrel_torch.solvers.pdsm import PDSMConfig  # noqa: E402
from robrel_torch.solvers.table import solve_bounds  # noqa: E402


def solver_times(work: Path, n: int, method: str, repeats: int, history: bool = True) -> dict:
    """Batched vs one by one, to convergence, on ``n`` generated audits; errors against each other and the LP.

    The two are timed in turn ``repeats`` times (batch, loop, batch, loop, ...): the ratio reported is the
    median of the repeats' ratios, so a burst of load on this shared machine moves one repeat, not the figure.
    ``history=False``: PDSM keeps no trace in either (``PDSMConfig(history=False)``, as the batch audits of
    ``solve_audits`` run it); otherwise both run the default settings."""
    bundle = read_bundle(write_many_audits(work / f"solve{n}", n, seed=0))
    sets = list(bundle.audits.values())
    config = PDSMConfig(history=False) if method == "pdsm" and not history else None
    solve_bounds(sets[0], bundle.c, method=method, config=config)  # warm-up
    t_batch, t_loop = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        lo, hi = solve_bounds(FeasibleSet.stack(sets), bundle.c, method=method, config=config)
        t_batch.append(time.perf_counter() - t0)
        t0, alone, its = time.perf_counter(), [], []
        for fs in sets:
            a, b = solve_bounds(fs, bundle.c, method=method, config=config)
            alone.append((float(a.value), float(b.value)))
            its.append(int(a.member_iterations) + int(b.member_iterations))
        t_loop.append(time.perf_counter() - t0)
    ratios = sorted(b / a for b, a in zip(t_batch, t_loop))
    L, U = lp_bounds(FeasibleSet.stack(sets), bundle.c)
    diff = max(max(abs(x - float(lo.value[i])), abs(y - float(hi.value[i]))) for i, (x, y) in enumerate(alone))
    lp_err = float(torch.maximum((lo.value - L.value).abs(), (hi.value - U.value).abs()).max())
    batched_its = int(lo.member_iterations.sum() + hi.member_iterations.sum())
    ratio = ratios[len(ratios) // 2]
    return {"audits": n, "method": method, "history": history if method == "pdsm" else None, "repeats": repeats,
            "batched_seconds": min(t_batch),
            "one_by_one_seconds": min(t_loop), "batched_seconds_all": t_batch, "one_by_one_seconds_all": t_loop,
            "ratio": ratio, "ratio_range": [ratios[0], ratios[-1]], "speedup": 1 / ratio,
            "batch_iterations": lo.iterations,
            "member_iterations_batched": batched_its, "member_iterations_one_by_one": sum(its),
            "max_abs_diff_batched_vs_alone": diff, "max_abs_error_vs_lp": lp_err, "status": str(lo.status)}


def command_times(work: Path, n: int, method: str, scheduler: str) -> dict:
    """``robrel audit`` wall time on ``n`` generated audits, one process vs ``--scheduler``."""
    path = work / f"cmd{n}"
    if not path.exists():
        write_many_audits(path, n, seed=1)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    out = {}
    for label, extra in (("one_process", []), ("scheduler", ["--scheduler", scheduler])):
        report = work / f"{method}-{label}.json"
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "robrel_torch", "audit", str(path), "--method", method, "--json",
                        str(report), "--quiet", *extra], check=True, env=env, stdout=subprocess.DEVNULL)
        out[label] = time.perf_counter() - t0
    a = json.loads((work / f"{method}-one_process.json").read_text())["audits"]
    b = json.loads((work / f"{method}-scheduler.json").read_text())["audits"]
    diff = max(max(abs(x["m"] - y["m"]), abs(x["M"] - y["M"])) for x, y in zip(a, b))
    return {"audits": n, "method": method, "scheduler": scheduler, "one_process_seconds": out["one_process"],
            "scheduler_seconds": out["scheduler"], "one_process_audits_per_second": n / out["one_process"],
            "scheduler_audits_per_second": n / out["scheduler"], "max_abs_diff_m_M": diff}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=[64, 256])
    ap.add_argument("--methods", nargs="*", default=["pdsm", "pdhg"])
    ap.add_argument("--audits", type=int, default=1000, help="audits of part 2's bundle; 0 skips part 2")
    ap.add_argument("--command-methods", nargs="*", default=["pdsm", "lp"])
    ap.add_argument("--repeats", type=int, default=3, help="batch / one-by-one timings taken in turn (median ratio)")
    ap.add_argument("--scheduler", default="local:2")
    ap.add_argument("--no-history", action="store_true", help="PDSM without its trace in both (as solve_audits runs it)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_batch_scale.json"))
    args = ap.parse_args()
    if args.audits < 0 or any(n < 1 for n in args.sizes):
        ap.error("--audits must be >= 0 (0: no command part) and every --sizes entry >= 1")
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    work = Path(tempfile.mkdtemp(prefix="bench_batch_scale_"))
    out = Path(args.out)
    try:
        solves = [solver_times(work, n, m, args.repeats, not args.no_history) for m in args.methods for n in args.sizes]
        write_results(out, solves, [])  # kept should the command part fail
        commands = [command_times(work, args.audits, m, args.scheduler) for m in args.command_methods
                    if args.audits]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print("to convergence, S=6 A=3 H=5, 2 shared demonstrations + 2 policy comparisons, 4-10 comparisons/audit")
    print(f"batched and one by one timed in turn {args.repeats} times; ratio: the median, [min, max]; seconds: the min")
    print(f"{'method':>6} {'audits':>6} {'batched s':>10} {'one-by-one s':>13} {'ratio':>7} {'range':>13} "
          f"{'speedup':>8} {'member its b/1':>15} {'|b-1|':>9} {'|b-LP|':>9}")
    for r in solves:
        lo_r, hi_r = r["ratio_range"]
        print(f"{r['method']:>6} {r['audits']:>6} {r['batched_seconds']:>10.2f} {r['one_by_one_seconds']:>13.2f} "
              f"{r['ratio']:>7.3f} {f'[{lo_r:.3f}, {hi_r:.3f}]':>13} {r['speedup']:>8.1f} "
              f"{r['member_iterations_batched'] / r['member_iterations_one_by_one']:>15.3f} "
              f"{r['max_abs_diff_batched_vs_alone']:>9.1e} {r['max_abs_error_vs_lp']:>9.1e}")
    if commands:
        print(f"robrel audit, {args.audits} generated audits: one process vs --scheduler {args.scheduler} (wall, whole command)")
    for r in commands:
        print(f"{r['method']:>6}: {r['one_process_seconds']:.1f} s ({r['one_process_audits_per_second']:.0f} audits/s) "
              f"vs {r['scheduler_seconds']:.1f} s ({r['scheduler_audits_per_second']:.0f} audits/s); "
              f"max |m, M diff| {r['max_abs_diff_m_M']:.1e}")
    write_results(out, solves, commands)


def write_results(out: Path, solves: list[dict], commands: list[dict]) -> None:
    """The JSON of both parts (``commands`` empty until the command part has run)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"torch": torch.__version__, "machine": platform.processor() or platform.machine(),
                               "cpus": os.cpu_count(), "load_average": os.getloadavg(), "threads": 1,
                               "solver": solves, "command": commands}, indent=2) + "\n")


if __name__ == "__main__":
    main()
