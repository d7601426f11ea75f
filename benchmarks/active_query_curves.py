"""Active query selection (appendix E.2), the experiment of docs/active-queries.md: asking the top-ranked queries
against asking random ones.

Random problems (``random_problem``: 5 states, 3 actions, H = 4, 4 random features, one demonstration and two
trajectory comparisons consistent with a hidden target theta*); a pool of 30 candidate trajectory pairs (rollouts of
a random policy); an oracle answers each asked query with theta*.  "active" asks the candidate of largest worst-case
information gain (``rank_queries``, method "auto"), "random" a random order (5 orders per problem).  The
uninformativeness after each answer is the exact LP's, divided by the problem's initial one, then averaged over
the problems.  Writes ``--out`` (default ``benchmarks/results/active_queries.json``) and ``--figure`` (default
``docs/figures/active_queries.png``).

    python benchmarks/active_query_curves.py [--problems 10] [--rounds 10]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robrel_torch import SlaterWarning, TrajectoryComparisons  # noqa: E402
from robrel_torch.auditing.active_queries import rank_queries, true_answers, with_answer  # noqa: E402
from robrel_torch.auditing.pipeline import audit_objective  # noqa: E402
from robrel_torch.plots import plot_query_curves  # noqa: E402
from robrel_torch.testing import random_policy, random_problem, sample_trajectories  # noqa: E402


def problem(seed: int, n: int):
    pr = random_problem(5, 3, 4, seed=seed, demonstrations=1, trajectory_comparisons=2, policy_comparisons=0,
                        features=4)
    g = torch.Generator().manual_seed(1000 + seed)
    st, ac = sample_trajectories(pr.mdp, random_policy(5, 3, 4, generator=g), 2 * n, generator=g)
    pool = TrajectoryComparisons(st[:n], ac[:n], st[n:], ac[n:], torch.zeros(n, dtype=torch.float64))
    return pr, pool


def uninformativeness(fs, c) -> float:
    return float(audit_objective(fs, c, method="lp", feasibility="skip").uninformativeness)


def curve(pr, pool, order_of, rounds: int) -> list[float]:
    """I after 0..rounds answers; ``order_of(F, r)`` is the candidate asked at round r."""
    fs, c = pr.feasible_set, pr.c
    truth = true_answers(fs.space, pool, pr.theta_star)
    out = [uninformativeness(fs, c)]
    for r in range(rounds):
        j = order_of(fs, r)
        fs = with_answer(fs, pool, j, bool(truth[j]))
        out.append(uninformativeness(fs, c))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--pool", type=int, default=30)
    ap.add_argument("--orders", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "active_queries.json"),
                    help="the JSON results (default: the tracked benchmarks/results/active_queries.json)")
    ap.add_argument("--figure", default=str(ROOT / "docs" / "figures" / "active_queries.png"),
                    help="the PNG figure (default: the tracked docs/figures/active_queries.png)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore", SlaterWarning)
    active, random_mean, random_lo, random_hi, seconds = [], [], [], [], []
    for seed in range(args.problems):
        pr, pool = problem(seed, args.pool)
        t0 = time.perf_counter()
        a = curve(pr, pool, lambda F, r: int(rank_queries(F, pr.c, pool).top(1)[0]), args.rounds)
        seconds.append((time.perf_counter() - t0) / args.rounds)
        rs = []
        for o in range(args.orders):
            perm = torch.randperm(args.pool, generator=torch.Generator().manual_seed(o)).tolist()
            rs.append(curve(pr, pool, lambda F, r: perm[r], args.rounds))
        rs = torch.tensor(rs) / a[0]
        active.append([x / a[0] for x in a])
        random_mean.append(rs.mean(0).tolist())
        random_lo.append(rs.amin(0).tolist())
        random_hi.append(rs.amax(0).tolist())
        print(f"problem {seed}: I_0 = {a[0]:.4g}; active {active[-1][-1]:.3f}, random {random_mean[-1][-1]:.3f} of I_0 "
              f"after {args.rounds} answers ({seconds[-1]:.2f} s per ranking + answer)", flush=True)
    mean = lambda rows: torch.tensor(rows).mean(0).tolist()  # noqa: E731
    setting = {k: v for k, v in vars(args).items() if k not in ("out", "figure")}
    res = {"setting": setting, "active": mean(active), "random": mean(random_mean),
           "random_min": mean(random_lo), "random_max": mean(random_hi), "seconds_per_round": mean([seconds]),
           "per_problem": {"active": active, "random": random_mean}}
    print("answers  active  random (mean of the problems, I / I_0)")
    for r, (x, y) in enumerate(zip(res["active"], res["random"])):
        print(f"{r:>7}  {x:.3f}   {y:.3f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    figure(res, Path(args.figure))


def figure(res: dict, path: Path) -> None:
    s = res["setting"]
    plot_query_curves({"top-ranked query": res["active"], "random query": res["random"]}, path,
                      title=f"after each answer ({s['problems']} random problems, pool of {s['pool']})",
                      bands={"random query": (res["random_min"], res["random_max"])},
                      ylabel="uninformativeness / its initial value")


if __name__ == "__main__":
    main()
