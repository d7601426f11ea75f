"""The result type shared by every bound solver (PDSM and the exact LP)."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

__all__ = ["BoundResult", "SolverHistory"]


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


@dataclass(frozen=True, eq=False)
class BoundResult:
    """``min`` or ``max`` of ``<c, r>`` over the feasible set, for a batch of problems.

    Attributes:
        sense: ``"min"`` or ``"max"``.
        value: ``(*batch,)`` the bound ``<c, r_hat>`` (``m_hat`` or ``M_hat``).
        theta: ``(*batch, k)`` reward parameters attaining it (PDSM: the averaged iterate).
        reward: ``(*batch, H, S, A)`` the corresponding reward.
        multipliers: ``(*batch, n)`` Lagrange multipliers, ``>= 0`` (sign convention of the
            minimisation; for ``max`` they are those of ``min -<c, r>``).
        max_violation: ``(*batch,)`` largest constraint violation of ``theta``.
        status: ``"optimal"`` (LP), ``"converged"`` (stopping rule met) or ``"max_iterations"``.
        method: ``"lp"`` or ``"pdsm"``.
        iterations: iterations run (``None`` for the LP).
        seconds: wall-clock time of the solve.
        dual_bound: ``(*batch,)`` a bound on the true optimum from weak duality (a lower
            bound on ``m`` for ``min``, an upper bound on ``M`` for ``max``), or ``None``.
        history: :class:`SolverHistory` for iterative methods, else ``None``.
    """

    sense: str
    value: Tensor
    theta: Tensor
    reward: Tensor
    multipliers: Tensor
    max_violation: Tensor
    status: str
    method: str
    iterations: int | None
    seconds: float
    dual_bound: Tensor | None = None
    history: SolverHistory | None = None
