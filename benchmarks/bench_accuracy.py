"""Accuracy of PDSM against the exact LP on the core issue's random problem families.

    python benchmarks/bench_accuracy.py [--quick] [--check-every N] [--out FILE]

For each (S, A, H) and reward kind (tabular, 3 features) it draws seeded random feasible
problems (2 demonstrations, 50 trajectory comparisons, 10 policy comparisons), solves m and
M with the exact LP (scipy HiGHS), the default PDSM, and the paper's fixed step
(alpha = 0.01, K = 2000), and prints the error in units of H, the reported maximum
violation, iterations and seconds.  ``--check-every N`` runs the default PDSM with that check interval
(``PDSMConfig.check_every``).  Every ratio is measured in this run, one thread.
Writes ``--out`` (default benchmarks/results/accuracy.json).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path

import torch

from robrel_torch import PDSMConfig
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.solvers.pdsm import pdsm_bounds
from robrel_torch.testing import random_problem


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller families, one seed")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--check-every", type=int, default=PDSMConfig().check_every)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "accuracy.json"))
    args = ap.parse_args()
    if args.check_every < 1 or args.seeds < 1:
        ap.error("--check-every and --seeds must be >= 1")
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    sizes = [(12, 3, 5), (30, 4, 8), (50, 4, 10)] if not args.quick else [(12, 3, 5)]
    seeds = range(1 if args.quick else args.seeds)
    rows = []
    print(f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, threads 1")
    print(f"{'S,A,H':<10} {'reward':<8} {'solver':<14} {'err/H':>8} {'viol/H':>8} {'iters':>6} {'sec':>7} {'LP sec':>7}")
    for S, A, H in sizes:
        for feats in (None, 3):
            for seed in seeds:
                pr = random_problem(S, A, H, seed=seed, demonstrations=2, trajectory_comparisons=50,
                                    policy_comparisons=10, features=feats)
                fs, c = pr.feasible_set, pr.c
                t0 = time.perf_counter()
                lo, hi = lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
                t_lp = time.perf_counter() - t0
                configs = (("pdsm default", PDSMConfig(check_every=args.check_every)),
                           ("paper K=2000", PDSMConfig.paper(iterations=2000)))
                for name, cfg in configs:
                    t0 = time.perf_counter()
                    rm, rM = pdsm_bounds(fs, c, cfg)
                    sec = time.perf_counter() - t0
                    err = max(abs(float(rm.value - lo.value)), abs(float(rM.value - hi.value))) / H
                    vio = max(float(rm.max_violation), float(rM.max_violation)) / H
                    row = dict(S=S, A=A, H=H, reward="tabular" if feats is None else f"{feats} feat", seed=seed,
                               solver=name, err_over_H=err, violation_over_H=vio, iterations=rm.iterations,
                               seconds=sec, lp_seconds=t_lp, m_lp=float(lo.value), M_lp=float(hi.value),
                               m=float(rm.value), M=float(rM.value), status=rm.status)
                    rows.append(row)
                    print(f"{f'{S},{A},{H}':<10} {row['reward']:<8} {name:<14} {err:>8.4f} {vio:>8.4f} "
                          f"{rm.iterations:>6} {sec:>7.2f} {t_lp:>7.2f}", flush=True)
    out = Path(args.out)
    out.write_text(json.dumps({"machine": platform.platform(), "threads": 1, "check_every": args.check_every,
                               "rows": rows}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
