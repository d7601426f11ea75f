"""Certified audits at scale (issue 20): the cost and the width of ``audit(certify=True)``, against the exact LP.

Every figure is measured in this run, one thread (``torch.set_num_threads(1)``); the exact LPs run in a
subprocess with a time limit (reported ``>limit``).  Sections:

1. the test families: random problems as ``tests/auditing/test_certificate.py`` draws them, certified with
   the first-order Slater point (PDSM on the slack problem) and PDSM / PDHG: how many certified intervals
   contain the exact LP's ``m`` and ``M`` (HiGHS' tolerance 1e-7), the widest interval in units of ``H``;
2. the scale family (``bench_scale.py``: 2 demonstrations, 50 trajectory and 10 policy comparisons, dense)
   at (12, 3, 5), (50, 4, 10), (100, 5, 20), PDHG: the uncertified audit (``feasibility="skip"``: the solve
   alone, and the default ``"auto"``), ``certify=True``, their ratio, the Slater point's time and slack, the
   certified widths over ``H``, containment of the exact LP's bounds and the exact LP's time; the exact
   Slater-slack LP (what ``certify=True`` solved before) where it fits the limit.

Usage: python benchmarks/bench_certify.py [--quick] [--lp-limit 300] [--family 60]
Writes ``--out`` (default benchmarks/results/certify.json).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import time
import warnings
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from robrel_torch import audit
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.auditing.slater_point import slater_point  # noqa: E402
from robrel_torch.testing import random_problem  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_scale import machine as scale_machine, run_code  # noqa: E402

FAMILY = dict(demonstrations=2, trajectory_comparisons=50, policy_comparisons=10)
#: Time limit of the exact Slater-slack LP (the former certificate's first step), up to S = 50.
SLATER_LP_LIMIT = 120


def machine() -> dict:
    """:func:`bench_scale.machine` plus the load average (certified and uncertified runs share the machine)."""
    return {**scale_machine(), "load_average": os.getloadavg()}


LP_CHILD = r"""
import json, sys, time, torch
torch.set_num_threads(1)
sys.path.insert(0, {root!r})
from robrel_torch.testing import random_problem
from robrel_torch.solvers.lp import lp_bound, slater_slack
pr = random_problem({S}, {A}, {H}, seed=0, **{family!r})
t = time.perf_counter()
if {what!r} == "bounds":
    m = float(lp_bound(pr.feasible_set, pr.c, "min").value)
    M = float(lp_bound(pr.feasible_set, pr.c, "max").value)
    out = {{"m": m, "M": M}}
else:
    out = {{"xi": slater_slack(pr.feasible_set).xi}}
out["seconds"] = time.perf_counter() - t
print(json.dumps(out))
"""


def run_lp(S, A, H, limit, what="bounds"):
    return run_code(LP_CHILD.format(root=str(ROOT), S=S, A=A, H=H, family=FAMILY, what=what), limit)


# ---------------------------------------------------------------------- 1. the test families
def family_problem(seed):
    rnd = random.Random(seed)
    return random_problem(rnd.randint(2, 5), rnd.randint(1, 3), rnd.randint(1, 4), seed=seed,
                          features=rnd.choice([None, 2, 3]), demonstrations=rnd.randint(0, 2),
                          trajectory_comparisons=rnd.randint(0, 6), policy_comparisons=rnd.randint(0, 2))


def bench_family(n):
    counts = {"audits": 0, "contained": 0, "at_most_0.01H": 0}
    widest = 0.0
    for seed in range(n):
        pr = family_problem(seed)
        fs = pr.feasible_set
        H = fs.space.shape[0]
        m, M = float(lp_bound(fs, pr.c, "min").value), float(lp_bound(fs, pr.c, "max").value)
        point = slater_point(fs, "pdsm")
        for method in ("pdsm", "pdhg"):
            ce = audit(fs, pr.d_pi1, pr.d_pi2, method=method, certify=True, slater=point).certificate
            tol = 1e-7 * (1 + abs(m) + abs(M))
            inside = (float(ce.m_lower) <= m + tol and float(ce.m_upper) >= m - tol
                      and float(ce.M_lower) <= M + tol and float(ce.M_upper) >= M - tol)
            width = float(ce.gap) / H
            counts["audits"] += 1
            counts["contained"] += int(inside)
            counts["at_most_0.01H"] += int(width <= 0.01)
            widest = max(widest, width)
    out = {**counts, "widest_over_H": widest}
    print(f"  [1] test families: {out}", flush=True)
    return out


# ---------------------------------------------------------------------- 2. the scale family
def timed(fn, reps):
    best, result = float("inf"), None
    for _ in range(reps):
        t = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t)
    return best, result


def bench_scale(sizes, limit, reps):
    rows = []
    for (S, A, H) in sizes:
        pr = random_problem(S, A, H, seed=0, **FAMILY)
        fs = pr.feasible_set
        run = lambda **kw: audit(fs, pr.d_pi1, pr.d_pi2, method="pdhg", **kw)  # noqa: E731
        r = max(1, reps if S < 100 else 1)
        t_skip, plain = timed(lambda: run(feasibility="skip"), r)
        t_cert, cert = timed(lambda: run(certify=True), r)
        t_auto, _ = timed(lambda: run(), 1)
        t_slater, point = timed(lambda: slater_point(fs), 1)
        lp = run_lp(S, A, H, limit)
        ce = cert.certificate
        row = {"S": S, "A": A, "H": H, "uncertified_skip_seconds": t_skip, "uncertified_auto_seconds": t_auto,
               "certified_seconds": t_cert, "ratio_vs_skip": t_cert / t_skip, "ratio_vs_auto": t_cert / t_auto,
               "uncertified_iterations": plain.min_result.iterations, "certified_iterations": cert.min_result.iterations,
               "certified_status": str(cert.min_result.status), "slater_seconds": t_slater,
               "slater_method": point.method, "slater_slack": float(point.slack),
               "m_width_over_H": float(ce.m_width) / H, "M_width_over_H": float(ce.M_width) / H,
               **{key: float(getattr(ce, key)) for key in ("m_lower", "m_upper", "M_lower", "M_upper")},
               "lp_limit": limit, "lp_seconds": None if lp is None else lp.get("seconds")}
        if lp is not None and "m" in lp:
            tol = 1e-7 * (1 + abs(lp["m"]) + abs(lp["M"]))
            row["contains_lp"] = bool(float(ce.m_lower) <= lp["m"] + tol and float(ce.m_upper) >= lp["m"] - tol
                                      and float(ce.M_lower) <= lp["M"] + tol and float(ce.M_upper) >= lp["M"] - tol)
            row["lp_over_certified"] = lp["seconds"] / t_cert
        if S <= 50:
            slack_lp = run_lp(S, A, H, min(limit, SLATER_LP_LIMIT), what="slack")
            row["exact_slater_lp_seconds"] = None if slack_lp is None else slack_lp.get("seconds")
            row["exact_slater_lp_limit"] = min(limit, SLATER_LP_LIMIT)
            if slack_lp is not None and "xi" in slack_lp:
                row["exact_slack"] = slack_lp["xi"]
        rows.append(row)
        lp_s = ">%ds" % limit if lp is None else "%.1fs" % lp.get("seconds", float("nan"))
        print(f"  [2] ({S}, {A}, {H}): uncertified {t_skip:.2f}s (auto {t_auto:.2f}s), certified {t_cert:.2f}s "
              f"= {row['ratio_vs_skip']:.2f}x ({row['ratio_vs_auto']:.2f}x auto); Slater {t_slater:.2f}s "
              f"({point.method}, slack {float(point.slack):.4g}); widths/H {row['m_width_over_H']:.4f}, "
              f"{row['M_width_over_H']:.4f}; LP {lp_s}, contains {row.get('contains_lp')}; "
              f"exact Slater LP {row.get('exact_slater_lp_seconds')}", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="skip (100, 5, 20), 20 family problems")
    ap.add_argument("--lp-limit", type=float, default=300.0)
    ap.add_argument("--family", type=int, default=60, help="problems of the test families")
    ap.add_argument("--reps", type=int, default=2, help="repetitions of each timing below S = 100 (the best)")
    ap.add_argument("--sizes", nargs="+", default=None, metavar="S,A,H",
                    help="the scale rows (default: 12,3,5 50,4,10 and, without --quick, 100,5,20)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "certify.json"),
                    help="the JSON results (default: the tracked benchmarks/results/certify.json)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    sizes = [(12, 3, 5), (50, 4, 10)] + ([] if args.quick else [(100, 5, 20)])
    if args.sizes:
        sizes = [tuple(int(v) for v in size.split(",")) for size in args.sizes]
    t0 = time.perf_counter()
    out = {"machine": machine(), "quick": args.quick,
           "family": bench_family(min(20, args.family) if args.quick else args.family),
           "scale": bench_scale(sizes, args.lp_limit, args.reps)}
    out["seconds"] = time.perf_counter() - t0
    out["machine"]["load_average_end"] = os.getloadavg()
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path} ({out['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
