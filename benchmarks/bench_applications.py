"""The batched solves of the applications: reward deployment (2k bound problems as one batch) and active query
ranking (2 + 4 problems per candidate as two batches, PDSM warm-started or cold), each against a Python loop over
the same problems measured in the same run.

Reward deployment (k = 8 features, 60 comparisons, one demonstration): ``deploy_reward`` with PDSM (one batched
solve of the k coordinate problems, both senses) vs a
loop of k ``solve_bounds`` calls (one per coordinate), and the LP (2k LPs either way).  Query ranking:
``rank_queries`` with PDSM, the answers' batch warm-started from the current solve or cold, and the loop of one
PDSM audit per candidate answer (what the ranking replaces), on feature rewards (k = 8) and tabular ones
(k = 180); gains compared with the exact LP's.  One thread.

    python benchmarks/bench_applications.py [--features 8] [--pool 32]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import warnings
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robrel_torch import PDSMConfig, TrajectoryComparisons
from robrel_torch.solvers.table import solve_bounds
from robrel_torch.auditing.active_queries import rank_queries, with_answer  # noqa: E402
from robrel_torch.auditing.pipeline import audit_objective  # noqa: E402
from robrel_torch.auditing.reward_deployment import coordinate_objectives, deploy_reward  # noqa: E402
from robrel_torch.solvers.pdsm import pdsm_solve  # noqa: E402
from robrel_torch.testing import random_policy, random_problem, sample_trajectories  # noqa: E402


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def deployment(k: int, S: int, A: int, H: int) -> dict:
    pr = random_problem(S, A, H, seed=0, demonstrations=1, trajectory_comparisons=60, policy_comparisons=2,
                        features=k, slack=0.02)  # tight enough that every range is inside the box
    fs, cfg = pr.feasible_set, PDSMConfig(warn=False)
    deploy_reward(fs, method="pdsm", config=PDSMConfig(iterations=100, warn=False))  # warm-up
    dep, t_batch = timed(lambda: deploy_reward(fs, method="pdsm", config=cfg))
    C = coordinate_objectives(fs.space)
    loop, t_loop = timed(lambda: [solve_bounds(fs, C[i], method="pdsm", config=cfg) for i in range(k)])
    exact, t_lp = timed(lambda: deploy_reward(fs, method="lp"))
    lo = torch.stack([r[0].value for r in loop])
    hi = torch.stack([r[1].value for r in loop])
    return {"shape": [H, S, A], "k": k, "pdsm_batched_seconds": t_batch, "pdsm_loop_seconds": t_loop,
            "lp_seconds": t_lp, "speedup_batched_vs_loop": t_loop / t_batch,
            "pdsm_batched_iterations": dep.lower_result.iterations,
            "max_abs_error_batched_vs_lp": float(torch.maximum((dep.lower - exact.lower).abs(),
                                                               (dep.upper - exact.upper).abs()).max()),
            "max_abs_error_loop_vs_lp": float(torch.maximum((lo - exact.lower).abs(), (hi - exact.upper).abs()).max())}


def ranking(n: int, S: int, A: int, H: int, k: int | None, m: int = 6, slack: float = 0.1) -> dict:
    pr = random_problem(S, A, H, seed=1, demonstrations=1, trajectory_comparisons=m, policy_comparisons=1,
                        features=k, slack=slack)
    fs, c, cfg = pr.feasible_set, pr.c, PDSMConfig(warn=False)
    g = torch.Generator().manual_seed(2)
    st, ac = sample_trajectories(pr.mdp, random_policy(S, A, H, generator=g), 2 * n, generator=g)
    pool = TrajectoryComparisons(st[:n], ac[:n], st[n:], ac[n:], torch.zeros(n, dtype=torch.float64))
    (cur, state), t_cur = timed(lambda: pdsm_solve(fs, c, cfg))
    warm, t_warm = timed(lambda: rank_queries(fs, c, pool, method="pdsm", config=cfg, current=cur, state=state,
                                              warm_start=True))
    cold, t_cold = timed(lambda: rank_queries(fs, c, pool, method="pdsm", config=cfg, current=cur, state=state))
    exact, t_lp = timed(lambda: rank_queries(fs, c, pool, method="lp"))

    def loop():  # one PDSM audit per answer, for the answers the ranking solved (possible, not implied)
        todo = (exact.answer_possible & ~exact.answer_implied).nonzero().tolist()
        return [audit_objective(with_answer(fs, pool, j, col == 0), c, method="pdsm", config=cfg,
                                feasibility="skip") for j, col in todo]

    _, t_loop = timed(loop)
    return {"shape": [H, S, A], "k": fs.space.dim, "pool": n, "answers_solved": exact.solved,
            "current_iterations": cur[0].iterations, "current_solve_seconds": t_cur,
            "warm_seconds": t_warm, "cold_seconds": t_cold, "loop_seconds": t_loop, "lp_seconds": t_lp,
            "speedup_cold_vs_loop": t_loop / t_cold, "speedup_warm_vs_cold": t_cold / t_warm,
            "max_abs_gain_error_warm_vs_lp": float((warm.gains - exact.gains).abs().max()),
            "max_abs_gain_error_cold_vs_lp": float((cold.gains - exact.gains).abs().max()),
            "same_top_query_warm_lp": int(warm.order[0]) == int(exact.order[0])}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--features", type=int, default=8)
    ap.add_argument("--pool", type=int, default=32)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "applications.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    dep = deployment(args.features, S=10, A=3, H=6)
    print(f"reward deployment, k = {dep['k']}, (H, S, A) = {tuple(dep['shape'])}: PDSM batched "
          f"{dep['pdsm_batched_seconds']:.2f} s, loop {dep['pdsm_loop_seconds']:.2f} s "
          f"(x{dep['speedup_batched_vs_loop']:.1f}), LP {dep['lp_seconds']:.2f} s; max error vs LP: batched "
          f"{dep['max_abs_error_batched_vs_lp']:.2g}, loop {dep['max_abs_error_loop_vs_lp']:.2g}")
    rows = []
    for what, n, kw in (("features", args.pool, {"k": args.features}),
                        ("tabular", 12, {"k": None, "m": 20, "slack": 0.05})):
        rk = ranking(n, S=10, A=3, H=6, **kw)
        rows.append(rk)
        print(f"query ranking, {what} (k = {rk['k']}), {rk['pool']} candidates ({rk['answers_solved']} answers "
              f"solved; current solve {rk['current_iterations']} iterations): PDSM warm {rk['warm_seconds']:.2f} s, "
              f"cold {rk['cold_seconds']:.2f} s (x{rk['speedup_warm_vs_cold']:.2f}), loop {rk['loop_seconds']:.2f} s "
              f"(x{rk['speedup_cold_vs_loop']:.1f} for cold), LP {rk['lp_seconds']:.2f} s; max gain error vs LP: warm "
              f"{rk['max_abs_gain_error_warm_vs_lp']:.2g}, cold {rk['max_abs_gain_error_cold_vs_lp']:.2g}; same top "
              f"query: {rk['same_top_query_warm_lp']}", flush=True)
    out = {"torch": torch.__version__, "machine": platform.machine(), "threads": 1, "deployment": dep, "ranking": rows}
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
