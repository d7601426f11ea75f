"""Quickstart: a small seeded problem with every feedback type, audited by PDSM and by the exact LP.

    python audits/quickstart.py

It builds a random 8-state MDP (H = 5), a hidden target reward, and feedback consistent with
it: 2 demonstrations (t-suboptimal experts in their own MDPs), 20 trajectory comparisons and
4 policy comparisons, then audits the preference J^pi1 - J^pi2 of two random policies.
"""

from __future__ import annotations

import torch

from robrel_torch import audit
from robrel_torch.testing import random_problem


def main() -> None:
    torch.set_num_threads(1)
    pr = random_problem(8, 3, 5, seed=0, demonstrations=2, trajectory_comparisons=20, policy_comparisons=4)
    fs = pr.feasible_set
    truth = float((pr.c * fs.space.reward(pr.theta_star)).sum())
    estimate = 0.0  # e.g. what a trained reward model says about J^pi1 - J^pi2
    print(f"problem: (H, S, A) = {fs.space.shape}, {fs.n_demonstrations} demonstrations, "
          f"{fs.n_trajectory_comparisons} trajectory comparisons, {fs.n_policy_comparisons} policy comparisons")
    print(f"true preference  J^pi1 - J^pi2 under the hidden reward = {truth:+.4f}")
    print(f"{'method':<6} {'m':>9} {'M':>9} {'x_robust':>9} {'I':>8} {'loss(x=0)':>10} {'max viol':>9} {'iters':>6} {'seconds':>8}")
    for method in ("pdsm", "lp"):
        rep = audit(fs, pr.d_pi1, pr.d_pi2, x=[estimate], rewards=[pr.theta_star], method=method)
        it = rep.min_result.iterations
        print(f"{method:<6} {float(rep.m):>+9.4f} {float(rep.M):>+9.4f} {float(rep.x_robust):>+9.4f} "
              f"{float(rep.uninformativeness):>8.4f} {float(rep.estimate_losses[0]):>10.4f} "
              f"{float(rep.max_violation):>9.2e} {it if it is not None else '-':>6} {rep.seconds:>8.2f}")
    print(f"the hidden reward is feasible: {bool(rep.reward_estimates[0].in_feasible_set)}; "
          f"worst-case loss of the robust estimate = uninformativeness = {float(rep.uninformativeness):.4f}")


if __name__ == "__main__":
    main()
