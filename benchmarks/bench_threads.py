"""The road audit under contention: the thread count audit() chooses against 2 intra-op threads.

    python benchmarks/bench_threads.py [--repeats 2] [--limit 20] [--quick]

The road example (H = 5, 12 states, 3 actions, 3 features) is audited with the paper's settings
(PDSM, fixed step 0.01, K = 1200; ``audits/road_paper_settings.toml``) and with the default
(adaptive PDSM), each first on an otherwise idle machine, then with a busy-loop process on every
core (``os.cpu_count()`` of them, ``while True: pass``), as when other work shares the machine.
Each case runs with ``threads=None`` (the default: :func:`~robrel_torch.auditing.threads.choose_threads`
gives 1 here) and ``threads=2``.  A run longer than ``--limit`` seconds is stopped by the progress
callback and its time extrapolated to the full run (marked ``>``).  Prints medians and the ratio
"2 threads / default", measured in this run; writes benchmarks/results/threads.json.
The sweep at the end (no busy loops) gives, on growing random problems, the elements an iteration reads,
the default thread count of 16 and the seconds per iteration with 1 and 2 threads.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from robrel_torch.auditing.pipeline import audit_objective  # noqa: E402
from robrel_torch.auditing.threads import THREAD_WORK, choose_threads, iteration_work  # noqa: E402
from robrel_torch.io import read_bundle  # noqa: E402
from robrel_torch.io.examples import example_bundle  # noqa: E402
from robrel_torch.solvers.pdsm import PDSMConfig  # noqa: E402
from robrel_torch.testing import random_problem  # noqa: E402

SETTINGS = {"paper": PDSMConfig.paper(iterations=1200, step_size=0.01), "default": PDSMConfig()}


class _Stopper:
    """Stops a solve after ``limit`` seconds (the callback's True); remembers how far it got."""

    def __init__(self, limit: float) -> None:
        self.limit, self.t0, self.stopped_at, self.total = limit, time.perf_counter(), None, None

    def __call__(self, progress) -> bool:
        if time.perf_counter() - self.t0 > self.limit:
            self.stopped_at, self.total = progress.iteration, progress.max_iterations
            return True
        return False


def _one_run(fs, c, config: PDSMConfig, threads: int | None, limit: float) -> tuple[float, bool]:
    """Seconds of one audit (extrapolated to the full run when stopped) and whether it was stopped."""
    stop = _Stopper(limit)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        audit_objective(fs, c, method="pdsm", config=config, feasibility="skip", threads=threads, callback=stop)
    seconds = time.perf_counter() - t0
    if stop.stopped_at:
        return seconds * stop.total / stop.stopped_at, True
    return seconds, False


def _busy_loops(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        p.wait(timeout=10)


def _case(fs, c, name: str, contention: bool, repeats: int, limit: float) -> dict:
    out = {"settings": name, "contention": contention}
    for label, threads in (("default", None), ("two", 2)):
        runs = [_one_run(fs, c, SETTINGS[name], threads, limit) for _ in range(repeats)]
        out[label] = {"median_s": statistics.median(s for s, _ in runs), "max_s": max(s for s, _ in runs),
                      "stopped": sum(st for _, st in runs), "runs_s": [round(s, 3) for s, _ in runs]}
    out["ratio_two_over_default"] = out["two"]["median_s"] / out["default"]["median_s"]
    mark = lambda r: (">" if r["stopped"] else "") + f"{r['median_s']:.3g} s"  # noqa: E731
    print(f"{name:>8} {'busy cores' if contention else 'idle':>10}  default ({choose_threads(fs)} thread) "
          f"{mark(out['default']):>10}  2 threads {mark(out['two']):>10}  ratio {out['ratio_two_over_default']:.2f}",
          flush=True)
    return out


def _per_iteration(fs, c, threads: int, iterations: int = 20) -> float:
    """Seconds per iteration of the paper's PDSM (no stopping rule: a fixed amount of work), best of 2."""
    config = PDSMConfig(iterations=iterations, schedule="paper", step_size=0.01, warn=False)
    best = float("inf")
    for _ in range(2):
        t0 = time.perf_counter()
        audit_objective(fs, c, method="pdsm", config=config, feasibility="skip", threads=threads)
        best = min(best, time.perf_counter() - t0)
    return best / iterations


def _work_sweep() -> list[dict]:
    """Per growing random problem (no busy loops): ``iteration_work``, the default thread count (of up to 16)
    and the seconds per iteration with 1 and 2 threads."""
    rows = []
    before = torch.get_num_threads()
    try:
        for S, A, H in ((12, 3, 5), (50, 4, 10), (100, 5, 20), (200, 5, 20)):
            pr = random_problem(S, A, H, seed=0, demonstrations=2, trajectory_comparisons=50, policy_comparisons=10)
            fs, c = pr.feasible_set, pr.d_pi1 - pr.d_pi2
            torch.set_num_threads(16)
            row = {"shape": [H, S, A], "work": iteration_work(fs), "threads": choose_threads(fs)}
            torch.set_num_threads(2)
            row.update({f"s_per_iteration_{t}": _per_iteration(fs, c, t) for t in (1, 2)})
            rows.append(row)
            print(f"  (H, S, A) = ({H}, {S}, {A}): {row['work']:.3g} elements per iteration -> {row['threads']} "
                  f"thread(s) of 16; 1 thread {row['s_per_iteration_1'] * 1e3:.3g} ms/iteration, 2 threads "
                  f"{row['s_per_iteration_2'] * 1e3:.3g} ms ({row['s_per_iteration_2'] / row['s_per_iteration_1']:.2f}x)",
                  flush=True)
    finally:
        torch.set_num_threads(before)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--limit", type=float, default=20.0, help="seconds after which a run is stopped")
    ap.add_argument("--quick", action="store_true", help="the paper's settings under contention only")
    args = ap.parse_args()
    torch.set_num_threads(max(2, torch.get_num_threads()))  # the caller's setting: at least 2 to choose from
    bundle = read_bundle(example_bundle("road"))
    fs = bundle.audits["default"]
    c = bundle.c
    print(f"road: {iteration_work(fs)} elements per iteration; default threads {choose_threads(fs)} "
          f"(THREAD_WORK = {THREAD_WORK}); {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}")
    cases = []
    for contention in ((True,) if args.quick else (False, True)):
        procs = _busy_loops(os.cpu_count() or 1) if contention else []
        try:
            for name in (("paper",) if args.quick else ("paper", "default")):
                cases.append(_case(fs, c, name, contention, args.repeats, args.limit))
        finally:
            _stop(procs)
    sweep = _work_sweep()
    result = {"machine": platform.processor() or platform.machine(), "cores": os.cpu_count(),
              "thread_work": THREAD_WORK, "cases": cases, "work_sweep": sweep}
    out = ROOT / "benchmarks" / "results" / "threads.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
