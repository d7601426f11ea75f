"""Seeded problem families for tests and benchmarks: one generator, several named kinds of audit.

A family fixes how the feedback is made; the size ``(S, A, H)`` and the seed are free.  Every
problem is feasible by construction: a hidden target reward ``theta_star`` satisfies every
constraint, since each threshold is the feedback's value at ``theta_star`` plus a margin drawn
uniformly in ``[0, margin * H]``.  The axes (issue "Fast on every problem family"):

- **expert** of each demonstration (in its own random MDP): ``"optimal"`` (the greedy optimal
  policy for ``theta_star``, deterministic), ``"softmax"`` (``softmax(Q*/tau)``, near-optimal
  and stochastic), ``"random"`` (a random stochastic policy), ``"deterministic"`` (a random
  deterministic policy);
- **comparisons** (trajectory and policy comparisons in the application MDP): between rollouts
  of ``"random"`` stochastic policies or of ``"near_optimal"`` (softmax-optimal) ones;
- **thresholds**: ``margin`` ``0.1`` (loose) or ``0.01`` (tight);
- **dynamics**: dense, or ``successors`` next states per ``(h, s, a)`` (sparse);
- **rewards**: tabular in ``[0, 1]`` or linear in ``features`` random features;
- **stationary**: one transition law for every stage (in each MDP of the problem), or
  stage-dependent laws.

:data:`FAMILIES` lists the named families; :func:`family_problem` draws one instance.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet
from ..model.feedback import Demonstration, PolicyComparison, TrajectoryComparisons
from ..model.mdp import TabularMDP, backward_induction, occupancy
from ..model.scalar_input import check_seed, check_shape, is_choice
from ..model.rewards import RewardSpace
from .random_problems import RandomProblem, random_mdp, random_policy

__all__ = ["Family", "FAMILIES", "family_problem", "softmax_policy", "rollouts"]

EXPERTS = ("optimal", "softmax", "random", "deterministic")
COMPARISONS = ("random", "near_optimal")
#: Temperature of the softmax-optimal policies (experts and near-optimal comparisons), in reward units.
SOFTMAX_TEMPERATURE = 0.1


@dataclass(frozen=True)
class Family:
    """How a family's feedback is made (see the module docstring for the axes).

    Attributes:
        name: the family's key in :data:`FAMILIES`.
        summary: one line for tables.
        expert: ``"optimal"``, ``"softmax"``, ``"random"`` or ``"deterministic"``.
        comparisons: ``"random"`` or ``"near_optimal"``.
        margin: thresholds exceed the feedback's value at ``theta_star`` by ``U[0, margin * H]``.
        successors: next states per ``(h, s, a)``; ``None``: dense transitions.
        features: number of random reward features; ``None``: tabular rewards.
        stationary: one transition law for all stages (each MDP).
        demonstrations, trajectory_comparisons, policy_comparisons: feedback counts.
    """

    name: str
    summary: str
    expert: str = "optimal"
    comparisons: str = "random"
    margin: float = 0.1
    successors: int | None = 5
    features: int | None = None
    stationary: bool = False
    demonstrations: int = 2
    trajectory_comparisons: int = 50
    policy_comparisons: int = 10

    def __post_init__(self) -> None:
        if not is_choice(self.expert, EXPERTS):
            raise InputDataError(f"family {self.name}: expert must be one of {EXPERTS}, got {self.expert!r}")
        if not is_choice(self.comparisons, COMPARISONS):
            raise InputDataError(f"family {self.name}: comparisons must be one of {COMPARISONS}, "
                                 f"got {self.comparisons!r}")
        if not self.margin > 0:
            raise InputDataError(f"family {self.name}: margin must be positive, got {self.margin!r}")


_FAMILY_LIST = (
    Family("optimal", "optimal experts, random comparisons, loose thresholds (the old benchmark's kind), sparse"),
    Family("random_experts", "random stochastic experts, random comparisons, loose thresholds, sparse",
           expert="random"),
    Family("dense_random", "random stochastic experts, random comparisons, loose thresholds, dense dynamics "
           "(the issue's hard case)", expert="random", successors=None),
    Family("near_optimal", "softmax-optimal experts, comparisons between near-optimal rollouts, loose, sparse",
           expert="softmax", comparisons="near_optimal"),
    Family("tight", "optimal experts, random comparisons, tight thresholds (margin 0.01 H), sparse", margin=0.01),
    Family("features", "32 random reward features, softmax-optimal experts, random comparisons, loose, sparse",
           expert="softmax", features=32),
    Family("stationary", "stationary dynamics, deterministic random experts, near-optimal comparisons, "
           "tight thresholds, sparse", expert="deterministic", comparisons="near_optimal",
           margin=0.01, stationary=True),
)
#: The named families, by name.
FAMILIES: dict[str, Family] = {f.name: f for f in _FAMILY_LIST}


def softmax_policy(q: Tensor, temperature: float) -> Tensor:
    """``softmax(q / temperature)`` over actions: ``q (..., H, S, A)`` -> a stochastic policy of the same shape."""
    return torch.softmax(q / temperature, dim=-1)


def rollouts(mdp: TabularMDP, policies: Tensor, *, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """One rollout per policy ``(n, H, S, A)`` in ``mdp``: states and actions, each ``(n, H)`` int64."""
    n = policies.shape[0]
    H, S, A = mdp.shape
    rows = torch.arange(n)
    states = torch.empty(n, H, dtype=torch.int64)
    actions = torch.empty(n, H, dtype=torch.int64)
    s = torch.multinomial(mdp.initial.expand(n, S), 1, generator=generator).squeeze(-1)
    for h in range(H):
        a = torch.multinomial(policies[rows, h, s], 1, generator=generator).squeeze(-1)
        states[:, h], actions[:, h] = s, a
        if h < H - 1:
            s = torch.multinomial(mdp.transitions[h, s, a], 1, generator=generator).squeeze(-1)
    return states, actions


def _mdp(fam: Family, S: int, A: int, H: int, g: torch.Generator) -> TabularMDP:
    if fam.stationary:
        one = random_mdp(S, A, 1, generator=g, successors=fam.successors)
        return TabularMDP(one.transitions[0], one.initial, horizon=H)
    return random_mdp(S, A, H, generator=g, successors=fam.successors)


def _space(fam: Family, S: int, A: int, H: int, g: torch.Generator) -> tuple[RewardSpace, Tensor]:
    """The reward space and ``theta_star``: tabular in ``[0, 1]``, or ``r = Phi theta`` with ``Phi in [0, 1/k]``."""
    if fam.features is None:
        space = RewardSpace.tabular(H, S, A)
        return space, torch.rand(space.dim, generator=g, dtype=torch.float64)
    k = fam.features
    space = RewardSpace.linear(torch.rand(H, S, A, k, generator=g, dtype=torch.float64) / k)
    return space, torch.rand(k, generator=g, dtype=torch.float64)


def _policies(kind: str, n: int, mdp: TabularMDP, r_star: Tensor, g: torch.Generator) -> Tensor:
    """``n`` policies ``(n, H, S, A)`` in ``mdp``: random stochastic, or ``"near_optimal"``:
    ``softmax((Q* + noise) / tau)`` with Gaussian noise of scale ``tau / 2`` per policy."""
    H, S, A = mdp.shape
    if kind == "near_optimal":
        q = backward_induction(mdp.transitions, mdp.initial, r_star).Q
        noise = 0.5 * SOFTMAX_TEMPERATURE * torch.randn(n, H, S, A, generator=g, dtype=torch.float64)
        return softmax_policy(q + noise, SOFTMAX_TEMPERATURE)
    return torch.stack([random_policy(S, A, H, generator=g) for _ in range(n)])


def _demonstration(fam: Family, S: int, A: int, H: int, r_star: Tensor, g: torch.Generator) -> Demonstration:
    m = _mdp(fam, S, A, H, g)
    sol = backward_induction(m.transitions, m.initial, r_star)
    if fam.expert == "optimal":
        occ = sol.occupancy
    elif fam.expert == "softmax":
        occ = occupancy(m.transitions, m.initial, softmax_policy(sol.Q, SOFTMAX_TEMPERATURE))
    else:
        occ = occupancy(m.transitions, m.initial,
                        random_policy(S, A, H, generator=g, deterministic=fam.expert == "deterministic"))
    gap = float(sol.value - (occ * r_star).sum())  # the expert's suboptimality at theta_star, >= 0
    return Demonstration(m, occ, max(gap, 0.0) + float(torch.rand(1, generator=g, dtype=torch.float32)) * fam.margin * H)


def _trajectory_comparisons(fam: Family, mdp: TabularMDP, r_star: Tensor, g: torch.Generator) -> TrajectoryComparisons:
    m, H = fam.trajectory_comparisons, mdp.H
    pols = _policies(fam.comparisons, m, mdp, r_star, g)
    st, ac = rollouts(mdp, torch.cat([pols, pols]), generator=g)  # two rollouts of each comparison's policy
    G = r_star[torch.arange(H), st, ac].sum(-1)
    first = (G[:m] >= G[m:]).unsqueeze(-1)
    ps, pa = torch.where(first, st[:m], st[m:]), torch.where(first, ac[:m], ac[m:])
    rs, ra = torch.where(first, st[m:], st[:m]), torch.where(first, ac[m:], ac[:m])
    t = -(G[:m] - G[m:]).abs() + torch.rand(m, generator=g, dtype=torch.float64) * fam.margin * H
    return TrajectoryComparisons(ps, pa, rs, ra, t)


def _policy_comparisons(fam: Family, mdp: TabularMDP, r_star: Tensor, g: torch.Generator) -> list[PolicyComparison]:
    m, H = fam.policy_comparisons, mdp.H
    if not m:
        return []
    d = occupancy(mdp.transitions, mdp.initial, _policies(fam.comparisons, 2 * m, mdp, r_star, g))
    J = (d * r_star).sum((-3, -2, -1))
    out = []
    for i in range(m):
        a, b = (i, m + i) if J[i] >= J[m + i] else (m + i, i)
        t = float(J[b] - J[a]) + float(torch.rand(1, generator=g, dtype=torch.float32)) * fam.margin * H
        out.append(PolicyComparison(d[a], d[b], t))
    return out


def family_problem(family: str | Family, S: int, A: int, H: int, *, seed: int = 0) -> RandomProblem:
    """One seeded instance of a family at size ``(S, A, H)``: the feasible set, the application and ``theta_star``.

    The application is ``c = d^pi1 - d^pi2`` for two random stochastic policies in the
    application MDP (``RandomProblem.c``, ``(H, S, A)``).  Deterministic in ``seed``.
    """
    fam = FAMILIES.get(family) if isinstance(family, str) else family
    if not isinstance(fam, Family):
        raise InputDataError(f"family must be one of {tuple(FAMILIES)} or a Family, got {family!r}")
    H, S, A = check_shape((H, S, A), "family_problem: (H, S, A)")
    g = torch.Generator().manual_seed(check_seed(seed, "family_problem: seed"))
    space, theta_star = _space(fam, S, A, H, g)
    r_star = space.reward(theta_star)
    mdp = _mdp(fam, S, A, H, g)
    demos = [_demonstration(fam, S, A, H, r_star, g) for _ in range(fam.demonstrations)]
    tcs = _trajectory_comparisons(fam, mdp, r_star, g)
    pcs = _policy_comparisons(fam, mdp, r_star, g)
    fs = FeasibleSet(space, demos, tcs, pcs)
    d1 = occupancy(mdp.transitions, mdp.initial, random_policy(S, A, H, generator=g))
    d2 = occupancy(mdp.transitions, mdp.initial, random_policy(S, A, H, generator=g))
    return RandomProblem(fs, d1, d2, theta_star, mdp)
