"""PDSM's check interval across problem families: iterations, time and error against the exact LP.

    python benchmarks/bench_pdsm_checks.py [--sizes "20,3,8;50,4,10"] [--checks 100 50 32 20]
        [--families optimal,tight,...] [--bundle 256] [--out benchmarks/results/pdsm_checks.json]

The adaptive PDSM schedule adds the violated cuts, tests the stopping rule and restarts at every check
(``PDSMConfig.check_every``).  For each family of :mod:`robrel_torch.testing.families` and size
``(S, A, H)`` this solves both bounds with every interval in ``--checks`` (the default config otherwise) and
the exact LP (HiGHS) once, and prints per interval the iterations, seconds, error and status.  The summary
gives, per interval, the families converged and the median and worst ratio of its time to the first
interval's (the baseline, measured in the same run).  ``--bundle N`` adds the small audits of issue #19
(``write_many_audits``: S = 6, A = 3, H = 5) solved as one batch: batch seconds and member iterations.
One thread.  Writes ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import torch

from robrel_torch.model.feasible_set import FeasibleSet
from robrel_torch.solvers.pdsm import PDSMConfig
from robrel_torch.solvers.table import solve_bounds
from robrel_torch.testing.families import FAMILIES, family_problem

ROOT = Path(__file__).resolve().parents[1]


def _sizes(text: str) -> list[tuple[int, int, int]]:
    out = []
    for part in text.split(";"):
        S, A, H = (int(x) for x in part.split(","))
        if min(S, A, H) < 1:
            raise ValueError(f"sizes must be positive, got {part!r}")
        out.append((S, A, H))
    return out


def _pdsm_row(fs: FeasibleSet, c: torch.Tensor, check_every: int, ref: tuple[float, float]) -> dict:
    cfg = PDSMConfig(history=False, check_every=check_every, warn=False)
    t0 = time.perf_counter()
    lo, hi = solve_bounds(fs, c, method="pdsm", config=cfg)
    seconds = time.perf_counter() - t0
    return dict(check_every=check_every, seconds=seconds, iterations=max(lo.iterations, hi.iterations),
                error=max(abs(float(lo.value) - ref[0]), abs(float(hi.value) - ref[1])),
                converged=lo.status == "converged" and hi.status == "converged")


def family_rows(sizes: list[tuple[int, int, int]], families: list[str], checks: list[int], seed: int) -> list[dict]:
    rows = []
    for S, A, H in sizes:
        for name in families:
            pr = family_problem(name, S, A, H, seed=seed)
            fs, c = pr.feasible_set, pr.c
            lo, hi = solve_bounds(fs, c, method="lp")
            ref = (float(lo.value), float(hi.value))
            for ce in checks:
                row = dict(size=[S, A, H], family=name, **_pdsm_row(fs, c, ce, ref))
                rows.append(row)
                print(f"({S}, {A}, {H}) {name:>15} every {ce:>4}: {row['iterations']:>6} it {row['seconds']:>7.2f} s "
                      f"error {row['error']:.1e} {'converged' if row['converged'] else 'NOT converged'}", flush=True)
    return rows


def bundle_rows(n: int, checks: list[int]) -> list[dict]:
    from robrel_torch.io import read_bundle
    from robrel_torch.io.generated_bundle import write_many_audits

    with tempfile.TemporaryDirectory() as work:
        bundle = read_bundle(write_many_audits(Path(work) / "bundle", n, seed=0))
    stacked = FeasibleSet.stack(list(bundle.audits.values()))
    rows = []
    for ce in checks:
        cfg = PDSMConfig(history=False, check_every=ce, warn=False)
        solve_bounds(stacked, bundle.c, method="pdsm", config=cfg)  # warm-up
        t0 = time.perf_counter()
        lo, hi = solve_bounds(stacked, bundle.c, method="pdsm", config=cfg)
        seconds = time.perf_counter() - t0
        member = int(lo.member_iterations.sum() + hi.member_iterations.sum())
        rows.append(dict(audits=n, check_every=ce, seconds=seconds, batch_iterations=lo.iterations,
                         member_iterations=member))
        print(f"bundle of {n} audits, every {ce:>4}: {seconds:.2f} s, {lo.iterations} batch iterations, "
              f"{member} member iterations", flush=True)
    return rows


def summary(rows: list[dict], checks: list[int]) -> list[dict]:
    """Per interval: families converged, median and worst time ratio to the first interval's (same problem)."""
    base = {(tuple(r["size"]), r["family"]): r["seconds"] for r in rows if r["check_every"] == checks[0]}
    out = []
    for ce in checks:
        mine = [r for r in rows if r["check_every"] == ce]
        ratios = [r["seconds"] / base[(tuple(r["size"]), r["family"])] for r in mine]
        out.append(dict(check_every=ce, converged=sum(r["converged"] for r in mine), problems=len(mine),
                        median_time_ratio=statistics.median(ratios), worst_time_ratio=max(ratios),
                        worst_error=max(r["error"] for r in mine), total_seconds=sum(r["seconds"] for r in mine)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="20,3,8;50,4,10")
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--checks", type=int, nargs="+", default=[100, 50, 32, 20])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bundle", type=int, default=256, help="audits of the #19 bundle (0: none)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "pdsm_checks.json"))
    args = ap.parse_args()
    try:
        sizes = _sizes(args.sizes)
    except ValueError as exc:
        ap.error(f"--sizes: {exc}")
    families = [f for f in args.families.split(",") if f]
    unknown = [f for f in families if f not in FAMILIES]
    if unknown or min(args.checks) < 1 or args.bundle < 0:
        ap.error(f"families must be among {tuple(FAMILIES)}, --checks >= 1, --bundle >= 0")
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    rows = family_rows(sizes, families, args.checks, args.seed)
    table = summary(rows, args.checks)
    for s in table:
        print(f"every {s['check_every']:>4}: {s['converged']}/{s['problems']} converged, time vs every "
              f"{args.checks[0]}: median {s['median_time_ratio']:.2f}, worst {s['worst_time_ratio']:.2f}; "
              f"worst error {s['worst_error']:.1e}; {s['total_seconds']:.1f} s in all")
    bundle = bundle_rows(args.bundle, args.checks) if args.bundle else []
    Path(args.out).write_text(json.dumps(dict(threads=1, torch=torch.__version__, rows=rows, summary=table,
                                              bundle=bundle), indent=1))


if __name__ == "__main__":
    main()
