"""Assessing a trajectory preference (the paper's table 2): ``x = G(omega1; r) - G(omega2; r)``.

The loss of an estimate ``x`` is ``|x - (G(omega1; r) - G(omega2; r))|``; since
``G(omega; r) = <d^omega, r>`` with the indicator occupancy ``d^omega``
(:func:`~robrel_torch.model.trajectory_occupancy.trajectory_occupancy`), the application is the
objective ``c = d^omega1 - d^omega2`` and everything of the policy audit carries over: ``m``, ``M``,
the robust estimate ``(M + m) / 2``, the uninformativeness ``(M - m) / 2`` and the worst-case
loss ``max(x - m, M - x)`` of any estimate (certified under ``certify=True``).
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet, require_feasible_set
from ..model.feedback import Trajectory
from ..model.tensor_input import as_tensor
from ..model.trajectory_occupancy import trajectory_occupancy
from ..solvers.result import ProgressCallback
from ..solvers.table import SolverConfig
from .audit_report import AuditReport
from .pipeline import audit_objective, check_audit_arguments

__all__ = ["TrajectoryLike", "trajectory_objective", "audit_trajectories"]

#: A trajectory: a :class:`~robrel_torch.model.feedback.Trajectory`, or ``(states, actions)`` index
#: tensors ``(H,)`` (or ``(B, H)``: one trajectory per element of a batch of feasible sets).
TrajectoryLike = Trajectory | tuple[Tensor, Tensor]


def _indices(omega: TrajectoryLike, name: str) -> tuple[Tensor, Tensor]:
    if isinstance(omega, Trajectory):
        return omega.states, omega.actions
    if isinstance(omega, (tuple, list)) and len(omega) == 2:
        return as_tensor(omega[0], f"{name} states"), as_tensor(omega[1], f"{name} actions")
    raise InputDataError(f"{name}: expected a Trajectory or a pair (states, actions) of index tensors, "
                         f"got {type(omega).__name__}")


def trajectory_objective(fs: FeasibleSet, omega1: TrajectoryLike, omega2: TrajectoryLike) -> Tensor:
    """``c = d^omega1 - d^omega2``: ``(H, S, A)`` for single trajectories, ``(B, H, S, A)`` for ``(B, H)`` ones
    (which need a batch ``(B,)`` of feasible sets), in the space's dtype and device."""
    space = require_feasible_set(fs, "trajectory_objective").space
    parts = []
    for name, omega in (("omega1", omega1), ("omega2", omega2)):
        st, ac = _indices(omega, name)
        parts.append(trajectory_occupancy(st, ac, space.shape, dtype=space.dtype, device=space.device, name=name))
    d1, d2 = parts
    if d1.shape != d2.shape:
        raise InputDataError(f"omega1, omega2: shapes differ ({tuple(d1.shape[:-3])} and {tuple(d2.shape[:-3])} "
                             "trajectories)")
    if d1.dim() == 4 and (d1.shape[0],) != fs.batch_shape:
        raise InputDataError(f"omega1, omega2: {d1.shape[0]} trajectories each, for a feasible set of batch shape "
                             f"{fs.batch_shape}")
    return d1 - d2


def audit_trajectories(
    feasible_set: FeasibleSet,
    omega1: TrajectoryLike,
    omega2: TrajectoryLike,
    x: Tensor | float | Sequence[float] | None = None,
    *,
    rewards: Sequence[Tensor] = (),
    method: str = "auto",
    config: SolverConfig | None = None,
    device: torch.device | str | None = None,
    callback: ProgressCallback | None = None,
    certify: bool = False,
    feasibility: str = "auto",
    names: Sequence[str] | None = None,
) -> AuditReport:
    """Audit the trajectory preference ``G(omega1) - G(omega2)`` over ``feasible_set``.

    ``omega1``, ``omega2``: :class:`~robrel_torch.model.feedback.Trajectory` objects or
    ``(states, actions)`` index tensors ``(H,)`` (``(B, H)`` for a batch ``(B,)`` of feasible sets).
    Every other argument as for :func:`~robrel_torch.auditing.pipeline.audit`: the report's ``m``
    and ``M`` bound the return difference, ``estimate_losses`` are the worst-case losses of ``x``
    (certified ones with ``certify=True``) and each audited reward's ``x`` is its return difference.
    """
    check_audit_arguments(feasible_set, rewards, certify, names, config=config)
    fs = feasible_set if device is None else feasible_set.to(device)
    c = trajectory_objective(fs, omega1, omega2)
    return audit_objective(fs, c, x, rewards=rewards, method=method, config=config, callback=callback,
                           certify=certify, feasibility=feasibility, names=names)
