"""Certified bounds: intervals that provably contain ``m`` and ``M``, whatever solver ran.

Outer bounds (``m_lower``, ``M_upper``) come from weak duality: the solver's ``dual_bound``
(for the LP, its optimum widened by HiGHS' tolerance :data:`LP_VALUE_TOLERANCE`).  Inner bounds
(``m_upper``, ``M_lower``) come from feasible rewards: the solver's rewards mixed with the most
strictly feasible reward (the Slater point, of slack ``xi``) just enough to satisfy every
constraint (:func:`make_feasible`, by convexity of the feasible set).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import RobrelError
from ..model.feasible_set import FeasibleSet
from ..solvers.result import BoundResult
from .audit_report import worst_case_loss
from .feasibility import Feasibility

__all__ = ["Certificate", "LP_VALUE_TOLERANCE", "make_feasible", "certify_bounds"]

#: Relative tolerance of the LP backend's optimal values (HiGHS' default feasibility/optimality tolerances).
LP_VALUE_TOLERANCE = 1e-7


@dataclass(frozen=True, eq=False)
class Certificate:
    """Certified bounds: ``m in [m_lower, m_upper]`` and ``M in [M_lower, M_upper]``, provably.

    ``None`` where no feasible reward could be certified.

    Attributes (``(*batch,)`` tensors):
        m_lower, m_upper, M_lower, M_upper: the certified intervals.
        gap: ``max(m_upper - m_lower, M_upper - M_lower)``.
        theta_min, theta_max: ``(*batch, k)`` the feasible rewards behind the inner bounds.
    """

    m_lower: Tensor
    m_upper: Tensor | None
    M_lower: Tensor | None
    M_upper: Tensor
    gap: Tensor | None
    theta_min: Tensor | None
    theta_max: Tensor | None

    def worst_case_loss(self, x: Tensor | float) -> Tensor:
        """A certified upper bound on the worst-case loss: ``max(x - m_lower, M_upper - x)``, ``(*q, *batch)``."""
        x = torch.as_tensor(x, dtype=self.m_lower.dtype, device=self.m_lower.device)
        return worst_case_loss(x.reshape(tuple(x.shape) + (1,) * self.m_lower.dim()), self.m_lower, self.M_upper)


def make_feasible(fs: FeasibleSet, theta: Tensor, theta_s: Tensor, xi: Tensor) -> Tensor | None:
    """Mix ``theta (*batch, k)`` with the Slater point ``theta_s`` (slack ``xi (*batch,)``) until every
    constraint holds exactly (convexity); ``None`` if that fails."""
    with torch.no_grad():
        v = fs.violation(theta).to(torch.float64)
        x = xi.to(torch.float64).clamp_min(0)
        beta = torch.where(v > 0, v / (v + x).clamp_min(1e-300), torch.zeros_like(v))
        beta = torch.where((v > 0) & (x <= 0), torch.ones_like(v), beta).clamp(0, 1)

        def mix(b: Tensor) -> Tensor:
            w = b.unsqueeze(-1).to(theta.dtype)
            return (1 - w) * theta + w * theta_s

        for _ in range(60):
            cand = fs.space.project(mix(beta))
            ok = (fs.violation(cand) <= 0) & fs.space.contains(cand, 0.0)
            if bool(ok.all()):
                return cand
            beta = torch.where(ok, beta, torch.minimum(beta * 1.5 + 1e-12, torch.ones_like(beta)))
            if bool((beta >= 1).all()):
                break
        cand = mix(beta)
        ok = (fs.violation(cand) <= 1e-12) & fs.space.contains(cand, 1e-12)
        return cand if bool(ok.all()) else None


def certify_bounds(fs: FeasibleSet, c: Tensor, lo: BoundResult, hi: BoundResult, feasibility: Feasibility) -> Certificate:
    """The :class:`Certificate` of the solved bounds ``lo``, ``hi`` of ``<c (*batch, H, S, A), r>`` over ``fs``.

    ``feasibility`` must hold the Slater slack and point (``check_feasibility(..., certify=True)``).

    Raises:
        RobrelError: a first-order solver reported no dual bound.
    """
    ctheta = fs.space.pullback(c).to(torch.float64)
    if lo.method == "lp":
        tol_m = LP_VALUE_TOLERANCE * (1 + lo.value.abs().to(torch.float64))
        tol_M = LP_VALUE_TOLERANCE * (1 + hi.value.abs().to(torch.float64))
        m_lower, M_upper = lo.value.to(torch.float64) - tol_m, hi.value.to(torch.float64) + tol_M
    else:
        if lo.dual_bound is None or hi.dual_bound is None:
            raise RobrelError("certify: the solver reported no dual bound")
        m_lower, M_upper = lo.dual_bound.to(torch.float64), hi.dual_bound.to(torch.float64)
    theta_s, xi = feasibility.slater_point, feasibility.slack
    th_min = make_feasible(fs, lo.theta, theta_s, xi) if theta_s is not None else None
    th_max = make_feasible(fs, hi.theta, theta_s, xi) if theta_s is not None else None
    m_upper = None if th_min is None else (ctheta * th_min.to(torch.float64)).sum(-1)
    M_lower = None if th_max is None else (ctheta * th_max.to(torch.float64)).sum(-1)
    gap = None
    if m_upper is not None and M_lower is not None:
        gap = torch.maximum(m_upper - m_lower, M_upper - M_lower)
    return Certificate(m_lower=m_lower, m_upper=m_upper, M_lower=M_lower, M_upper=M_upper, gap=gap,
                       theta_min=th_min, theta_max=th_max)
