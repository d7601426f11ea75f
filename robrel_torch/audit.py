"""The audit: assessing a policy preference robustly (section 4-5 of the paper).

For the application ``x = J^pi1(r*) - J^pi2(r*)``, with ``c = d^pi1 - d^pi2``,

- ``m = min <c, r>`` and ``M = max <c, r>`` over the feasible set,
- the robust estimate ``x_robust = (M + m) / 2`` (Proposition 5.1),
- the uninformativeness ``I = (M - m) / 2`` (Proposition 5.2),
- the worst-case loss of any estimate ``x``: ``max_{r feasible} |x - <c, r>| = max(x - m, M - x)``.

An audited estimate can be a number ``x`` (what a trained reward model says) or a reward
(theta, or a tabular ``(H, S, A)`` reward): the report then gives the ``x`` it implies and
whether that reward lies in the feasible set.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from .errors import InputDataError
from .feasible import FeasibleSet
from .feedback import check_occupancy
from .lp import lp_bound
from .pdsm import PDSMConfig, pdsm_bounds
from .result import BoundResult

__all__ = ["AuditReport", "RewardEstimate", "audit", "worst_case_loss", "METHODS", "FEASIBILITY_TOLERANCE"]

METHODS = ("pdsm", "lp")
#: Tolerance of "lies in the feasible set" for audited rewards (box and every constraint).
FEASIBILITY_TOLERANCE = 1e-6


def worst_case_loss(x: Tensor | float, m: Tensor | float, M: Tensor | float) -> Tensor:
    """``max(x - m, M - x)``, broadcast over any shapes (differentiable in ``x``)."""
    x = torch.as_tensor(x, dtype=torch.float64) if not torch.is_tensor(x) else x
    return torch.maximum(x - m, M - x)


@dataclass(frozen=True, eq=False)
class RewardEstimate:
    """An audited reward.

    Attributes:
        theta: ``(k,)`` its parameters.
        x: the estimate it implies, ``<d^pi1 - d^pi2, r>``.
        in_feasible_set: the box and every constraint hold to :data:`FEASIBILITY_TOLERANCE`.
        max_violation: largest constraint violation (0 when all hold).
        values: ``(n,)`` every constraint value ``g_i`` (``<= 0`` satisfied), labelled by the
            feasible set's ``labels``.
        worst_case_loss: ``max(x - m, M - x)``.
    """

    theta: Tensor
    x: float
    in_feasible_set: bool
    max_violation: float
    values: Tensor
    worst_case_loss: float


@dataclass(frozen=True, eq=False)
class AuditReport:
    """Result of :func:`audit`; tensors are float64 with shape ``(*batch,)`` (``()`` for one audit).

    Attributes:
        m, M: the bounds ``m_hat``, ``M_hat``.
        x_robust: ``(M + m) / 2``.
        uninformativeness: ``(M - m) / 2``.
        reward_min, reward_max: ``(*batch, k)`` parameters of the rewards attaining ``m`` and ``M``.
        min_result, max_result: the solver results (diagnostics, multipliers, history).
        estimates: ``(q,)`` the audited numbers ``x``.
        estimate_losses: ``(q, *batch)`` their worst-case losses.
        reward_estimates: audited rewards, in order.
        method: the solver used.
        max_violation: ``(*batch,)`` the larger of the two rewards' maximum violation.
        seconds: wall-clock time of the solve (both bounds).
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

    def worst_case_loss(self, x: Tensor | float) -> Tensor:
        """``max(x - m, M - x)`` for a tensor of estimates ``x (*q)`` -> ``(*q, *batch)``."""
        x = torch.as_tensor(x, dtype=self.m.dtype, device=self.m.device)
        return worst_case_loss(x.reshape(tuple(x.shape) + (1,) * self.m.dim()), self.m, self.M)


def _stack_results(results: Sequence[BoundResult]) -> BoundResult:
    first = results[0]
    return BoundResult(
        sense=first.sense,
        value=torch.stack([r.value for r in results]),
        theta=torch.stack([r.theta for r in results]),
        reward=torch.stack([r.reward for r in results]),
        multipliers=torch.nn.utils.rnn.pad_sequence([r.multipliers for r in results], batch_first=True),
        max_violation=torch.stack([r.max_violation for r in results]),
        status=first.status,
        method=first.method,
        iterations=None,
        seconds=sum(r.seconds for r in results),
        dual_bound=torch.stack([r.dual_bound for r in results]),
    )


def solve_bounds(fs: FeasibleSet, c: Tensor, *, method: str = "pdsm", config: PDSMConfig | None = None,
                 progress=None) -> tuple[BoundResult, BoundResult]:
    """``(min, max)`` bound results of ``<c, r>`` over ``fs`` (single or batched) with ``method``."""
    if method not in METHODS:
        raise InputDataError(f"method must be one of {METHODS}, got {method!r}")
    if method == "pdsm":
        lo, hi = pdsm_bounds(fs, c, config, progress=progress)
        return lo, hi
    if fs.batch_shape == ():
        return lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
    los, his = [], []
    for b in range(fs.batch_shape[0]):
        los.append(lp_bound(fs[b], c[b], "min"))
        his.append(lp_bound(fs[b], c[b], "max"))
    return _stack_results(los), _stack_results(his)


def audit(
    feasible_set: FeasibleSet,
    d_pi1: Tensor,
    d_pi2: Tensor,
    x: Tensor | float | Sequence[float] | None = None,
    *,
    rewards: Sequence[Tensor] = (),
    method: str = "pdsm",
    config: PDSMConfig | None = None,
    device: torch.device | str | None = None,
    progress=None,
) -> AuditReport:
    """Audit the policy preference ``J^pi1 - J^pi2`` over ``feasible_set``.

    Args:
        feasible_set: single, or a batch ``(B,)`` from :meth:`FeasibleSet.stack`.
        d_pi1, d_pi2: occupancies ``(H, S, A)`` (or ``(B, H, S, A)`` for a batch) of the
            compared policies in the application environment.
        x: estimates to audit (a number or a sequence); their worst-case losses are reported.
        rewards: rewards to audit, each theta ``(k,)`` or a tabular ``(H, S, A)`` reward
            (single feasible sets only).
        method: ``"pdsm"`` (default) or ``"lp"`` (exact, scipy HiGHS).
        config: PDSM settings.
        device: run on this device (``"cpu"``, ``"cuda"``); default: the feasible set's.

    Raises:
        InfeasibleFeedbackError: (LP) the feasible set is empty.
        InputDataError: shapes or values are malformed.
    """
    fs = feasible_set if device is None else feasible_set.to(device)
    space = fs.space
    shape = tuple(space.shape)
    batch = fs.batch_shape
    d1 = torch.as_tensor(d_pi1)
    d2 = torch.as_tensor(d_pi2)
    for name, d in (("d_pi1", d1), ("d_pi2", d2)):
        if tuple(d.shape[-3:]) != shape or d.dim() not in (3, 3 + len(batch)):
            raise InputDataError(f"{name}: expected an occupancy of shape {batch + shape} or {shape}, got {tuple(d.shape)}")
        for row in d.reshape(-1, *shape):
            check_occupancy(row, name, shape)
    c = (d1.to(space.device, space.dtype) - d2.to(space.device, space.dtype)).expand(*batch, *shape).contiguous()
    t0 = time.perf_counter()
    lo, hi = solve_bounds(fs, c, method=method, config=config, progress=progress)
    seconds = time.perf_counter() - t0
    m, M = lo.value.to(torch.float64), hi.value.to(torch.float64)
    if x is None:
        est = torch.zeros(0, dtype=torch.float64, device=m.device)
    else:
        est = torch.as_tensor(x, dtype=torch.float64).reshape(-1).to(m.device)
        if not torch.isfinite(est).all():
            raise InputDataError("x: estimates must be finite")
    losses = worst_case_loss(est.reshape((-1,) + (1,) * m.dim()), m, M)
    audited = []
    if rewards:
        if batch:
            raise InputDataError("rewards: auditing rewards needs a single (unbatched) feasible set")
        for i, rew in enumerate(rewards):
            theta = space.parameters_of(rew)
            with torch.no_grad():
                vals = fs.values(theta)
                vio = float(vals.max().clamp_min(0)) if vals.numel() else 0.0
                inside = bool(space.contains(theta, FEASIBILITY_TOLERANCE)) and vio <= FEASIBILITY_TOLERANCE
                xi = float((space.pullback(c) * theta).sum())
            audited.append(RewardEstimate(theta=theta, x=xi, in_feasible_set=inside, max_violation=vio,
                                          values=vals, worst_case_loss=float(worst_case_loss(xi, m, M))))
    return AuditReport(
        m=m,
        M=M,
        x_robust=(M + m) / 2,
        uninformativeness=(M - m) / 2,
        reward_min=lo.theta,
        reward_max=hi.theta,
        min_result=lo,
        max_result=hi,
        estimates=est,
        estimate_losses=losses,
        reward_estimates=tuple(audited),
        method=method,
        max_violation=torch.maximum(lo.max_violation, hi.max_violation).to(torch.float64),
        seconds=seconds,
    )
