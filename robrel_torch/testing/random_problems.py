"""Seeded generators of random MDPs and feasible audit problems, for tests and benchmarks.

Every generator takes a ``torch.Generator`` seed and is deterministic.  The generated
feedback is consistent with a hidden target reward ``theta_star`` (it lies in the feasible
set), as in the paper's experiment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet
from ..model.scalar_input import check_generator, check_int, check_seed, check_shape
from ..model.tensor_input import is_real
from ..model.feedback import Demonstration, LinearFeedback, PolicyComparison, TrajectoryComparisons
from ..model.mdp import TabularMDP, backward_induction, occupancy
from ..model.rewards import RewardSpace

__all__ = ["random_mdp", "random_policy", "sample_trajectories", "RandomProblem", "random_problem", "chain_mdp"]


def random_mdp(S: int, A: int, H: int, *, generator: torch.Generator, successors: int | None = None,
               dtype: torch.dtype = torch.float64) -> TabularMDP:
    """Stage-dependent random MDP; ``successors`` limits each ``(h, s, a)`` to that many next states."""
    H, S, A = check_shape((H, S, A), "random_mdp: (H, S, A)")
    check_generator(generator)
    if successors is not None:
        successors = check_int(successors, "random_mdp: successors")
    logits = torch.rand(H, S, A, S, generator=generator, dtype=dtype) ** 2
    if successors is not None and successors < S:
        keep = torch.rand(H, S, A, S, generator=generator, dtype=torch.float32).argsort(-1)[..., :successors]
        mask = torch.zeros(H, S, A, S, dtype=torch.bool).scatter_(-1, keep, True)
        logits = torch.where(mask, logits + 1e-3, torch.zeros_like(logits))
    p = logits / logits.sum(-1, keepdim=True)
    mu = torch.zeros(S, dtype=dtype)
    mu[int(torch.randint(S, (1,), generator=generator))] = 1.0
    return TabularMDP(p, mu)


def chain_mdp(K: int) -> TabularMDP:
    """States ``0..K``, ``H = K + 1``; action 1 moves right, action 0 back to 0.

    Uniform exploration reaches state ``K`` at the last stage with probability ``2^-K``: the
    hard-exploration chain of the RF-Express tests.
    """
    S = H = K + 1
    p = torch.zeros(H, S, 2, S, dtype=torch.float64)
    for s in range(S):
        p[:, s, 1, min(s + 1, K)] = 1.0
        p[:, s, 0, 0] = 1.0
    mu = torch.zeros(S, dtype=torch.float64)
    mu[0] = 1.0
    return TabularMDP(p, mu)


def random_policy(S: int, A: int, H: int, *, generator: torch.Generator, dtype: torch.dtype = torch.float64,
                  deterministic: bool = False) -> Tensor:
    """A random stochastic policy ``(H, S, A)`` (one-hot when ``deterministic``)."""
    H, S, A = check_shape((H, S, A), "random_policy: (H, S, A)")
    check_generator(generator)
    if deterministic:
        idx = torch.randint(A, (H, S), generator=generator)
        return torch.nn.functional.one_hot(idx, A).to(dtype)
    w = torch.rand(H, S, A, generator=generator, dtype=dtype) ** 3
    return w / w.sum(-1, keepdim=True)


def sample_trajectories(mdp: TabularMDP, policy: Tensor, n: int, *, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """``n`` rollouts of a stochastic policy ``(H, S, A)``: states ``(n, H)`` and actions ``(n, H)``."""
    H, S, A = mdp.shape
    states = torch.empty(n, H, dtype=torch.int64)
    actions = torch.empty(n, H, dtype=torch.int64)
    s = torch.multinomial(mdp.initial.expand(n, S), 1, generator=generator).squeeze(-1)
    for h in range(H):
        a = torch.multinomial(policy[h, s], 1, generator=generator).squeeze(-1)
        states[:, h], actions[:, h] = s, a
        if h < H - 1:
            s = torch.multinomial(mdp.transitions[h, s, a], 1, generator=generator).squeeze(-1)
    return states, actions


@dataclass(frozen=True, eq=False)
class RandomProblem:
    """A random audit: feasible set, application occupancies ``(H, S, A)`` and the target ``theta_star (k,)``."""

    feasible_set: FeasibleSet
    d_pi1: Tensor
    d_pi2: Tensor
    theta_star: Tensor
    mdp: TabularMDP

    @property
    def c(self) -> Tensor:
        return self.d_pi1 - self.d_pi2


def random_problem(
    S: int = 5,
    A: int = 3,
    H: int = 4,
    *,
    seed: int = 0,
    demonstrations: int = 1,
    trajectory_comparisons: int = 5,
    policy_comparisons: int = 2,
    features: int | None = None,
    successors: int | None = None,
    slack: float = 0.1,
    linear_feedback: int = 0,
) -> RandomProblem:
    """A random feasible problem with every feedback type.

    Demonstrations: an expert that is optimal for ``theta_star`` in its own MDP, with a
    threshold ``t`` drawn in ``[0, slack * H]``.  Trajectory comparisons: rollouts of random
    policies, labelled by their return under ``theta_star``, with
    ``t = (G_rej - G_pref)(theta_star) + u``, ``u`` uniform in ``[0, slack * H]`` (so ``t`` is
    often negative).  Policy comparisons likewise from random stochastic policies.  Linear
    feedback: unit-norm Gaussian rows ``g`` with ``t = <g, theta_star> + u``, ``u`` uniform in
    ``[0, slack]`` (drawn last, so the other feedback does not depend on it).
    ``features=k`` gives linear rewards with ``k`` random features in ``[0, 1]`` and
    ``theta in [0, 1]^k``; otherwise tabular rewards in ``[0, 1]``.
    """
    H, S, A = check_shape((H, S, A), "random_problem: (H, S, A)")
    for value, what in ((demonstrations, "demonstrations"), (trajectory_comparisons, "trajectory_comparisons"),
                        (policy_comparisons, "policy_comparisons"), (linear_feedback, "linear_feedback")):
        check_int(value, f"random_problem: {what}", low=0)
    if features is not None:
        features = check_int(features, "random_problem: features")
    if not (is_real(slack) and math.isfinite(slack)):  # negative: a set that may be empty (tests use it)
        raise InputDataError(f"random_problem: slack must be a finite number, got {slack!r}")
    g = torch.Generator().manual_seed(check_seed(seed, "random_problem: seed"))
    if features is None:
        space = RewardSpace.tabular(H, S, A)
        theta_star = torch.rand(space.dim, generator=g, dtype=torch.float64)
    else:
        phi = torch.rand(H, S, A, features, generator=g, dtype=torch.float64)
        space = RewardSpace.linear(phi / features)
        theta_star = torch.rand(features, generator=g, dtype=torch.float64)
    r_star = space.reward(theta_star)
    mdp = random_mdp(S, A, H, generator=g, successors=successors)
    demos = []
    for _ in range(demonstrations):
        m = random_mdp(S, A, H, generator=g, successors=successors)
        occ = backward_induction(m.transitions, m.initial, r_star).occupancy
        t = float(torch.rand(1, generator=g, dtype=torch.float32)) * slack * H
        demos.append(Demonstration(m, occ, t))
    ps, pa, rs, ra, ts = [], [], [], [], []
    for _ in range(trajectory_comparisons):
        pol = random_policy(S, A, H, generator=g)
        st, ac = sample_trajectories(mdp, pol, 2, generator=g)
        h = torch.arange(H)
        G = r_star[h, st, ac].sum(-1)
        i, j = (0, 1) if G[0] >= G[1] else (1, 0)
        ps.append(st[i]); pa.append(ac[i]); rs.append(st[j]); ra.append(ac[j])
        ts.append(float(G[j] - G[i]) + float(torch.rand(1, generator=g, dtype=torch.float32)) * slack * H)
    tcs = TrajectoryComparisons(
        torch.stack(ps) if ps else torch.zeros(0, H, dtype=torch.int64),
        torch.stack(pa) if pa else torch.zeros(0, H, dtype=torch.int64),
        torch.stack(rs) if rs else torch.zeros(0, H, dtype=torch.int64),
        torch.stack(ra) if ra else torch.zeros(0, H, dtype=torch.int64),
        torch.tensor(ts, dtype=torch.float64),
    )
    pcs = []
    for _ in range(policy_comparisons):
        d1 = occupancy(mdp.transitions, mdp.initial, random_policy(S, A, H, generator=g))
        d2 = occupancy(mdp.transitions, mdp.initial, random_policy(S, A, H, generator=g))
        J1, J2 = float((d1 * r_star).sum()), float((d2 * r_star).sum())
        pref, rej = (d1, d2) if J1 >= J2 else (d2, d1)
        t = -abs(J1 - J2) + float(torch.rand(1, generator=g, dtype=torch.float32)) * slack * H
        pcs.append(PolicyComparison(pref, rej, t))
    d1 = occupancy(mdp.transitions, mdp.initial, random_policy(S, A, H, generator=g))
    d2 = occupancy(mdp.transitions, mdp.initial, random_policy(S, A, H, generator=g))
    lf = _random_linear_feedback(theta_star, linear_feedback, slack, g) if linear_feedback else None
    fs = FeasibleSet(space, demos, tcs, pcs, linear_feedback=lf)
    return RandomProblem(fs, d1, d2, theta_star, mdp)


def _random_linear_feedback(theta_star: Tensor, m: int, slack: float, g: torch.Generator) -> LinearFeedback:
    """``m`` unit-norm Gaussian rows satisfied by ``theta_star`` with a margin uniform in ``[0, slack]``."""
    rows = torch.randn(m, theta_star.shape[0], generator=g, dtype=theta_star.dtype)
    rows = rows / torch.linalg.vector_norm(rows, dim=-1, keepdim=True)
    return LinearFeedback(rows, rows @ theta_star + torch.rand(m, generator=g, dtype=theta_star.dtype) * slack)
