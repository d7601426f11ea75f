"""Batch throughput: audits per second of one batched PDSM (FeasibleSet.stack) vs a Python loop.

Small problem: S=6, A=3, H=4, one shared demonstration, 5 trajectory comparisons per audit,
PDSM with the paper schedule and a fixed number of iterations (no early stop), so both ways
run exactly the same iterations.  Usage: python benchmarks/bench_batch.py [--iterations 300]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path

import torch

from robrel_torch import FeasibleSet, PDSMConfig, TrajectoryComparisons
from robrel_torch.solvers.table import solve_bounds
from robrel_torch.testing import random_policy, random_problem, sample_trajectories


def make_audits(n: int, S=6, A=3, H=4, m=5, seed=0):
    base = random_problem(S, A, H, seed=seed, demonstrations=1, trajectory_comparisons=0, policy_comparisons=0)
    g = torch.Generator().manual_seed(seed + 1)
    r_star = base.feasible_set.space.reward(base.theta_star)
    h = torch.arange(H)
    sets = []
    for _ in range(n):
        ps, pa, rs, ra, ts = [], [], [], [], []
        for _ in range(m):
            st, ac = sample_trajectories(base.mdp, random_policy(S, A, H, generator=g), 2, generator=g)
            G = r_star[h, st, ac].sum(-1)
            i, j = (0, 1) if G[0] >= G[1] else (1, 0)
            ps.append(st[i]); pa.append(ac[i]); rs.append(st[j]); ra.append(ac[j])
            ts.append(float(G[j] - G[i]) + 0.1 * float(torch.rand(1, generator=g)))
        tcs = TrajectoryComparisons(torch.stack(ps), torch.stack(pa), torch.stack(rs), torch.stack(ra),
                                    torch.tensor(ts, dtype=torch.float64))
        sets.append(base.feasible_set.with_feedback(trajectory_comparisons=tcs))
    return sets, base.c


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 256])
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_batch.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    cfg = PDSMConfig(iterations=args.iterations, schedule="paper", warn=False)
    rows = []
    for B in args.sizes:
        sets, c = make_audits(B)
        batch = FeasibleSet.stack(sets)
        cb = c.expand(B, *c.shape).contiguous()
        solve_bounds(FeasibleSet.stack(sets[:1]), cb[:1], method="pdsm", config=cfg)  # warm-up
        t0 = time.perf_counter()
        lo, hi = solve_bounds(batch, cb, method="pdsm", config=cfg)
        t_batch = time.perf_counter() - t0
        t0 = time.perf_counter()
        loop_vals = []
        for fs in sets:
            l1, h1 = solve_bounds(fs, c, method="pdsm", config=cfg)
            loop_vals.append((float(l1.value), float(h1.value)))
        t_loop = time.perf_counter() - t0
        diff = max(max(abs(a - float(lo.value[b])), abs(bb - float(hi.value[b]))) for b, (a, bb) in enumerate(loop_vals))
        rows.append({"batch_size": B, "iterations": args.iterations, "batched_seconds": t_batch,
                     "loop_seconds": t_loop, "batched_audits_per_second": B / t_batch,
                     "loop_audits_per_second": B / t_loop, "speedup": t_loop / t_batch,
                     "max_abs_difference_batched_vs_loop": diff})
    print(f"PDSM (paper schedule, {args.iterations} iterations), S=6 A=3 H=4, 1 demo + 5 comparisons/audit, 1 thread")
    print(f"{'batch':>6} {'batched audits/s':>17} {'loop audits/s':>14} {'speedup':>8} {'max |diff|':>11}")
    for r in rows:
        print(f"{r['batch_size']:>6} {r['batched_audits_per_second']:>17.1f} {r['loop_audits_per_second']:>14.1f} "
              f"{r['speedup']:>8.1f} {r['max_abs_difference_batched_vs_loop']:>11.2e}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"torch": torch.__version__, "machine": platform.processor() or platform.machine(),
                               "threads": 1, "results": rows}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
