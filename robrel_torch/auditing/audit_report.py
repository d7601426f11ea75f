"""What an audit reports: the bounds, the robust estimate, worst-case losses and audited rewards.

For the application ``x = J^pi1(r*) - J^pi2(r*)``, with ``c = d^pi1 - d^pi2``, ``m = min <c, r>``
and ``M = max <c, r>`` over the feasible set:

- the robust estimate ``x_robust = (M + m) / 2`` (Proposition 5.1),
- the uninformativeness ``I = (M - m) / 2`` (Proposition 5.2),
- the worst-case loss of any estimate ``x``: ``max_{r feasible} |x - <c, r>| = max(x - m, M - x)``
  (:func:`worst_case_loss`).

:func:`report_from_bounds` builds the :class:`AuditReport` from the two solver results, for
:func:`~robrel_torch.auditing.pipeline.audit` and
:meth:`~robrel_torch.training.auditor.RobustAuditor.report` alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet
from ..solvers.result import BoundResult
from .feasibility import Feasibility, reward_membership

if TYPE_CHECKING:
    from .certificate import Certificate
    from .slater_point import SlaterPoint

__all__ = ["AuditReport", "RewardEstimate", "worst_case_loss", "reward_estimate", "report_from_bounds",
           "certified_estimates"]


def worst_case_loss(x: Tensor | float, m: Tensor | float, M: Tensor | float) -> Tensor:
    """``max(x - m, M - x)``, broadcast over any shapes (differentiable in ``x``)."""
    x = x if torch.is_tensor(x) and x.dtype != torch.bool else _numbers(x)
    return torch.maximum(x - m, M - x)


def _numbers(x: object, dtype: torch.dtype = torch.float64, device: torch.device | None = None) -> Tensor:
    """Estimates ``x`` as a tensor (any shape), or an :class:`InputDataError` naming ``x``."""
    if isinstance(x, (str, bytes, bool)) or (isinstance(x, Tensor) and x.dtype == torch.bool):
        raise InputDataError(f"x: estimates must be numbers, got {x!r}")
    try:
        return torch.as_tensor(x, dtype=dtype, device=device)
    except (TypeError, ValueError, RuntimeError):
        raise InputDataError(f"x: estimates must be a number or a sequence of numbers, got {x!r}") from None


def read_estimates(x: Tensor | float | Sequence[float] | None) -> Tensor:
    """The audited numbers as ``(q,)`` float64 (``q = 0`` for none)."""
    if x is None:
        return torch.zeros(0, dtype=torch.float64)
    est = _numbers(x).reshape(-1)
    if not torch.isfinite(est).all():
        raise InputDataError("x: estimates must be finite")
    return est


@dataclass(frozen=True, eq=False)
class RewardEstimate:
    """An audited reward; tensors have the feasible set's batch shape ``(*batch,)`` (``()`` for one audit).

    Attributes:
        theta: ``(*batch, k)`` its parameters (one reward shared by a batch is expanded).
        x: ``(*batch,)`` float64, the estimate it implies, ``<d^pi1 - d^pi2, r>``.
        in_feasible_set: ``(*batch,)`` bool, the box and every constraint hold to
            :data:`~robrel_torch.auditing.feasibility.FEASIBILITY_TOLERANCE`.
        max_violation: ``(*batch,)`` largest constraint violation (0 when all hold).
        values: ``(*batch, n)`` every constraint value ``g_i`` (``<= 0`` satisfied), labelled by
            the feasible set's ``labels`` (padding constraints of a stacked batch are 0).
        worst_case_loss: ``(*batch,)`` float64, ``max(x - m, M - x)`` (under ``certify=True`` the certified
            ``max(x - m_lower, M_upper - x)``).
    """

    theta: Tensor
    x: Tensor
    in_feasible_set: Tensor
    max_violation: Tensor
    values: Tensor
    worst_case_loss: Tensor


@dataclass(frozen=True, eq=False)
class AuditReport:
    """Result of :func:`~robrel_torch.auditing.pipeline.audit`; tensors are float64 with shape ``(*batch,)``
    (``()`` for one audit).

    Attributes:
        m, M: the bounds ``m_hat``, ``M_hat``: the solver's values; with a ``certificate``, moved into the certified
            intervals (:meth:`~robrel_torch.auditing.certificate.Certificate.clamp`: a first-order solver stopped by
            the certified gap may return a value outside them, and the interval contains the exact bound).
        x_robust: ``(M + m) / 2``.
        uninformativeness: ``(M - m) / 2``.
        reward_min, reward_max: ``(*batch, k)`` parameters of the rewards attaining ``m`` and ``M`` (the certified
            feasible reward where ``m`` came down to the certificate's inner bound).
        min_result, max_result: the solver results (diagnostics, multipliers, history).
        estimates: ``(q,)`` the audited numbers ``x``.
        estimate_losses: ``(q, *batch)`` their worst-case losses.
        reward_estimates: audited rewards, in order.
        method: the solver that ran (``"lp"``, ``"pdsm"`` or ``"pdhg"``).
        max_violation: ``(*batch,)`` the larger of the two rewards' maximum violation.
        seconds: wall-clock time of the solve (both bounds, the whole batch).
        certificate: certified intervals (``certify=True``), else ``None``; then
            ``estimate_losses`` are the certified (outer) worst-case losses.
        slater_slack: ``(*batch,)`` the feasible set's Slater slack ``xi`` when it was computed, else ``None``
            (the exact LP's on small sets, the verified slack of the Slater point on large ones: a lower bound).
        relaxation: ``(n,)`` threshold increases applied (``feasibility="relax..."`` on an
            empty feasible set), else ``None``.
        slater: the :class:`~robrel_torch.auditing.slater_point.SlaterPoint` found by the feasibility step
            (``None`` when it computed nothing); pass it to ``audit(..., slater=)`` to reuse it.
    """

    m: Tensor
    M: Tensor
    x_robust: Tensor
    uninformativeness: Tensor
    reward_min: Tensor
    reward_max: Tensor
    min_result: BoundResult
    max_result: BoundResult
    estimates: Tensor
    estimate_losses: Tensor
    reward_estimates: tuple[RewardEstimate, ...]
    method: str
    max_violation: Tensor
    seconds: float
    certificate: Certificate | None = None
    slater_slack: Tensor | None = None
    relaxation: Tensor | None = None
    slater: SlaterPoint | None = None

    def worst_case_loss(self, x: Tensor | float) -> Tensor:
        """``max(x - m, M - x)`` for a tensor of estimates ``x (*q)`` -> ``(*q, *batch)``; with a ``certificate``
        the certified (outer) loss ``max(x - m_lower, M_upper - x)``, as in ``estimate_losses``."""
        x = _numbers(x, self.m.dtype, self.m.device)
        lower, upper = (self.m, self.M) if self.certificate is None else (self.certificate.m_lower,
                                                                          self.certificate.M_upper)
        return worst_case_loss(x.reshape(tuple(x.shape) + (1,) * self.m.dim()), lower, upper)


def reward_estimate(fs: FeasibleSet, c: Tensor, theta: Tensor, m: Tensor, M: Tensor) -> RewardEstimate:
    """Audit the reward ``theta (*batch, k)`` against ``fs`` for ``c (*batch, H, S, A)`` and the bounds ``m, M (*batch,)``."""
    values, violation, inside = reward_membership(fs, theta)
    with torch.no_grad():
        x = (fs.space.pullback(c) * theta).sum(-1).to(torch.float64)
        loss = worst_case_loss(x, m.to(torch.float64), M.to(torch.float64))
    return RewardEstimate(theta=theta, x=x, in_feasible_set=inside, max_violation=violation, values=values,
                          worst_case_loss=loss)


def certified_estimates(lo: BoundResult, hi: BoundResult, certificate: Certificate | None
                        ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """``(m, M, reward_min, reward_max, max_violation)`` of solved bounds: the solvers' values (float64), rewards
    and the larger violation; with a ``certificate``, each value moved into its certified interval and, where it
    came down to the inner bound, the certified feasible reward (violation 0) in place of the solver's."""
    if certificate is None:
        violation = torch.maximum(lo.max_violation, hi.max_violation).to(torch.float64)
        return lo.value.to(torch.float64), hi.value.to(torch.float64), lo.theta, hi.theta, violation
    m, inner_m = certificate.clamp(lo.value, "min")
    M, inner_M = certificate.clamp(hi.value, "max")
    reward_min = torch.where(inner_m.unsqueeze(-1), certificate.theta_min.to(lo.theta), lo.theta)
    reward_max = torch.where(inner_M.unsqueeze(-1), certificate.theta_max.to(hi.theta), hi.theta)
    violation = torch.maximum(torch.where(inner_m, 0.0, lo.max_violation.to(torch.float64)),
                              torch.where(inner_M, 0.0, hi.max_violation.to(torch.float64)))
    return m, M, reward_min, reward_max, violation


def report_from_bounds(
    lo: BoundResult,
    hi: BoundResult,
    *,
    estimates: Tensor,
    seconds: float,
    rewards: tuple[RewardEstimate, ...] = (),
    certificate: Certificate | None = None,
    feasibility: Feasibility | None = None,
) -> AuditReport:
    """The :class:`AuditReport` of the solved bounds ``lo`` (min) and ``hi`` (max).

    ``estimates (q,)`` float64 get their worst-case losses ``(q, *batch)`` (the certified ones
    when a ``certificate`` is given); ``feasibility`` supplies the Slater slack and relaxation.
    """
    m, M, reward_min, reward_max, violation = certified_estimates(lo, hi, certificate)
    est = estimates.to(device=m.device, dtype=torch.float64).reshape(-1)
    lower, upper = (m, M) if certificate is None else (certificate.m_lower, certificate.M_upper)
    losses = worst_case_loss(est.reshape((-1,) + (1,) * m.dim()), lower, upper)
    return AuditReport(
        m=m,
        M=M,
        x_robust=(M + m) / 2,
        uninformativeness=(M - m) / 2,
        reward_min=reward_min,
        reward_max=reward_max,
        min_result=lo,
        max_result=hi,
        estimates=est,
        estimate_losses=losses,
        reward_estimates=tuple(rewards),
        method=lo.method,
        max_violation=violation,
        seconds=float(seconds),
        certificate=certificate,
        slater_slack=None if feasibility is None else feasibility.slack,
        relaxation=None if feasibility is None else feasibility.relaxation,
        slater=None if feasibility is None else feasibility.slater,
    )
