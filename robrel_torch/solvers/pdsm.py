"""Primal-dual subgradient method (PDSM: the paper's PDSM-MIN, Algorithm 2, and PDSM-MAX, Algorithm 3) on autograd.

For the bound ``m = min <c, r>`` over the feasible set the Lagrangian is

    L(theta, lambda) = <c, r(theta)> + sum_i lambda_i g_i(theta),      lambda >= 0,

and PDSM alternates a projected subgradient step in ``theta`` (onto the reward box) and one
in ``lambda`` (onto ``D+ = {lambda >= 0, ||lambda||_2 <= s}``); the reward set may also be an L2 ball
(its projection and support function come from the reward space), starting from
``theta_0 = 0`` (projected onto the box) and ``lambda_0 = 0``.  ``M`` is ``-min <-c, r>``,
which is PDSM-MAX (appendix F.1) with ``lambda <= 0`` mirrored.  Both bounds, and any batch of feasible
sets, run as one batch ``(P, *batch)`` with ``P = 2``.

Gradients come from autograd.  The max-over-policies term of a demonstration constraint,
``J*(r)``, is :func:`~robrel_torch.model.mdp.optimal_return`, whose manual backward is the optimal
policy's occupancy ``d^{pi*}`` (appendix F.2).

Two schedules:

``"paper"``
    PDSM-MIN / PDSM-MAX literally (:func:`_paper`): a fixed step ``alpha`` for both variables, radius
    ``s`` (:func:`theorem_parameters` gives the theorem's values), the plain average of
    all iterates, ``K`` iterations.  On random problems it is far from converged after
    thousands of iterations (the constraint kinks make the iterates chatter).

``"adaptive"`` (default, :mod:`~robrel_torch.solvers.pdsm_adaptive`)
    The same Lagrangian, with three changes that make it accurate:

    1. *Subgradient cuts.*  Each subgradient ``d^{pi*}`` met by the method is kept as
       the linear cut ``<d^{pi*} - d^E, r> <= t``, valid on the whole feasible set since
       ``J* >= <d^pi, r>`` for every policy.  The primal-dual iteration runs on the
       Lagrangian with ``J*`` replaced by the max over the collected cuts; every
       ``check_every`` iterations the exact ``J*`` (backward induction) at the current
       and averaged iterates adds the cuts they violate.  With finitely many
       deterministic policies this converges to the exact bounds.
    2. *Scaled steps with extrapolation and restarts.*  Objective and constraints are
       divided by their gradient norms; steps ``tau = eta / (omega ||J||)`` and
       ``sigma = eta omega / ||J||`` (``||J||`` by power iteration, ``omega`` a primal
       weight started at ``1 / diameter(box)``); the dual step uses the extrapolated
       constraint value ``2 g_k - g_{k-1}`` (Chambolle-Pock; a large batch runs the two products of
       an iteration on float32 rows, see :data:`~robrel_torch.solvers.linear_part.FLOAT32_FROM`); at every check the
       method restarts from the better of the current and averaged iterates and
       re-balances ``omega`` (as PDLP does).
    3. *A stopping rule*: stop when the returned reward's exact constraint violation and
       its weak-duality gap are both below ``tol * H`` (see :class:`PDSMConfig`).

Weak duality gives a certified bound whatever the convergence: for ``lambda >= 0``,
``min_theta L(theta, lambda) <= m``; for the cut Lagrangian (a relaxation of the feasible
set) this minimum is a closed form over the box.  It is reported as ``dual_bound``
(a lower bound on ``m`` for ``min``, an upper bound on ``M`` for ``max``).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, fields
from typing import Sequence

import torch
from torch import Tensor

from ..errors import ConvergenceWarning, InputDataError
from ..model.feasible_set import FeasibleSet
from .pdsm_adaptive import PDSMState, adaptive_schedule, project_dual, violation
from ..model.scalar_input import check_choice, check_flag, check_int, check_real
from .result import BoundResult, HistoryRecorder, ProgressCallback, SolverProgress, Status
from .shared import check_objective, check_senses, sense_signs

__all__ = ["PDSMConfig", "PDSMState", "pdsm_bounds", "pdsm_bound", "pdsm_solve", "theorem_parameters",
           "TheoremParameters"]

SCHEDULES = ("adaptive", "paper")


@dataclass(frozen=True)
class PDSMConfig:
    """Settings of :func:`pdsm_bounds` (unknown keys are rejected by :meth:`from_dict`).

    Attributes:
        iterations: maximum number of iterations ``K`` (the paper's ``K`` with ``"paper"``).
        schedule: ``"adaptive"`` (default) or ``"paper"``.
        step_size: ``"paper"``: the fixed step ``alpha`` (default 0.01, the paper's
            experiment).  ``"adaptive"``: the step ``eta`` of the scaled iteration (default 0.9;
            ``tau sigma ||J||^2 = eta^2 < 1``).
        radius: ``s``, the bound on ``||lambda||_2``.  ``"paper"``: default ``1e3``.
            ``"adaptive"``: on the rescaled multipliers, default ``1e6`` (in effect unbounded).
        tol: tolerance, in units of ``H`` (``fs.space.tolerance_unit()``: ``H * min(1, spread)``, ``H`` for
            rewards in ``[0, 1]``), on the returned reward's exact violation and its weak-duality gap: the
            adaptive schedule stops when both are below ``tol * H``; the paper's (no stopping rule) warns when
            either is above it.
        check_every: iterations between two checks (stopping rule, new cuts, restarts); 50 by default: on the
            seven families of :mod:`robrel_torch.testing.families` at (50, 4, 10) it converged on all, where 100
            missed two in 50,000 iterations, in 0.77 of 100's time (median; ``benchmarks/bench_pdsm_checks.py``);
            20 failed to converge on three families at (20, 3, 8).
        record_every: iterations between two history records.
        history: keep the trace (:class:`~robrel_torch.solvers.result.SolverHistory`: ``(T, *batch, k)``
            iterates, for a batch of many audits the largest tensor of the solve, 85 MB for 256 audits of
            ``(6, 3, 5)`` to convergence); ``False``: no records, each result's ``history`` is ``None`` (the
            batch audits of :func:`~robrel_torch.io.named_audits.solve_audits`, which do not read it).
        restarts: adaptive only: restart from the better of current and average at every check.
        warn: emit :class:`ConvergenceWarning` when the tolerances are not met (both schedules).
    """

    iterations: int = 50000
    schedule: str = "adaptive"
    step_size: float | None = None
    radius: float | None = None
    tol: float = 2e-3
    check_every: int = 50
    record_every: int = 10
    history: bool = True
    restarts: bool = True
    warn: bool = True

    def __post_init__(self) -> None:
        check_choice(self.schedule, "schedule", SCHEDULES)
        for name in ("iterations", "check_every", "record_every"):
            object.__setattr__(self, name, check_int(getattr(self, name), name))
        for name in ("step_size", "radius"):
            object.__setattr__(self, name, check_real(getattr(self, name), name, optional=True))
        object.__setattr__(self, "tol", check_real(self.tol, "tol"))
        for name in ("history", "restarts", "warn"):
            check_flag(getattr(self, name), name)

    @classmethod
    def from_dict(cls, options: dict) -> "PDSMConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise InputDataError(f"unknown PDSM option(s) {unknown}; known: {sorted(known)}")
        return cls(**options)

    @classmethod
    def from_options(cls, iterations: int | None = None, step_size: float | None = None,
                     radius: float | None = None) -> "PDSMConfig":
        """Settings from a bundle's ``[solver]`` table or the command line.

        A given ``step_size`` (or ``radius``) is the paper's fixed step ``alpha`` (radius ``s``):
        it selects the ``"paper"`` schedule with ``K = iterations`` (default 1200, the paper's
        experiment).  Without them the adaptive schedule runs, ``iterations`` being its maximum.
        """
        if step_size is not None or radius is not None:  # the fields' checks refuse 2.5 or "7" (int() truncated)
            return cls.paper(iterations=1200 if iterations is None else iterations,
                             step_size=0.01 if step_size is None else step_size, radius=radius)
        return cls() if iterations is None else cls(iterations=iterations)

    @classmethod
    def paper(cls, iterations: int = 1200, step_size: float = 0.01, radius: float | None = None) -> "PDSMConfig":
        """The paper's experiment: fixed step ``alpha``, ``K`` iterations, no stopping rule."""
        return cls(iterations=iterations, schedule="paper", step_size=step_size, radius=radius)


@dataclass(frozen=True)
class TheoremParameters:
    """Theorem 5.1 choices: radius ``s``, step ``alpha`` and the iteration bound (up to its O-constant)."""

    radius: float
    step_size: float
    iterations: float


def theorem_parameters(epsilon: float, xi: float, shape: tuple[int, int, int], n_constraints: int) -> TheoremParameters:
    """``s = 4H/xi + sqrt((4H/xi)^2 + SAH/4)``, ``alpha = eps / (16 H (1 + s sqrt(n))^2)``.

    ``iterations`` is the theorem's bound
    ``H^{5/2}/(xi eps^2) (sqrt(SA) + sqrt(H)/xi) (1 + sqrt(H n (H/xi^2 + SA)))^2`` without
    its unspecified O-constant (take it as an order of magnitude).
    """
    H, S, A = shape
    if not (0 < epsilon <= 2 * H):
        raise InputDataError(f"epsilon must be in (0, 2H] = (0, {2 * H}], got {epsilon}")
    if not xi > 0:
        raise InputDataError(f"xi (Slater slack) must be > 0, got {xi}")
    s = 4 * H / xi + math.sqrt((4 * H / xi) ** 2 + S * A * H / 4)
    alpha = epsilon / (16 * H * (1 + s * math.sqrt(n_constraints)) ** 2)
    K = (H ** 2.5 / (xi * epsilon ** 2) * (math.sqrt(S * A) + math.sqrt(H) / xi)
         * (1 + math.sqrt(H * n_constraints * (H / xi ** 2 + S * A))) ** 2)
    return TheoremParameters(radius=s, step_size=alpha, iterations=K)


def _without_demonstrations(fs: FeasibleSet) -> FeasibleSet:
    return fs.without_demonstrations()


def pdsm_bounds(
    fs: FeasibleSet,
    c: Tensor,
    config: PDSMConfig | None = None,
    *,
    senses: Sequence[str] = ("min", "max"),
    callback: ProgressCallback | None = None,
) -> tuple[BoundResult, ...]:
    """``m`` and ``M`` (or the ``senses`` asked for) of ``<c, r>`` over ``fs``; see :func:`pdsm_solve`."""
    return pdsm_solve(fs, c, config, senses=senses, callback=callback)[0]


def pdsm_solve(
    fs: FeasibleSet,
    c: Tensor,
    config: PDSMConfig | None = None,
    *,
    senses: Sequence[str] = ("min", "max"),
    callback: ProgressCallback | None = None,
    state: "PDSMState | None" = None,
) -> tuple[tuple[BoundResult, ...], "PDSMState | None"]:
    """``m`` and ``M`` (or the ``senses`` asked for) of ``<c, r>`` over ``fs``, as one batched PDSM.

    Args:
        fs: feasible set, single or batched ``(B,)``.
        c: ``(*batch, H, S, A)`` objective in reward space (``d^pi1 - d^pi2``).
        config: :class:`PDSMConfig` (defaults: adaptive schedule).
        senses: which bounds; solved together along a leading axis ``P = len(senses)``.
        callback: called with a :class:`~robrel_torch.solvers.result.SolverProgress` at every check.

        state: adaptive schedule only: a :class:`PDSMState` from an earlier solve to warm start
            from (same sizes; comparisons may have been appended since).  Ignored when it
            does not fit.

    Returns:
        ``(results, state)``: one :class:`BoundResult` per sense, each with ``value (*batch,)``,
        and the state to warm start the next solve (``None`` for the paper schedule).
    """
    cfg = config or PDSMConfig()
    t0 = time.perf_counter()
    space = fs.space
    senses = check_senses(senses)
    c = check_objective(fs, c)
    sign = sense_signs(senses, space.dtype, space.device)
    c_theta = space.pullback(c)  # (*batch, k)
    obj = sign.view(-1, *([1] * len(fs.batch_shape)), 1) * c_theta.unsqueeze(0)  # (P, *batch, k): min <obj, theta>
    report = _Reporter(callback, senses, obj, cfg.iterations, t0)
    trace = HistoryRecorder() if cfg.history else None
    if cfg.schedule == "paper":
        theta, lam, dual, status, iterations = _paper(fs, obj, c_theta, cfg, report, trace)
        new_state, per_problem = None, None
    else:
        theta, lam, dual, status, iterations, new_state, per_problem = adaptive_schedule(
            fs, _without_demonstrations(fs), obj, c_theta, cfg, report, trace, state)
    vio = violation(fs, theta)
    if cfg.schedule == "adaptive" and status != Status.CONVERGED and cfg.warn:
        warnings.warn(
            f"PDSM stopped after {iterations} iterations without meeting tol={cfg.tol} x {fs.space.tolerance_unit():g} "
            f"(the tolerance unit, H = {fs.space.shape[0]} times min(1, reward spread)) "
            f"(max violation {float(vio.max()):.3g}); the bounds may be inaccurate",
            ConvergenceWarning,
            stacklevel=2,
        )
    if cfg.schedule == "paper" and cfg.warn:
        _warn_unconverged_paper(obj, theta, dual, vio, cfg, fs.space.tolerance_unit(), iterations)
    value = (c_theta.unsqueeze(0) * theta).sum(-1)
    seconds = time.perf_counter() - t0
    results = tuple(BoundResult(
        sense=sense, value=value[p], theta=theta[p], reward=space.reward(theta[p]), multipliers=lam[p],
        max_violation=vio[p], status=status, method="pdsm", iterations=iterations, seconds=seconds,
        dual_bound=sign[p] * dual[p], history=None if trace is None else trace.history(p),
        member_iterations=None if per_problem is None else per_problem[p]) for p, sense in enumerate(senses))
    return results, new_state


class _Reporter:
    """Sends a :class:`SolverProgress` to the callback (a no-op without one)."""

    def __init__(self, callback: ProgressCallback | None, senses: tuple[str, ...], obj: Tensor, total: int,
                 t0: float) -> None:
        self.callback, self.senses, self.obj, self.total, self.t0 = callback, senses, obj, total, t0
        self.sign = torch.tensor([1.0 if s == "min" else -1.0 for s in senses], dtype=obj.dtype, device=obj.device)

    def __call__(self, it: int, theta: Tensor, violation: Tensor, dual: Tensor | None) -> bool:
        """``theta (P, *batch, k)``, ``violation (P, *batch)``, ``dual (P, *batch)`` of the minimisation or ``None``;
        ``True`` when the callback asks to stop."""
        if self.callback is None:
            return False
        sgn = self.sign.view(-1, *([1] * (theta.dim() - 2)))
        value = sgn * (self.obj * theta).sum(-1)
        if dual is None:
            dual = torch.full_like(value, -math.inf)
        progress = SolverProgress(method="pdsm", senses=self.senses, iteration=it, max_iterations=self.total,
                                  value=value.detach(), dual_bound=(sgn * dual).detach(),
                                  violation=violation.detach(), theta=theta.detach(),
                                  seconds=time.perf_counter() - self.t0)
        return bool(self.callback(progress))


def _paper(fs: FeasibleSet, obj: Tensor, c_theta: Tensor, cfg: PDSMConfig, report: "_Reporter",
           trace: HistoryRecorder | None) -> tuple[Tensor, Tensor, Tensor, Status, int]:
    """PDSM-MIN (Algorithm 2) / PDSM-MAX (Algorithm 3): fixed step, plain average of ``r_0 .. r_K``."""
    space = fs.space
    n = fs.n_constraints
    alpha = 0.01 if cfg.step_size is None else float(cfg.step_size)
    radius = 1e3 if cfg.radius is None else float(cfg.radius)
    theta = space.project(torch.zeros_like(obj))
    lam = torch.zeros(*obj.shape[:-1], n, dtype=obj.dtype, device=obj.device)
    sum_theta = torch.zeros_like(theta)
    sum_lam = torch.zeros_like(lam)
    K, status = cfg.iterations, Status.MAX_ITERATIONS
    for it in range(K + 1):  # k = 0 .. K as in the paper; the average includes r_0 .. r_K
        sum_theta += theta
        sum_lam += lam
        if it == K:
            break
        th = theta.detach().requires_grad_(True)
        g = fs.values(th) if n else th.new_zeros(*th.shape[:-1], 0)
        lag = (obj * th).sum() + (lam * g).sum()
        (grad,) = torch.autograd.grad(lag, th)
        g = g.detach()
        if not (torch.isfinite(g).all() and torch.isfinite(grad).all()):
            raise InputDataError(f"PDSM: non-finite value at iteration {it} (check the inputs for inf/NaN)")
        theta = space.project(theta - alpha * grad)
        lam = project_dual(lam + alpha * g, radius)
        if trace is not None and ((it + 1) % cfg.record_every == 0 or it == 0):
            avg = sum_theta / (it + 1)
            trace.record(it + 1, (c_theta.unsqueeze(0) * avg).sum(-1), violation(fs, avg), theta)
        if (it + 1) % cfg.check_every == 0 and report.callback is not None:
            avg = (sum_theta + theta) / (it + 2)
            if report(it + 1, avg, violation(fs, avg), None):  # stop: the average of r_0 .. r_{it+1}
                sum_theta += theta
                sum_lam += lam
                K, status = it + 1, Status.STOPPED
                break
    avg_theta = sum_theta / (K + 1)
    avg_lam = sum_lam / (K + 1)
    # weak-duality bound of the true Lagrangian at avg_lam, linearised at the averaged iterate
    th = avg_theta.detach().requires_grad_(True)
    g = fs.values(th) if n else th.new_zeros(*th.shape[:-1], 0)
    lag = (obj * th).sum(-1) + (avg_lam * g).sum(-1)
    (grad,) = torch.autograd.grad(lag.sum(), th)
    dual = lag.detach() + space.min_linear(grad) - (grad * avg_theta).sum(-1)
    if trace is not None and not trace.iteration:
        trace.record(0, (c_theta.unsqueeze(0) * avg_theta).sum(-1), violation(fs, avg_theta), theta)
    return avg_theta, avg_lam, dual, status, K


def _warn_unconverged_paper(obj: Tensor, theta: Tensor, dual: Tensor, vio: Tensor, cfg: PDSMConfig, unit: float,
                            iterations: int) -> None:
    """A :class:`ConvergenceWarning` when the paper schedule's averaged reward ``theta (P, *batch, k)`` misses
    ``tol * unit`` (:meth:`~robrel_torch.model.rewards.RewardSpace.tolerance_unit`): its exact violation
    ``vio (P, *batch)`` or its gap to the weak-duality bound ``dual`` of the minimisation ``min <obj, theta>``."""
    gap = (obj * theta).sum(-1) - dual
    worst_violation, worst_gap, tolerance = float(vio.max()), float(gap.max()), cfg.tol * unit
    if not max(worst_violation, worst_gap) <= tolerance:
        warnings.warn(
            f"PDSM (paper schedule, fixed step) after {iterations} iterations: max violation "
            f"{worst_violation:.3g}, duality gap {worst_gap:.3g}, above tol={cfg.tol} x the tolerance unit = "
            f"{tolerance:.3g}; "
            "the bounds may be inaccurate", ConvergenceWarning, stacklevel=3)


def pdsm_bound(fs: FeasibleSet, c: Tensor, sense: str = "min", config: PDSMConfig | None = None) -> BoundResult:
    """One bound (``"min"`` or ``"max"``) by PDSM; see :func:`pdsm_bounds`."""
    return pdsm_bounds(fs, c, config, senses=(sense,))[0]
