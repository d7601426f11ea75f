"""Seeded synthetic finite-data Rob-ReL problems: true policies and MDPs, exact answer and sampled data.

Used by the tests and by ``audits/finite_sample.py`` to measure how ``x_hat`` and ``I_hat``
computed from data approach the exact-data ``x`` and ``I``.  Every feedback is satisfied by
the hidden reward ``theta_star`` with margin ``margin`` (so Slater's condition holds with
``xi >= margin`` and the estimated feasible set stays non-empty once the estimation error is
below it).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..model.feasible_set import FeasibleSet
from ..model.scalar_input import check_int, check_real, check_seed
from ..model.feedback import Demonstration, PolicyComparison, TrajectoryComparisons
from .forward_model import TabularSimulator
from .from_data import DemonstrationData, PolicyComparisonData
from .estimation import TrajectoryData
from ..model.mdp import TabularMDP, backward_induction, occupancy
from ..model.rewards import RewardSpace
from ..testing.random_problems import random_mdp, random_policy, sample_trajectories

__all__ = ["SyntheticProblem", "SyntheticData", "synthetic_problem"]


@dataclass(frozen=True, eq=False)
class SyntheticData:
    """Sampled inputs of :func:`~robrel_torch.finite_sample.from_data.audit_from_data` (pass them as keywords)."""

    d1: TrajectoryData
    d2: TrajectoryData
    demonstrations: tuple[DemonstrationData, ...]
    policy_comparisons: tuple[PolicyComparisonData, ...]
    trajectory_comparisons: TrajectoryComparisons


@dataclass(frozen=True, eq=False)
class SyntheticProblem:
    """A problem with known policies: ``mdp`` (application), ``pi1, pi2 (H, S, A)``, demonstration
    MDPs with optimal experts ``(H, S)``, policy-comparison pairs in ``mdp``, trajectory comparisons."""

    space: RewardSpace
    theta_star: Tensor
    mdp: TabularMDP
    pi1: Tensor
    pi2: Tensor
    demo_mdps: tuple[TabularMDP, ...]
    experts: tuple[Tensor, ...]
    demo_t: tuple[float, ...]
    pc_policies: tuple[tuple[Tensor, Tensor], ...]
    pc_t: tuple[float, ...]
    trajectory_comparisons: TrajectoryComparisons

    def exact_feasible_set(self) -> FeasibleSet:
        """The feasible set with the exact occupancies and transitions."""
        demos = [Demonstration(m, m.occupancy(e), t) for m, e, t in zip(self.demo_mdps, self.experts, self.demo_t)]
        pcs = [PolicyComparison(self.mdp.occupancy(p), self.mdp.occupancy(q), t)
               for (p, q), t in zip(self.pc_policies, self.pc_t)]
        return FeasibleSet(self.space, demos, self.trajectory_comparisons, pcs)

    def exact_occupancies(self) -> tuple[Tensor, Tensor]:
        """``d^pi1, d^pi2 (H, S, A)`` in the application MDP."""
        return self.mdp.occupancy(self.pi1), self.mdp.occupancy(self.pi2)

    def sample(self, n: int, *, episodes: int | None = None, seed: int = 0) -> SyntheticData:
        """``n`` rollouts per policy and, per demonstration, a forward model explored for ``episodes`` (default ``n``)."""
        n = check_int(n, "n")
        episodes = n if episodes is None else check_int(episodes, "episodes")
        g = torch.Generator().manual_seed(check_seed(seed))
        sim = TabularSimulator(self.mdp)
        d1 = sim.rollouts(self.pi1, n, generator=g, name="D1")
        d2 = sim.rollouts(self.pi2, n, generator=g, name="D2")
        demos = []
        for i, (m, e, t) in enumerate(zip(self.demo_mdps, self.experts, self.demo_t)):
            s = TabularSimulator(m)
            demos.append(DemonstrationData(s.rollouts(e, n, generator=g, name=f"D_D,{i + 1}"), t, model=s,
                                           episodes=episodes))
        pcs = []
        for i, ((p, q), t) in enumerate(zip(self.pc_policies, self.pc_t)):
            pcs.append(PolicyComparisonData(sim.rollouts(p, n, generator=g, name=f"D2_PC,{i + 1}"),
                                            sim.rollouts(q, n, generator=g, name=f"D1_PC,{i + 1}"), t))
        return SyntheticData(d1, d2, tuple(demos), tuple(pcs), self.trajectory_comparisons)


def synthetic_problem(
    S: int = 4,
    A: int = 2,
    H: int = 3,
    *,
    seed: int = 0,
    demonstrations: int = 1,
    trajectory_comparisons: int = 3,
    policy_comparisons: int = 1,
    margin: float = 0.3,
) -> SyntheticProblem:
    """A random tabular problem (rewards in ``[0, 1]``) whose feedback ``theta_star`` satisfies with ``margin``."""
    S, A, H = (check_int(v, name) for v, name in ((S, "S"), (A, "A"), (H, "H")))
    demonstrations, trajectory_comparisons, policy_comparisons = (check_int(v, name, low=0) for v, name in (
        (demonstrations, "demonstrations"), (trajectory_comparisons, "trajectory_comparisons"),
        (policy_comparisons, "policy_comparisons")))
    margin = check_real(margin, "margin", low_open=False)
    g = torch.Generator().manual_seed(check_seed(seed))
    space = RewardSpace.tabular(H, S, A)
    theta = torch.rand(space.dim, generator=g, dtype=torch.float64)
    r = space.reward(theta)
    mdp = random_mdp(S, A, H, generator=g)
    pi1 = random_policy(S, A, H, generator=g)
    pi2 = random_policy(S, A, H, generator=g)
    dms, experts = [], []
    for _ in range(demonstrations):
        m = random_mdp(S, A, H, generator=g)
        dms.append(m)
        experts.append(backward_induction(m.transitions, m.initial, r).policy)
    ps, pa, rs, ra, ts = [], [], [], [], []
    for _ in range(trajectory_comparisons):
        st, ac = sample_trajectories(mdp, random_policy(S, A, H, generator=g), 2, generator=g)
        G = r[torch.arange(H), st, ac].sum(-1)
        i, j = (0, 1) if G[0] >= G[1] else (1, 0)
        ps.append(st[i]); pa.append(ac[i]); rs.append(st[j]); ra.append(ac[j])
        ts.append(float(G[j] - G[i]) + margin)
    empty = torch.zeros(0, H, dtype=torch.int64)
    tcs = TrajectoryComparisons(
        torch.stack(ps) if ps else empty, torch.stack(pa) if pa else empty,
        torch.stack(rs) if rs else empty, torch.stack(ra) if ra else empty,
        torch.tensor(ts, dtype=torch.float64),
    )
    pcp, pct = [], []
    for _ in range(policy_comparisons):
        p, q = random_policy(S, A, H, generator=g), random_policy(S, A, H, generator=g)
        Jp = float((occupancy(mdp.transitions, mdp.initial, p) * r).sum())
        Jq = float((occupancy(mdp.transitions, mdp.initial, q) * r).sum())
        pref, rej = (p, q) if Jp >= Jq else (q, p)
        pcp.append((pref, rej))
        pct.append(-abs(Jp - Jq) + margin)
    return SyntheticProblem(space, theta, mdp, pi1, pi2, tuple(dms), tuple(experts),
                            tuple([margin] * demonstrations), tuple(pcp), tuple(pct), tcs)
