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

import warnings

from ..errors import InfeasibleFeedbackError, InputDataError, RobrelError, SlaterWarning
from ..model.feasible_set import FeasibleSet
from ..model.feedback import check_occupancy
from ..solvers.lp import lp_size, minimum_total_violation, slater_slack
from ..solvers.result import BoundResult, ProgressCallback
from ..solvers.table import METHODS, SolverConfig, choose_method, solve_bounds

__all__ = ["AuditReport", "Certificate", "RewardEstimate", "audit", "worst_case_loss",
           "FEASIBILITY_TOLERANCE", "FEASIBILITY_MODES"]

#: ``feasibility=`` modes of :func:`audit`.
FEASIBILITY_MODES = ("auto", "check", "skip", "relax", "relax-total")
#: ``feasibility="auto"`` runs the Slater-slack LP only below this many LP variables.
AUTO_LP_VARIABLES = 20_000
#: Slack below ``SLATER_TOLERANCE * H`` counts as "no strictly feasible reward".
SLATER_TOLERANCE = 1e-6
#: Relative tolerance of the LP backend's optimal values (HiGHS' default feasibility/optimality tolerances).
LP_VALUE_TOLERANCE = 1e-7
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
class Certificate:
    """Certified bounds: ``m in [m_lower, m_upper]`` and ``M in [M_lower, M_upper]``, provably.

    Outer bounds (``m_lower``, ``M_upper``) come from weak duality (the solver's ``dual_bound``;
    for the LP its optimum widened by its tolerance); inner bounds (``m_upper``, ``M_lower``)
    from feasible rewards ``theta_min``, ``theta_max``: the solver's rewards mixed with the most
    strictly feasible reward (the Slater point of slack ``xi``) just enough to satisfy every
    constraint.  ``None`` where no feasible reward could be certified.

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
        """A certified upper bound on the worst-case loss: ``max(x - m_lower, M_upper - x)``."""
        x = torch.as_tensor(x, dtype=self.m_lower.dtype, device=self.m_lower.device)
        return worst_case_loss(x.reshape(tuple(x.shape) + (1,) * self.m_lower.dim()), self.m_lower, self.M_upper)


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
        certificate: certified intervals (``certify=True``), else ``None``; then
            ``estimate_losses`` are the certified (outer) worst-case losses.
        slater_slack: the feasible set's Slater slack ``xi`` when it was computed, else ``None``.
        relaxation: ``(n,)`` threshold increases applied (``feasibility="relax..."`` on an
            empty feasible set), else ``None``.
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
    slater_slack: float | None = None
    relaxation: Tensor | None = None

    def worst_case_loss(self, x: Tensor | float) -> Tensor:
        """``max(x - m, M - x)`` for a tensor of estimates ``x (*q)`` -> ``(*q, *batch)``."""
        x = torch.as_tensor(x, dtype=self.m.dtype, device=self.m.device)
        return worst_case_loss(x.reshape(tuple(x.shape) + (1,) * self.m.dim()), self.m, self.M)


def audit(
    feasible_set: FeasibleSet,
    d_pi1: Tensor,
    d_pi2: Tensor,
    x: Tensor | float | Sequence[float] | None = None,
    *,
    rewards: Sequence[Tensor] = (),
    method: str = "auto",
    config: SolverConfig | None = None,
    device: torch.device | str | None = None,
    callback: ProgressCallback | None = None,
    certify: bool = False,
    feasibility: str = "auto",
) -> AuditReport:
    """Audit the policy preference ``J^pi1 - J^pi2`` over ``feasible_set``.

    Args:
        feasible_set: single, or a batch ``(B,)`` from :meth:`FeasibleSet.stack`.
        d_pi1, d_pi2: occupancies ``(H, S, A)`` (or ``(B, H, S, A)`` for a batch) of the
            compared policies in the application environment.
        x: estimates to audit (a number or a sequence); their worst-case losses are reported.
        rewards: rewards to audit, each theta ``(k,)`` or a tabular ``(H, S, A)`` reward
            (single feasible sets only).
        method: ``"auto"`` (default: the fastest solver for the problem's size, see
            :func:`choose_method`; a ``config`` names its solver), ``"pdsm"`` (the paper's
            primal-dual subgradient method), ``"lp"`` (exact, scipy HiGHS) or ``"pdhg"`` (a
            PDLP-style first-order method on the value-variable LP, for large problems).
            ``report.method`` says which ran.
        config: the solver's config (:class:`~robrel_torch.solvers.lp.LPConfig`, :class:`~robrel_torch.solvers.pdsm.PDSMConfig`
            or :class:`~robrel_torch.solvers.pdhg.PDHGConfig`); it names its solver under ``method="auto"``.
        callback: a :class:`~robrel_torch.solvers.result.SolverProgress` at every check of the solver.
        device: run on this device (``"cpu"``, ``"cuda"``); default: the feasible set's.
        certify: also compute a :class:`Certificate` (intervals that provably contain ``m`` and
            ``M``) and report the certified worst-case losses of ``x``.
        feasibility: before solving, decide whether the feasible set is empty and compute its
            Slater slack ``xi`` (an LP): ``"check"`` (raise :class:`InfeasibleFeedbackError` when
            empty, warn :class:`SlaterWarning` when ``xi ~ 0``), ``"auto"`` (default: check when
            the LP is small, ``<= 20,000`` variables, or when certifying), ``"skip"``,
            ``"relax"`` (on an empty set, audit the smallest uniform relaxation
            ``t_i + |xi|`` instead and report it) or ``"relax-total"`` (per constraint, the
            relaxation of least total violation).

    Raises:
        InfeasibleFeedbackError: the feasible set is empty (found by the check or the LP).
        InputDataError: shapes or values are malformed.
    """
    if feasibility not in FEASIBILITY_MODES:
        raise InputDataError(f"feasibility must be one of {FEASIBILITY_MODES}, got {feasibility!r}")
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
    fs, xi, theta_slater, relaxation = _check_feasibility(fs, feasibility, certify)
    if method not in METHODS:
        raise InputDataError(f"method must be one of {METHODS}, got {method!r}")
    if method == "auto":
        method = choose_method(fs, config)
    t0 = time.perf_counter()
    lo, hi = solve_bounds(fs, c, method=method, config=config, callback=callback)
    seconds = time.perf_counter() - t0
    m, M = lo.value.to(torch.float64), hi.value.to(torch.float64)
    if x is None:
        est = torch.zeros(0, dtype=torch.float64, device=m.device)
    else:
        est = torch.as_tensor(x, dtype=torch.float64).reshape(-1).to(m.device)
        if not torch.isfinite(est).all():
            raise InputDataError("x: estimates must be finite")
    certificate = _certificate(fs, c, lo, hi, method, xi, theta_slater) if certify else None
    if certificate is not None:
        losses = worst_case_loss(est.reshape((-1,) + (1,) * m.dim()), certificate.m_lower, certificate.M_upper)
    else:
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
                implied = float((space.pullback(c) * theta).sum())
            audited.append(RewardEstimate(theta=theta, x=implied, in_feasible_set=inside, max_violation=vio,
                                          values=vals, worst_case_loss=float(worst_case_loss(implied, m, M))))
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
        certificate=certificate,
        slater_slack=None if xi is None else (float(xi) if xi.dim() == 0 else xi.tolist()),
        relaxation=relaxation,
    )


def _slack(fs: FeasibleSet) -> tuple[Tensor, Tensor]:
    """Slater slack ``(*batch,)`` and the most strictly feasible reward ``(*batch, k)`` (LP per element)."""
    if fs.batch_shape == ():
        s = slater_slack(fs)
        return torch.tensor(s.xi, dtype=torch.float64), s.theta
    res = [slater_slack(fs[b]) for b in range(fs.batch_shape[0])]
    return torch.tensor([r.xi for r in res], dtype=torch.float64), torch.stack([r.theta for r in res])


def _check_feasibility(fs: FeasibleSet, mode: str, certify: bool):
    """Returns ``(feasible set to solve, xi or None, Slater point or None, relaxation or None)``."""
    if mode == "skip" and not certify:
        return fs, None, None, None
    if mode == "auto" and not certify and lp_size(fs) > AUTO_LP_VARIABLES:
        return fs, None, None, None
    xi, theta_s = _slack(fs)
    H = fs.space.shape[0]
    relaxation = None
    if bool((xi < -1e-9).any()):
        if mode in ("relax", "relax-total"):
            if fs.batch_shape != ():
                raise InputDataError("feasibility='relax': relax the audits of a batch one at a time")
            if mode == "relax":
                relaxation = torch.full((fs.n_constraints,), -float(xi), dtype=fs.space.dtype, device=fs.space.device)
            else:
                _, relaxation = minimum_total_violation(fs)
            warnings.warn(f"the feasible set is empty (Slater slack {float(xi):.4g}); auditing the relaxation "
                          f"t_i + delta_i with sum(delta) = {float(relaxation.sum()):.4g} instead", SlaterWarning,
                          stacklevel=3)
            fs = fs.with_thresholds(relaxation)
            xi, theta_s = _slack(fs)
        else:
            bad = [i for i, v in enumerate(xi.reshape(-1).tolist()) if v < -1e-9]
            where = "" if fs.batch_shape == () else f" (batch elements {bad})"
            raise InfeasibleFeedbackError(
                f"the feasible set is empty{where}: no reward in the box satisfies every constraint "
                f"(Slater slack {float(xi.min()):.4g} < 0); use feasibility='relax' to audit the smallest relaxation")
    if bool((xi < SLATER_TOLERANCE * H).any()):
        warnings.warn(f"the feasible set has no strictly feasible reward (Slater slack {float(xi.min()):.3g}): "
                      "the theorem's guarantees for PDSM do not apply", SlaterWarning, stacklevel=3)
    return fs, xi, theta_s, relaxation


def _make_feasible(fs: FeasibleSet, theta: Tensor, theta_s: Tensor, xi: Tensor) -> Tensor | None:
    """Mix ``theta (*batch, k)`` with the Slater point until every constraint holds (convexity); ``None`` if it fails."""
    with torch.no_grad():
        v = fs.violation(theta).to(torch.float64)
        x = xi.to(torch.float64).clamp_min(0)
        beta = torch.where(v > 0, v / (v + x).clamp_min(1e-300), torch.zeros_like(v))
        beta = torch.where((v > 0) & (x <= 0), torch.ones_like(v), beta).clamp(0, 1)
        for _ in range(60):
            mix = (1 - beta.unsqueeze(-1).to(theta.dtype)) * theta + beta.unsqueeze(-1).to(theta.dtype) * theta_s
            mix = fs.space.project(mix)
            ok = (fs.violation(mix) <= 0) & fs.space.contains(mix, 0.0)
            if bool(ok.all()):
                return mix
            beta = torch.where(ok, beta, torch.minimum(beta * 1.5 + 1e-12, torch.ones_like(beta)))
            if bool((beta >= 1).all()):
                break
        mix = (1 - beta.unsqueeze(-1).to(theta.dtype)) * theta + beta.unsqueeze(-1).to(theta.dtype) * theta_s
        ok = (fs.violation(mix) <= 1e-12) & fs.space.contains(mix, 1e-12)
        return mix if bool(ok.all()) else None


def _certificate(fs: FeasibleSet, c: Tensor, lo: BoundResult, hi: BoundResult, method: str, xi, theta_s) -> Certificate:
    ctheta = fs.space.pullback(c).to(torch.float64)
    if method == "lp":
        tol_m = LP_VALUE_TOLERANCE * (1 + lo.value.abs().to(torch.float64))
        tol_M = LP_VALUE_TOLERANCE * (1 + hi.value.abs().to(torch.float64))
        m_lower, M_upper = lo.value.to(torch.float64) - tol_m, hi.value.to(torch.float64) + tol_M
    else:
        if lo.dual_bound is None or hi.dual_bound is None:
            raise RobrelError("certify: the solver reported no dual bound")
        m_lower, M_upper = lo.dual_bound.to(torch.float64), hi.dual_bound.to(torch.float64)
    th_min = _make_feasible(fs, lo.theta, theta_s, xi) if theta_s is not None else None
    th_max = _make_feasible(fs, hi.theta, theta_s, xi) if theta_s is not None else None
    m_upper = None if th_min is None else (ctheta * th_min.to(torch.float64)).sum(-1)
    M_lower = None if th_max is None else (ctheta * th_max.to(torch.float64)).sum(-1)
    gap = None
    if m_upper is not None and M_lower is not None:
        gap = torch.maximum(m_upper - m_lower, M_upper - M_lower)
    return Certificate(m_lower=m_lower, m_upper=m_upper, M_lower=M_lower, M_upper=M_upper, gap=gap,
                       theta_min=th_min, theta_max=th_max)
