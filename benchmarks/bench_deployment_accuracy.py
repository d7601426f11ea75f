"""Accuracy of PDSM (and PDHG) on reward deployment's coordinate objectives, against the exact LP.

    python benchmarks/bench_deployment_accuracy.py [--seeds 6] [--checks 100 50] [--sizes "k,S,A,H;..."] [--pdhg]
        [--out FILE]

Reward deployment (``deploy_reward``) bounds every reward parameter ``theta_i`` over the feasible set: ``2k``
problems whose objectives are unit vectors.  On tight feature sets (``random_problem(..., slack=0.02)``: one
demonstration, 60 trajectory and 2 policy comparisons) a small violation of the returned reward can move such a
bound by far more than the violation, so the adaptive PDSM's stopping rule (violation and duality gap at most
``tol * H``) does not bound the error.  For each size ``(k, S, A, H)`` and seed this prints the largest error
over the ``2k`` bounds, in units of ``H``: with the solver's default config at every check interval in
``--checks``, and as ``deploy_reward(method="pdsm")`` runs without a config (``DEPLOYMENT_PDSM_TOL``), with the
number of problems past ``0.01 H`` for each; ``--pdhg`` adds PDHG at its default config (``pdhg``) and as
``deploy_reward(method="pdhg")`` runs without one (``pdhg_deploy``).  ``k = 0`` in a size is
a tabular reward (``k = H S A`` coordinates).  One thread.  Writes ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import torch

from robrel_torch import PDSMConfig
from robrel_torch.auditing.reward_deployment import deploy_reward
from robrel_torch.solvers.pdhg import PDHGConfig
from robrel_torch.testing import random_problem

ROOT = Path(__file__).resolve().parents[1]
SIZES = ((3, 6, 2, 4), (8, 10, 3, 6), (16, 12, 3, 8))  # (k, S, A, H)


def _error(dep, exact) -> float:
    return float(torch.maximum((dep.lower - exact.lower).abs(), (dep.upper - exact.upper).abs()).max())


def error_over_H(k: int, S: int, A: int, H: int, seed: int, checks: list[int], pdhg: bool) -> dict:
    pr = random_problem(S, A, H, seed=seed, demonstrations=1, trajectory_comparisons=60, policy_comparisons=2,
                        features=k or None, slack=0.02)
    fs = pr.feasible_set
    exact = deploy_reward(fs, method="lp")
    row = dict(k=k, S=S, A=A, H=H, seed=seed)
    for ce in checks:
        dep = deploy_reward(fs, method="pdsm", config=PDSMConfig(warn=False, check_every=ce))
        row[f"err_over_H_{ce}"], row[f"iterations_{ce}"] = _error(dep, exact) / H, dep.lower_result.iterations
    dep = deploy_reward(fs, method="pdsm")
    row["err_over_H_deploy"], row["iterations_deploy"] = _error(dep, exact) / H, dep.lower_result.iterations
    if pdhg:
        for col, cfg in (("pdhg", PDHGConfig()), ("pdhg_deploy", None)):
            dep = deploy_reward(fs, method="pdhg", config=cfg)
            row[f"err_over_H_{col}"], row[f"iterations_{col}"] = _error(dep, exact) / H, dep.lower_result.iterations
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--checks", type=int, nargs="+", default=[100, 50])
    ap.add_argument("--sizes", default=None, help='e.g. "3,6,2,4;8,10,3,6" as k,S,A,H (default: three sizes)')
    ap.add_argument("--pdhg", action="store_true", help="add PDHG (default config)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "deployment_accuracy.json"))
    args = ap.parse_args()
    if args.seeds < 1 or min(args.checks) < 1:
        ap.error("--seeds and --checks must be >= 1")
    sizes = SIZES if args.sizes is None else [tuple(int(v) for v in p.split(",")) for p in args.sizes.split(";")]
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    columns = [*args.checks, "deploy", *(["pdhg", "pdhg_deploy"] if args.pdhg else [])]
    rows = []
    for k, S, A, H in sizes:
        for seed in range(args.seeds):
            row = error_over_H(k, S, A, H, seed, args.checks, args.pdhg)
            rows.append(row)
            print(f"k={k:>2} (S, A, H) = ({S}, {A}, {H}) seed {seed}: " + "  ".join(
                f"{col}: err/H {row[f'err_over_H_{col}']:.4f} ({row[f'iterations_{col}']} it)"
                for col in columns), flush=True)
    summary = {str(col): dict(worst=max(r[f"err_over_H_{col}"] for r in rows),
                              past_001H=sum(r[f"err_over_H_{col}"] > 0.01 for r in rows), problems=len(rows))
               for col in columns}
    for col, s in summary.items():
        print(f"{col}: worst err/H {s['worst']:.4f}; {s['past_001H']} of {s['problems']} past 0.01 H")
    Path(args.out).write_text(json.dumps(dict(threads=1, rows=rows, summary=summary), indent=1))


if __name__ == "__main__":
    main()
