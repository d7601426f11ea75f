"""Certified bounds: intervals that provably contain ``m`` and ``M``, whatever solver ran.

- Outer bounds (``m_lower``, ``M_upper``): weak duality, the best dual bound the solver reported, at any
  check or at the end (for the LP: its optimum widened by HiGHS' tolerance :data:`LP_VALUE_TOLERANCE`).
- Inner bounds (``m_upper``, ``M_lower``): ``<c, r>`` at feasible rewards: the solver's rewards moved
  towards the Slater point only as far as the exact constraints require
  (:func:`~robrel_torch.auditing.line_search.feasible_mix`), and the Slater point itself; the best
  over every check and the end.

:class:`CertifiedBounds` collects them while a solver runs (the certified-gap stopping rule,
:mod:`~robrel_torch.auditing.certified_gap`, feeds it at every check); :func:`certify_bounds` adds the
final results and freezes a :class:`Certificate`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import RobrelError
from ..model.feasible_set import FeasibleSet
from ..solvers.result import BoundResult
from .audit_report import worst_case_loss
from .line_search import bracket, holds as _holds, settle
from .slater_point import SlaterPoint

__all__ = ["Certificate", "CertifiedBounds", "LP_VALUE_TOLERANCE", "certify_bounds", "FINAL_ROUNDS"]

#: Relative tolerance of the LP backend's optimal values (HiGHS' default feasibility/optimality tolerances).
LP_VALUE_TOLERANCE = 1e-7
#: Rounds of the line search's grid on the final rewards (``GRID^-6``: ``beta*`` to ``6e-8`` of its bracket; the
#: checks take fewer).
FINAL_ROUNDS = 6


@dataclass(frozen=True, eq=False)
class Certificate:
    """Certified bounds: ``m in [m_lower, m_upper]`` and ``M in [M_lower, M_upper]``, provably.

    Attributes (``(*batch,)`` float64 tensors):
        m_lower, m_upper, M_lower, M_upper: the certified intervals; ``m_upper = +inf`` and
            ``M_lower = -inf`` where no feasible reward could be certified.
        gap: ``max(m_width, M_width)``.
        theta_min, theta_max: ``(*batch, k)`` the feasible rewards behind the inner bounds (NaN where none).
    """

    m_lower: Tensor
    m_upper: Tensor
    M_lower: Tensor
    M_upper: Tensor
    gap: Tensor
    theta_min: Tensor
    theta_max: Tensor

    @property
    def m_width(self) -> Tensor:
        """``(*batch,)`` the width ``m_upper - m_lower`` of the certified interval of ``m``."""
        return self.m_upper - self.m_lower

    @property
    def M_width(self) -> Tensor:
        """``(*batch,)`` the width ``M_upper - M_lower`` of the certified interval of ``M``."""
        return self.M_upper - self.M_lower

    def clamp(self, value: Tensor, sense: str) -> tuple[Tensor, Tensor]:
        """A solver's ``value (*batch,)`` of the ``sense`` bound (``"min"``: of ``m``) moved into its certified
        interval, float64, and where it came down to the inner bound (``m_upper``; ``M_lower`` for ``"max"``): there
        the certified reward (``theta_min``, ``theta_max``) attains it.  Never further from the exact bound than
        ``value``, since the interval contains it."""
        low, high = (self.m_lower, self.m_upper) if sense == "min" else (self.M_lower, self.M_upper)
        v = value.to(torch.float64)
        inner = v > high if sense == "min" else v < low
        return torch.minimum(torch.maximum(v, low), high), inner

    def worst_case_loss(self, x: Tensor | float) -> Tensor:
        """A certified upper bound on the worst-case loss: ``max(x - m_lower, M_upper - x)``, ``(*q, *batch)``."""
        x = torch.as_tensor(x, dtype=self.m_lower.dtype, device=self.m_lower.device)
        return worst_case_loss(x.reshape(tuple(x.shape) + (1,) * self.m_lower.dim()), self.m_lower, self.M_upper)


class CertifiedBounds:
    """The best certified bounds of ``min`` / ``max <c, r>`` over ``fs`` seen so far (mutable; see the module docstring).

    Args:
        fs: the feasible set (single or a batch).
        c: ``(*batch, H, S, A)`` the objective.
        point: the Slater point (``None``, or an element with negative slack: only rewards feasible
            as they are give inner bounds there).
    """

    def __init__(self, fs: FeasibleSet, c: Tensor, point: SlaterPoint | None) -> None:
        self.fs = fs
        batch, dev = fs.batch_shape, fs.space.device
        self.ctheta = fs.space.pullback(c).to(torch.float64)
        inf = torch.full(batch, float("inf"), dtype=torch.float64, device=dev)
        self.m_lower, self.M_upper = -inf, inf.clone()
        self.inner = torch.stack([inf.clone(), -inf])  # (2, *batch): m_upper, M_lower
        self.theta = torch.full((2, *batch, fs.space.dim), float("nan"), dtype=fs.space.dtype, device=dev)
        self.point = point
        self.g_s = None
        if point is not None:
            theta_s = point.theta.to(dev, fs.space.dtype)
            with torch.no_grad():
                self.g_s = fs.values(theta_s).to(torch.float64)
            self._keep(theta_s.expand(2, *theta_s.shape), (point.slack >= 0).expand(2, *batch))

    def offer_outer(self, m_lower: Tensor, M_upper: Tensor) -> None:
        """Weak-duality bounds ``(*batch,)``: a lower bound on ``m`` and an upper bound on ``M``."""
        self.m_lower = torch.maximum(self.m_lower, m_lower.to(torch.float64))
        self.M_upper = torch.minimum(self.M_upper, M_upper.to(torch.float64))

    def offer_inner(self, theta: Tensor, rounds: int = FINAL_ROUNDS, target: float | None = None) -> None:
        """Rewards ``theta (2, *batch, k)`` for ``min`` and ``max``, made feasible (line search) where they are not.

        ``target``: when, even at the smallest ``beta`` the linear rows allow, some certified interval would
        stay wider than ``target``, skip the grid search and keep the chords' ``beta`` (feasible by convexity;
        two evaluations of the constraints in all).
        """
        fs = self.fs
        theta = theta.detach().to(fs.space.device, fs.space.dtype)
        if self.point is None:
            theta = fs.space.project(theta)
            self._keep(theta, _holds(fs, theta))
            return
        theta_s = self.point.theta.to(theta.dtype)
        theta, lo, hi = bracket(fs, theta, self.g_s)
        if target is not None and not bool((self._best_widths(theta, theta_s, lo) <= target).all()):
            rounds = 0
        mixed, _, ok = settle(fs, theta, theta_s, lo, hi, rounds=rounds)
        self._keep(mixed, ok)

    def _best_widths(self, theta: Tensor, theta_s: Tensor, lo: Tensor) -> Tensor:
        """``(2, *batch)`` lower bounds on the widths after offering ``theta``: along the segment the objective is
        linear and ``beta* >= lo``, so the new inner bound is no better than the segment's best over ``[lo, 1]``."""
        value = (self.ctheta * theta.to(torch.float64)).sum(-1)  # (2, *batch)
        slater = (self.ctheta * theta_s.to(torch.float64)).sum(-1).expand_as(value)
        at_lo = value + lo * (slater - value)
        best_min = torch.minimum(self.inner[0], torch.minimum(at_lo[0], slater[0]))
        best_max = torch.maximum(self.inner[1], torch.maximum(at_lo[1], slater[1]))
        return torch.stack([best_min - self.m_lower, self.M_upper - best_max])

    def _keep(self, theta: Tensor, ok: Tensor) -> None:
        """Keep the feasible rewards ``theta (2, *batch, k)`` (where ``ok``) that improve an inner bound."""
        value = (self.ctheta * theta.to(torch.float64)).sum(-1)  # (2, *batch)
        sign = torch.tensor([1.0, -1.0], dtype=torch.float64, device=value.device).view(2, *([1] * (value.dim() - 1)))
        better = ok & (sign * value < sign * self.inner)
        self.inner = torch.where(better, value, self.inner)
        self.theta = torch.where(better.unsqueeze(-1), theta.to(self.theta.dtype), self.theta)

    def widths(self) -> Tensor:
        """``(2, *batch)``: the widths of the certified intervals of ``m`` and ``M`` (``inf`` until both ends exist)."""
        return torch.stack([self.inner[0] - self.m_lower, self.M_upper - self.inner[1]])

    def certificate(self) -> Certificate:
        """The :class:`Certificate` of the bounds collected so far."""
        width = self.widths()
        return Certificate(m_lower=self.m_lower.clone(), m_upper=self.inner[0].clone(), M_lower=self.inner[1].clone(),
                           M_upper=self.M_upper.clone(), gap=width.amax(0), theta_min=self.theta[0].clone(),
                           theta_max=self.theta[1].clone())


def certify_bounds(fs: FeasibleSet, c: Tensor, lo: BoundResult, hi: BoundResult, point: SlaterPoint | None,
                   bounds: CertifiedBounds | None = None) -> Certificate:
    """The :class:`Certificate` of the solved bounds ``lo``, ``hi`` of ``<c (*batch, H, S, A), r>`` over ``fs``.

    ``bounds``: what the certified-gap rule collected during the solve (``None``: start afresh).

    Raises:
        RobrelError: a first-order solver reported no dual bound.
    """
    bounds = bounds or CertifiedBounds(fs, c, point)
    if lo.method == "lp":
        m, M = lo.value.to(torch.float64), hi.value.to(torch.float64)
        bounds.offer_outer(m - LP_VALUE_TOLERANCE * (1 + m.abs()), M + LP_VALUE_TOLERANCE * (1 + M.abs()))
    else:
        if lo.dual_bound is None or hi.dual_bound is None:
            raise RobrelError("certify: the solver reported no dual bound")
        bounds.offer_outer(lo.dual_bound, hi.dual_bound)
    bounds.offer_inner(torch.stack([lo.theta, hi.theta]))
    return bounds.certificate()
