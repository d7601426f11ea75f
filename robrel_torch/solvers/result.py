"""What every bound solver returns and reports: :class:`BoundResult`, :class:`Status`, :class:`SolverProgress`."""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

__all__ = ["BoundResult", "SolverHistory", "HistoryRecorder", "SolverProgress", "ProgressCallback", "Status"]


class Status(str, enum.Enum):
    """How a solve ended (a ``str`` enum: ``Status.CONVERGED == "converged"`` and JSON writes the string)."""

    #: exact optimum (the LP)
    OPTIMAL = "optimal"
    #: the stopping rule was met for every problem of the batch
    CONVERGED = "converged"
    #: the iteration budget ran out first
    MAX_ITERATIONS = "max_iterations"
    #: the time limit ran out first
    TIME_LIMIT = "time_limit"
    #: the callback asked to stop (returned ``True``), e.g. a caller's own stopping rule
    STOPPED = "stopped"

    def __str__(self) -> str:  # f"{status}" prints the value, as a plain string would
        return self.value


@dataclass(frozen=True, eq=False)
class SolverProgress:
    """One progress record, passed to the ``callback`` of every solver at each check.

    Leading shape ``(P, *batch)``: ``P = len(senses)`` bounds of every problem of the batch.

    Attributes:
        method: the solver (``"lp"``, ``"pdsm"``, ``"pdhg"``).
        senses: the bounds solved, e.g. ``("min", "max")``.
        iteration: iterations done (the LP: problems solved).
        max_iterations: the budget (the LP: problems to solve).
        value: ``(P, *batch)`` objective ``<c, r>`` of the current best candidate reward.
        dual_bound: ``(P, *batch)`` best weak-duality bound so far (a lower bound on ``m`` for
            ``"min"``, an upper bound on ``M`` for ``"max"``).
        violation: ``(P, *batch)`` the candidate's exact maximum constraint violation.
        theta: ``(P, *batch, k)`` the candidate reward parameters.
        seconds: wall-clock time since the solve started.
    """

    method: str
    senses: tuple[str, ...]
    iteration: int
    max_iterations: int
    value: Tensor
    dual_bound: Tensor
    violation: Tensor
    theta: Tensor
    seconds: float


#: The one callback type every solver accepts.  Returning ``True`` asks the solver to stop at this check
#: (``Status.STOPPED``; the LP, which solves every problem exactly, ignores it); ``None`` / ``False`` let it go on.
ProgressCallback = Callable[[SolverProgress], "bool | None"]


@dataclass(frozen=True, eq=False)
class SolverHistory:
    """Cheap trace of an iterative solve, recorded every ``record_every`` iterations.

    Attributes:
        iteration: ``(T,)`` iteration counts at which the trace was recorded.
        objective: ``(T, *batch)`` objective ``<c, r>`` (paper schedule: of the averaged
            iterate; adaptive: of the current iterate).
        violation: ``(T, *batch)`` exact maximum constraint violation (paper: of the averaged
            iterate at every record; adaptive: of the current iterate at the checks, NaN between).
        theta: ``(T, *batch, k)`` the current (not averaged) primal iterate, for plots.
    """

    iteration: Tensor
    objective: Tensor
    violation: Tensor
    theta: Tensor


class HistoryRecorder:
    """Collects a :class:`SolverHistory` while a solver runs (mutable; :meth:`history` freezes it)."""

    def __init__(self) -> None:
        self.iteration: list[int] = []
        self.objective: list[Tensor] = []
        self.violation: list[Tensor] = []
        self.theta: list[Tensor] = []
        self._stacked: tuple[Tensor, Tensor, Tensor, Tensor] | None = None

    def record(self, it: int, objective: Tensor, violation: Tensor, theta: Tensor, *, fresh: bool = False) -> None:
        """Append a record; ``fresh``: the caller never changes these tensors afterwards (made for the record, or
        constant), so they are kept as they are instead of copied."""
        keep = (lambda t: t.detach()) if fresh else (lambda t: t.detach().clone())
        self.iteration.append(it)
        self.objective.append(keep(objective))
        self.violation.append(keep(violation))
        self.theta.append(keep(theta))
        self._stacked = None

    def set_violation(self, it: int, violation: Tensor) -> None:
        """Fill in the violation of the record of iteration ``it``, if there is one (it is last)."""
        if self.iteration and self.iteration[-1] == it:
            self.violation[-1] = violation.detach().clone()
            self._stacked = None

    def history(self, index: int | None = None) -> SolverHistory:
        """The history, or that of problem ``index`` of the leading axis of every record.

        The records are stacked once and every ``index`` is a view of them: a solver's results (one per
        sense) share one copy of the trace, which for a large batch is the largest tensor of the solve."""
        if self._stacked is None:
            self._stacked = (torch.tensor(self.iteration), torch.stack(self.objective), torch.stack(self.violation),
                             torch.stack(self.theta))
        it, obj, vio, th = self._stacked
        if index is not None:
            obj, vio, th = obj[:, index], vio[:, index], th[:, index]
        return SolverHistory(it, obj, vio, th)


@dataclass(frozen=True, eq=False)
class BoundResult:
    """``min`` or ``max`` of ``<c, r>`` over the feasible set, for a batch of problems.

    Attributes:
        sense: ``"min"`` or ``"max"``.
        value: ``(*batch,)`` the bound ``<c, r_hat>`` (``m_hat`` or ``M_hat``).
        theta: ``(*batch, k)`` reward parameters attaining it (PDSM: the best iterate).
        reward: ``(*batch, H, S, A)`` the corresponding reward.
        multipliers: ``(*batch, n)`` Lagrange multipliers, ``>= 0`` (sign convention of the
            minimisation; for ``max`` they are those of ``min -<c, r>``).
        max_violation: ``(*batch,)`` largest constraint violation of ``theta``.
        status: a :class:`Status`.
        method: ``"lp"``, ``"pdsm"`` or ``"pdhg"``.
        iterations: iterations run (``None`` for the LP).
        seconds: wall-clock time of the solve.
        dual_bound: ``(*batch,)`` a bound on the true optimum from weak duality (a lower
            bound on ``m`` for ``min``, an upper bound on ``M`` for ``max``; the LP: its optimum).
        history: :class:`SolverHistory` for PDSM, else ``None``.
        member_iterations: ``(*batch,)`` int64, the iterations each problem ran before it met the stopping
            rule and was frozen (batched first-order solves stop each problem on its own; ``iterations``
            is the most of them), or ``None`` (the LP, the paper schedule).
    """

    sense: str
    value: Tensor
    theta: Tensor
    reward: Tensor
    multipliers: Tensor
    max_violation: Tensor
    status: Status
    method: str
    iterations: int | None
    seconds: float
    dual_bound: Tensor
    history: SolverHistory | None = None
    member_iterations: Tensor | None = None
