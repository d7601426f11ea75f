"""Finite-sample Rob-ReL: the measured tables of the "Finite-sample Rob-ReL" issue.

    PYTHONPATH=. python audits/finite_sample.py [--reps 3]

1. sup_r |<d_hat - d, r>| (r in [0, 1]) against n: it shrinks like 1/sqrt(n).
2. Visits of the last chain state at the last stage: RF-Express vs uniform exploration (K=8, N=3000).
3. End to end on a synthetic problem: |x_hat - x| and |I_hat - I| against the exact-data
   answer for n = 10^2, 10^3, 10^4 rollouts per dataset and N_D = n RF-Express episodes (exact LP).
"""

from __future__ import annotations

import argparse
import math
import time

import torch

from robrel_torch.auditing.pipeline import audit
from robrel_torch.finite_sample.estimation import empirical_occupancy
from robrel_torch.finite_sample.exploration import rf_express
from robrel_torch.finite_sample.forward_model import TabularSimulator
from robrel_torch.testing import chain_mdp
from robrel_torch.finite_sample.from_data import audit_from_data
from robrel_torch.finite_sample.sample_complexity import estimate_slater_slack, sample_complexity
from robrel_torch.finite_sample.synthetic_problem import synthetic_problem
from robrel_torch.testing import random_mdp, random_policy


def occupancy_table(reps: int) -> None:
    g = torch.Generator().manual_seed(3)
    mdp = random_mdp(5, 3, 4, generator=g)
    pol = random_policy(5, 3, 4, generator=g)
    exact = mdp.occupancy(pol)
    sim = TabularSimulator(mdp)
    print("1. empirical occupancy, (H, S, A) = (4, 5, 3): sup_r |<d_hat - d, r>| = sum_h sum_sa max(0, d_hat - d)")
    print(f"{'n':>8} {'mean error':>12} {'sqrt(n)*error':>14}")
    for n in (100, 400, 1600, 6400, 25600):
        e = sum(float((empirical_occupancy(sim.rollouts(pol, n, generator=g), shape=mdp.shape).occupancy - exact)
                      .clamp_min(0).sum()) for _ in range(max(reps, 8))) / max(reps, 8)
        print(f"{n:>8} {e:>12.4f} {math.sqrt(n) * e:>14.3f}")


def chain_table() -> None:
    K, N = 8, 3000
    S = H = K + 1
    sim = TabularSimulator(chain_mdp(K))
    print(f"\n2. chain K={K}, N={N}: visits of state K at the last stage")
    uni = sim.rollouts(torch.full((H, S, 2), 0.5, dtype=torch.float64), N, generator=torch.Generator().manual_seed(0))
    print(f"   uniform exploration          {int((uni.states[:, K] == K).sum()):>6}   (expected N/2^K = {N / 2 ** K:.1f})")
    for sampling in ("unclipped", "clipped"):
        t = time.perf_counter()
        r = rf_express(sim, episodes=N, seed=0, sampling=sampling, progress=False)
        print(f"   RF-Express, {sampling:<9} bound  {int(r.visits[K, K].sum()):>6}   ({time.perf_counter() - t:.1f} s)")


def end_to_end_table(reps: int) -> None:
    prob = synthetic_problem(seed=0)
    fs = prob.exact_feasible_set()
    ex = audit(fs, *prob.exact_occupancies(), method="lp")
    x, I = float(ex.x_robust), float(ex.uninformativeness)
    xi = estimate_slater_slack(fs).xi
    print(f"\n3. end to end, synthetic_problem(seed=0): (H, S, A) = {prob.space.shape}, 1 demonstration, "
          f"3 trajectory comparisons, 1 policy comparison; exact x = {x:.4f}, I = {I:.4f}, Slater slack xi = {xi:.3f}")
    print(f"{'n = N_D':>8} {'|x_hat - x|':>12} {'|I_hat - I|':>12} {'seconds':>8}   (mean over {reps} seeds, exact LP)")
    for n in (100, 1000, 10000):
        t = time.perf_counter()
        ex_, ei_ = [], []
        for rep in range(reps):
            d = prob.sample(n, seed=rep)
            r = audit_from_data(d.d1, d.d2, space=prob.space, demonstrations=d.demonstrations,
                                trajectory_comparisons=d.trajectory_comparisons,
                                policy_comparisons=d.policy_comparisons, method="lp", seed=rep, progress=False)
            ex_.append(abs(r.x_hat - x)); ei_.append(abs(r.uninformativeness - I))
        print(f"{n:>8} {sum(ex_) / reps:>12.4f} {sum(ei_) / reps:>12.4f} {time.perf_counter() - t:>8.1f}")
    print("\n4. what the theorem would ask for the same problem (eps = 0.1, delta = 0.1):")
    print(sample_complexity(epsilon=0.1, delta=0.1, xi=xi, shape=prob.space.shape, n_demonstrations=1,
                            n_trajectory_comparisons=3, n_policy_comparisons=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=3, help="seeds per row of the end-to-end table")
    args = ap.parse_args()
    torch.set_num_threads(1)
    occupancy_table(args.reps)
    chain_table()
    end_to_end_table(args.reps)


if __name__ == "__main__":
    main()
