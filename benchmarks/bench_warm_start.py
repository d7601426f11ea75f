"""Warm refresh of a RobustAuditor after one more comparison, against a cold solve of the same set.

    python benchmarks/bench_warm_start.py [--seeds 5]

For each seed: a random problem (10 states, 3 actions, H = 5, 1 demonstration and 20 trajectory
comparisons) is solved to convergence; one comparison consistent with the hidden
reward is added; the auditor refreshes warm (from its PDSM state) and a fresh auditor solves
cold. Both stop by the same rule; the table gives iterations, seconds and the error against
the exact LP. One thread. Writes ``--out`` (default benchmarks/results/warm_start.json).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from robrel_torch import Demonstration, TabularMDP, TrajectoryComparisons
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.training.auditor import RobustAuditor
from robrel_torch.testing import random_problem


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "warm_start.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    print(f"{'seed':>4} {'cold it':>8} {'warm it':>8} {'ratio':>6} {'cold s':>7} {'warm s':>7} {'cold err':>9} {'warm err':>9}")
    for seed in range(args.seeds):
        pr = random_problem(10, 3, 5, seed=seed, demonstrations=1, trajectory_comparisons=20, policy_comparisons=0)
        fs = pr.feasible_set
        H, S, A = fs.space.shape
        base = torch.arange(H) * S * A
        unflat = lambda idx: ((idx - base) // A, (idx - base) % A)  # noqa: E731
        ps, pa = unflat(fs.tc_preferred)
        rs, ra = unflat(fs.tc_rejected)
        demo = [Demonstration(TabularMDP(fs.demo_transitions[0], fs.demo_initial[0]), fs.demo_expert[0],
                              float(fs.demo_t[0]))]
        g = torch.Generator().manual_seed(1000 + seed)
        s = torch.randint(S, (2, H), generator=g)
        a = torch.randint(A, (2, H), generator=g)
        G = fs.space.reward(pr.theta_star)[torch.arange(H), s, a].sum(-1)
        i, j = (0, 1) if G[0] >= G[1] else (1, 0)
        new = TrajectoryComparisons(s[i:i + 1], a[i:i + 1], s[j:j + 1], a[j:j + 1], torch.tensor([float(G[j] - G[i])]))
        warm = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, demonstrations=demo,
                             trajectory_comparisons=TrajectoryComparisons(ps, pa, rs, ra, fs.tc_t))
        warm.refresh()
        warm.add_trajectory_comparisons(new)
        t0 = time.perf_counter(); wm, wM = warm.refresh(); t_warm = time.perf_counter() - t0
        it_warm = warm.last_iterations
        cold = RobustAuditor(fs.space, pr.d_pi1, pr.d_pi2, demonstrations=demo,
                             trajectory_comparisons=TrajectoryComparisons(ps, pa, rs, ra, fs.tc_t))
        cold.add_trajectory_comparisons(new)
        t0 = time.perf_counter(); cm, cM = cold.refresh(); t_cold = time.perf_counter() - t0
        full = cold.feasible_set
        lo, hi = float(lp_bound(full, pr.c, "min").value), float(lp_bound(full, pr.c, "max").value)
        row = dict(seed=seed, cold_iterations=cold.last_iterations, warm_iterations=it_warm,
                   ratio=cold.last_iterations / max(it_warm, 1), cold_seconds=t_cold, warm_seconds=t_warm,
                   cold_error=max(abs(float(cm) - lo), abs(float(cM) - hi)),
                   warm_error=max(abs(float(wm) - lo), abs(float(wM) - hi)))
        rows.append(row)
        print(f"{seed:>4} {row['cold_iterations']:>8} {row['warm_iterations']:>8} {row['ratio']:>6.1f} "
              f"{t_cold:>7.2f} {t_warm:>7.2f} {row['cold_error']:>9.4f} {row['warm_error']:>9.4f}")
    out = Path(args.out)
    out.write_text(json.dumps({"threads": 1, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
