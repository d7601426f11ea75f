"""Rob-ReL from data (Algorithm 1): datasets and forward models -> estimated feasible set -> audit.

Inputs, as in section 5 ("Finite data"):

- ``D^1, D^2``: rollouts of the compared policies ``pi^1, pi^2`` in the application
  environment (only their empirical occupancies enter, so its transitions are not needed);
- per demonstration ``i`` (:class:`DemonstrationData`): the expert's rollouts ``D_D,i`` and
  either a forward model of ``M_D,i`` (explored with RF-Express for ``N_D,i`` episodes), a
  finished :class:`~robrel_torch.finite_sample.exploration.ExplorationResult`, or the known ``TabularMDP``;
- per policy comparison ``i`` (:class:`PolicyComparisonData`): rollouts of the preferred and
  rejected policies, ``D^2_PC,i`` and ``D^1_PC,i`` (the paper's ``pi^2`` is preferred);
- trajectory comparisons: a :class:`~robrel_torch.model.feedback.TrajectoryComparisons` (already
  data, used as is).

Every occupancy is replaced by its empirical estimate (Eq. 7) and each ``p_D,i`` by
``p_hat_D,i``; the result is the estimated feasible set, audited by
:func:`~robrel_torch.auditing.pipeline.audit`: ``x_hat = (M_hat + m_hat)/2``,
``I_hat = (M_hat - m_hat)/2`` and the worst-case loss ``max(x - m_hat, M_hat - x)`` of any x.
This is also how rollout datasets of the bundle format become occupancies.

The initial law of an explored demonstration environment is the empirical law of the
RF-Express episodes' first states.  Randomness (RF-Express tie-breaks and episode seeds)
comes from one ``torch.Generator`` seeded with ``seed``: the same seed gives the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from ..auditing.pipeline import AuditReport, audit
from ..errors import InputDataError
from ..model.scalar_input import check_flag, check_int, check_seed
from .estimation import OccupancyEstimate, TrajectoryData, as_trajectory_data, empirical_occupancy
from .exploration import ExplorationResult, check_delta, check_epsilon, rf_express
from ..model.feasible_set import FeasibleSet
from ..model.feedback import (Demonstration, PolicyComparison, TrajectoryComparison, TrajectoryComparisons,
                              check_threshold, feedback_label)
from .forward_model import ForwardModel, model_shape
from ..model.mdp import TabularMDP
from ..solvers.table import SolverConfig
from ..model.rewards import RewardSpace

__all__ = [
    "DemonstrationData",
    "PolicyComparisonData",
    "EstimatedFeasibleSet",
    "DataAuditReport",
    "feasible_set_from_data",
    "audit_from_data",
]


@dataclass(frozen=True, eq=False)
class DemonstrationData:
    """A ``t``-suboptimal expert known through data.

    Attributes:
        expert: ``D_D,i``, the expert's trajectories ``(n, H)`` (a :class:`TrajectoryData`
            or a ``(states, actions)`` pair).
        t: suboptimality threshold.
        model: a forward model of ``M_D,i``, explored with RF-Express for ``episodes``
            episodes (and/or until the stopping rule with ``epsilon``), or
        exploration: a finished RF-Express run on ``M_D,i``, or
        mdp: the known ``TabularMDP`` of ``M_D,i``.  Exactly one of the three.
        episodes, epsilon: RF-Express budget ``N_D,i`` and accuracy (with ``model``).
    """

    expert: TrajectoryData | tuple[Tensor, Tensor]
    t: float = 0.0
    model: ForwardModel | None = None
    exploration: ExplorationResult | None = None
    mdp: TabularMDP | None = None
    episodes: int | None = None
    epsilon: float | None = None

    def __post_init__(self) -> None:
        given = [x is not None for x in (self.model, self.exploration, self.mdp)]
        if sum(given) != 1:
            raise InputDataError(
                "demonstration data: give exactly one of model= (forward model), exploration= (RF-Express "
                f"result) or mdp= (known transitions); got {sum(given)}"
            )
        if self.model is not None and self.episodes is None and self.epsilon is None:
            raise InputDataError("demonstration data: a forward model needs an RF-Express budget episodes=N_D")
        object.__setattr__(self, "t", check_threshold(self.t, "demonstration data"))
        if self.episodes is not None:
            object.__setattr__(self, "episodes", check_int(self.episodes, "demonstration data: episodes"))
        if self.epsilon is not None:
            object.__setattr__(self, "epsilon", check_epsilon(self.epsilon, name="demonstration data: epsilon"))
        if self.model is not None:
            model_shape(self.model, "demonstration data: model")
        if self.exploration is not None and not isinstance(self.exploration, ExplorationResult):
            raise InputDataError(f"demonstration data: exploration must be an ExplorationResult, got "
                                 f"{type(self.exploration).__name__}")
        if self.mdp is not None and not isinstance(self.mdp, TabularMDP):
            raise InputDataError(f"demonstration data: mdp must be a TabularMDP, got {type(self.mdp).__name__}")


@dataclass(frozen=True, eq=False)
class PolicyComparisonData:
    """``J^rejected - J^preferred <= t`` with both policies known through rollouts ``(n, H)``."""

    preferred: TrajectoryData | tuple[Tensor, Tensor]
    rejected: TrajectoryData | tuple[Tensor, Tensor]
    t: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", check_threshold(self.t, "policy comparison data"))


@dataclass(frozen=True, eq=False)
class EstimatedFeasibleSet:
    """The estimated feasible set and every estimate behind it.

    Attributes:
        feasible_set: the :class:`FeasibleSet` built from the estimates.
        expert_occupancies: one :class:`OccupancyEstimate` per demonstration (``d_hat^{pi_D,i}``).
        demonstration_mdps: the MDPs used for ``J*(r; p_hat_D,i)`` (estimated or known).
        explorations: the RF-Express result of each demonstration (``None`` where the MDP was known).
        policy_comparison_occupancies: ``(preferred, rejected)`` estimates per policy comparison.
    """

    feasible_set: FeasibleSet
    expert_occupancies: tuple[OccupancyEstimate, ...]
    demonstration_mdps: tuple[TabularMDP, ...]
    explorations: tuple[ExplorationResult | None, ...]
    policy_comparison_occupancies: tuple[tuple[OccupancyEstimate, OccupancyEstimate], ...]


@dataclass(frozen=True, eq=False)
class DataAuditReport:
    """Rob-ReL's output from data.

    Attributes:
        x_hat: ``(M_hat + m_hat) / 2``, the robust estimate of ``J^pi1 - J^pi2``.
        uninformativeness: ``I_hat = (M_hat - m_hat) / 2``.
        m_hat, M_hat: the bounds over the estimated feasible set.
        report: the underlying :class:`AuditReport` (solver results, audited estimates).
        estimated: the :class:`EstimatedFeasibleSet`.
        d_pi1, d_pi2: the empirical occupancies of ``D^1, D^2``.
    """

    x_hat: float
    uninformativeness: float
    m_hat: float
    M_hat: float
    report: AuditReport
    estimated: EstimatedFeasibleSet
    d_pi1: OccupancyEstimate
    d_pi2: OccupancyEstimate

    @property
    def feasible_set(self) -> FeasibleSet:
        return self.estimated.feasible_set

    def worst_case_loss(self, x: Tensor | float) -> Tensor:
        """Estimated worst-case loss ``max(x - m_hat, M_hat - x)`` of estimates ``x (*q)``."""
        return self.report.worst_case_loss(x)


def _seed_stream(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(check_seed(seed))


def feasible_set_from_data(
    space: RewardSpace,
    *,
    demonstrations: Sequence[DemonstrationData] = (),
    trajectory_comparisons: TrajectoryComparisons | Sequence[TrajectoryComparison] = (),
    policy_comparisons: Sequence[PolicyComparisonData] = (),
    delta: float = 0.1,
    seed: int = 0,
    progress: bool = True,
    labels: Sequence[str] | None = None,
    device: torch.device | str | None = None,
) -> EstimatedFeasibleSet:
    """Estimate every unknown of the feasible set (Algorithm 1, estimation lines).

    Args:
        space: the reward space over ``(H, S, A)``.
        demonstrations: :class:`DemonstrationData`, one per expert.
        trajectory_comparisons: as for :class:`FeasibleSet`.
        policy_comparisons: :class:`PolicyComparisonData`, one per comparison.
        delta: RF-Express confidence.
        seed: seeds RF-Express (one derived seed per demonstration).
        progress: progress bars on RF-Express runs.
        labels: constraint labels (as for :class:`FeasibleSet`).
        device: build the set on this device (default: the space's).

    Raises:
        InputDataError: a dataset with zero trajectories, trajectories longer or shorter
            than ``H``, states or actions outside the spaces, a forward model whose sizes
            differ from the space's.
    """
    if not isinstance(space, RewardSpace):
        raise InputDataError(f"space: expected a RewardSpace, got {type(space).__name__}")
    demonstrations = _sequence(demonstrations, "demonstrations")
    policy_comparisons = _sequence(policy_comparisons, "policy_comparisons")
    delta = check_delta(delta)
    check_flag(progress, "progress")
    if device is not None:
        space = space.to(device)
    gen = _seed_stream(seed)
    demos, expert_est, mdps, explorations = [], [], [], []
    for i, dd in enumerate(demonstrations):
        run_seed = int(torch.randint(0, 2**62, (1,), generator=gen))
        demo, est, result = _estimate_demonstration(i, dd, space, delta, run_seed, progress)
        demos.append(demo)
        expert_est.append(est)
        mdps.append(demo.mdp)
        explorations.append(result)
    pcs, pc_est = [], []
    for i, pc in enumerate(policy_comparisons):
        comparison, occupancies = _estimate_policy_comparison(i, pc, space)
        pcs.append(comparison)
        pc_est.append(occupancies)
    fs = FeasibleSet(space, demos, trajectory_comparisons, pcs, labels)
    return EstimatedFeasibleSet(
        feasible_set=fs,
        expert_occupancies=tuple(expert_est),
        demonstration_mdps=tuple(mdps),
        explorations=tuple(explorations),
        policy_comparison_occupancies=tuple(pc_est),
    )


def _sequence(items: object, name: str) -> list:
    """A list or tuple of feedback data (a single item or a string is refused: it is not a sequence of them)."""
    if not isinstance(items, (list, tuple)):
        raise InputDataError(f"{name}: expected a list of data, got {type(items).__name__}")
    return list(items)


def _estimate_demonstration(i: int, dd: "DemonstrationData", space: RewardSpace, delta: float, run_seed: int,
                            progress: bool) -> tuple[Demonstration, OccupancyEstimate, "ExplorationResult | None"]:
    """Demonstration ``i``: the expert's empirical occupancy and the MDP (given, explored by RF-Express or
    from an earlier exploration)."""
    name = feedback_label("demonstration", i)
    shape = tuple(space.shape)
    dt, dev = space.dtype, space.device
    if not isinstance(dd, DemonstrationData):
        raise InputDataError(f"{name}: expected DemonstrationData, got {type(dd).__name__}")
    est = empirical_occupancy(as_trajectory_data(dd.expert, f"{name} expert dataset D_D,{i + 1}"),
                              shape=shape, dtype=dt, device=dev)
    result = dd.exploration
    if dd.model is not None:
        model = dd.model
        sizes = (model.horizon, model.n_states, model.n_actions)
        if sizes != shape:
            raise InputDataError(f"{name}: the forward model has (H, S, A)={sizes}, the reward space {shape}")
        result = rf_express(model, episodes=dd.episodes, epsilon=dd.epsilon, delta=delta, seed=run_seed,
                            progress=progress, device=dev)
    if result is not None:
        if tuple(result.visits.shape) != shape:
            raise InputDataError(
                f"{name}: the exploration has (H, S, A)={tuple(result.visits.shape)}, the reward space {shape}")
        mdp = TabularMDP(result.transitions.to(dev, dt), result.initial.to(dev, dt))
    else:
        if dd.mdp is None or dd.mdp.shape != shape:
            got = None if dd.mdp is None else dd.mdp.shape
            raise InputDataError(f"{name}: its MDP has (H, S, A)={got}, the reward space {shape}")
        mdp = dd.mdp.to(dev, dt)
    return Demonstration(mdp, est.occupancy, dd.t), est, result


def _estimate_policy_comparison(i: int, pc: "PolicyComparisonData", space: RewardSpace
                                ) -> tuple[PolicyComparison, tuple[OccupancyEstimate, OccupancyEstimate]]:
    """Policy comparison ``i``: both policies' empirical occupancies."""
    name = feedback_label("policy_comparison", i)
    shape, dt, dev = tuple(space.shape), space.dtype, space.device
    if not isinstance(pc, PolicyComparisonData):
        raise InputDataError(f"{name}: expected PolicyComparisonData, got {type(pc).__name__}")
    pref = empirical_occupancy(as_trajectory_data(pc.preferred, f"{name} preferred dataset"),
                               shape=shape, dtype=dt, device=dev)
    rej = empirical_occupancy(as_trajectory_data(pc.rejected, f"{name} rejected dataset"),
                              shape=shape, dtype=dt, device=dev)
    return PolicyComparison(pref.occupancy, rej.occupancy, pc.t), (pref, rej)


def audit_from_data(
    d1: TrajectoryData | tuple[Tensor, Tensor],
    d2: TrajectoryData | tuple[Tensor, Tensor],
    *,
    space: RewardSpace,
    demonstrations: Sequence[DemonstrationData] = (),
    trajectory_comparisons: TrajectoryComparisons | Sequence[TrajectoryComparison] = (),
    policy_comparisons: Sequence[PolicyComparisonData] = (),
    x: Tensor | float | Sequence[float] | None = None,
    rewards: Sequence[Tensor] = (),
    method: str = "auto",
    config: SolverConfig | None = None,
    delta: float = 0.1,
    seed: int = 0,
    progress: bool = True,
    device: torch.device | str | None = None,
) -> DataAuditReport:
    """Rob-ReL (Algorithm 1) from data: ``x_hat``, ``I_hat`` and worst-case losses.

    Args:
        d1, d2: ``D^1, D^2``, rollouts ``(n, H)`` of ``pi^1, pi^2`` in the application environment.
        space, demonstrations, trajectory_comparisons, policy_comparisons, delta, seed:
            as in :func:`feasible_set_from_data`.
        x, rewards: estimates and rewards to audit (as in :func:`~robrel_torch.auditing.pipeline.audit`).
        method: ``"auto"`` (default, as in :func:`~robrel_torch.auditing.pipeline.audit`: the solver
            table's choice by size), ``"lp"`` (exact), ``"pdsm"`` or ``"pdhg"``.
        config: the solver's config (it names its solver under ``"auto"``).
        progress: progress bars on RF-Express runs; ``False`` for none.
        device: run on this device.

    Raises:
        InputDataError: malformed data (see :func:`feasible_set_from_data`).
        InfeasibleFeedbackError: the estimated feasible set is empty (the pipeline's feasibility
            check, or the LP).
    """
    est = feasible_set_from_data(space, demonstrations=demonstrations, trajectory_comparisons=trajectory_comparisons,
                                 policy_comparisons=policy_comparisons, delta=delta, seed=seed, progress=progress,
                                 device=device)
    sp = est.feasible_set.space
    shape = tuple(sp.shape)
    o1 = empirical_occupancy(as_trajectory_data(d1, "D1 (rollouts of pi1)"), shape=shape, dtype=sp.dtype,
                             device=sp.device)
    o2 = empirical_occupancy(as_trajectory_data(d2, "D2 (rollouts of pi2)"), shape=shape, dtype=sp.dtype,
                             device=sp.device)
    rep = audit(est.feasible_set, o1.occupancy, o2.occupancy, x, rewards=rewards, method=method, config=config)
    return DataAuditReport(
        x_hat=float(rep.x_robust),
        uninformativeness=float(rep.uninformativeness),
        m_hat=float(rep.m),
        M_hat=float(rep.M),
        report=rep,
        estimated=est,
        d_pi1=o1,
        d_pi2=o2,
    )
