"""Exact bounds by constraint generation (a cutting-plane method) for feasible sets of linear rows.

For a feasible set without demonstrations every constraint is a row ``<g_i, theta> <= t_i``
(comparisons pulled back to parameter space, or :class:`~robrel_torch.model.feedback.LinearFeedback`):
``10^5`` preference pairs over ``k = 384`` features are a ``(10^5, 384)`` matrix.  Only a few
hundred rows are active at an optimum, so :func:`cutting_plane_bounds` solves a small master problem
over an active set of rows (:mod:`~robrel_torch.solvers.master_problems`: a dense interior-point LP
for a box, a second-order cone program for an L2 ball), evaluates every row at its solution by one
matrix product, adds the ``rows_per_round`` most violated ones and repeats until no row is violated
by more than ``tol``.  The master is a relaxation, so its optimum never overshoots: on exit the
value is exact up to the solution's violation, at most ``tol``.

``dual_bound`` is a weak-duality bound valid for the whole set whatever the accuracy: with the
master's multipliers ``z >= 0`` (0 for every other row), ``min_theta <c + G^T z, theta> - <t, z>``
over the reward set, in closed form (:meth:`~robrel_torch.model.rewards.RewardSpace.min_linear`).
A bound whose rows all hold is ``status="optimal"`` only when its value also meets that bound to
:data:`EXACT_GAP`: a master problem stopped short of its optimum leaves a feasible but not minimal
reward, reported as ``"max_iterations"``.

:func:`slater_slack` is the same loop on the Slater problem ``max xi`` s.t. ``<g_i, theta> + xi <= t_i``
(``xi <= cap``): the feasibility step of an audit at this scale, for a box or a ball.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from ..errors import ConvergenceWarning, InfeasibleFeedbackError, InputDataError, RobrelError
from ..model.feasible_set import FeasibleSet
from .master_problems import solve_master
from .result import BoundResult, ProgressCallback, SolverProgress, Status
from .shared import check_objective, check_senses, sense_signs

__all__ = ["CuttingPlaneConfig", "cutting_plane_bounds", "slater_slack", "linear_rows", "EXACT_GAP"]

#: A bound is exact (``"optimal"``) when its value and its weak-duality bound differ by at most this, relative to
#: ``1 + |value|`` (at least 100 rounding units of the set's dtype).  Before this test a float32 set's master
#: problems, solved in float32 then, stopped short of their optimum, and one box bound was reported "optimal"
#: 0.016 above ``m``.
EXACT_GAP = 1e-7


@dataclass(frozen=True)
class CuttingPlaneConfig:
    """Settings of :func:`cutting_plane_bounds`.

    Attributes:
        tol: a row counts as violated when ``<g_i, theta> - t_i > tol`` (absolute, in the units of the
            constraint values); the loop ends when none is.
        rows_per_round: rows added to the master problem per round (the most violated ones).
        max_rounds: rounds per bound before giving up (``status="max_iterations"``).
        master_tol: the master problem's relative tolerance (residuals and duality gap).
        time_limit: seconds per bound, or ``None``.
    """

    tol: float = 1e-8
    rows_per_round: int = 400
    max_rounds: int = 200
    master_tol: float = 1e-10
    time_limit: float | None = None

    def __post_init__(self) -> None:
        for name in ("tol", "master_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputDataError(f"{name} must be a positive finite number, got {v!r}")
        for name in ("rows_per_round", "max_rounds"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InputDataError(f"{name} must be a positive integer, got {v!r}")
        if self.time_limit is not None and not (isinstance(self.time_limit, (int, float)) and self.time_limit > 0):
            raise InputDataError(f"time_limit must be a positive number of seconds, got {self.time_limit!r}")


def linear_rows(fs: FeasibleSet) -> tuple[Tensor, Tensor]:
    """The rows ``G (n, k)`` and thresholds ``t (n,)`` of a single feasible set without demonstrations
    (the linear-feedback block itself when it is the only one: no copy)."""
    if fs.n_demonstrations:
        raise InputDataError(f"cutting-plane: takes feasible sets of linear constraints only, this one has "
                             f"{fs.n_demonstrations} demonstration(s) (use method='lp', 'pdsm' or 'pdhg')")
    if fs.n_trajectory_comparisons == 0 and fs.n_policy_comparisons == 0:
        return fs.lf_coef, fs.lf_t
    return fs.comparison_rows()


@dataclass(frozen=True, eq=False)
class _Outcome:
    """One solved problem: ``x``, the multipliers of every row ``(n,)``, the rounds, the status, the dual bound."""

    x: Tensor
    z: Tensor
    rounds: int
    status: Status
    dual_bound: float


def _generate(fs: FeasibleSet, G: Tensor, t: Tensor, q: Tensor, x: Tensor, cap: float | None,
              cfg: CuttingPlaneConfig, report) -> _Outcome:
    """The constraint-generation loop from ``x`` for ``min <q, x>``; ``cap``: the Slater problem (``x = (theta, xi)``)."""
    space, k, n = fs.space, fs.space.dim, G.shape[0]
    active = torch.zeros(0, dtype=torch.long, device=G.device)
    z = torch.zeros(0, dtype=G.dtype, device=G.device)
    t0, status, rounds = time.perf_counter(), Status.MAX_ITERATIONS, 0
    for rounds in range(1, cfg.max_rounds + 1):
        v = G @ x[:k] - t if cap is None else G @ x[:k] + x[k] - t
        v[active] = -math.inf
        worst = float(v.max()) if n else -math.inf
        if report(rounds, x, max(worst, 0.0)) or worst <= cfg.tol or active.numel() == n:
            status = Status.STOPPED if worst > cfg.tol and active.numel() < n else Status.OPTIMAL
            break
        if cfg.time_limit is not None and time.perf_counter() - t0 > cfg.time_limit:
            status = Status.TIME_LIMIT
            break
        new = torch.topk(v, min(cfg.rows_per_round, n - active.numel())).indices
        active = torch.cat([active, new[v[new] > cfg.tol]])
        A = G[active] if cap is None else torch.cat([G[active], torch.ones_like(t[active]).unsqueeze(-1)], -1)
        sol = solve_master(space, q, A, t[active], cap, cfg.master_tol)
        if sol.status == "infeasible":
            raise InfeasibleFeedbackError(f"the feasible set is empty: {active.numel()} of its {n} rows admit no "
                                          f"reward in the {space.kind}")
        x, z = sol.x, sol.z
    z_full = torch.zeros(n, dtype=G.dtype, device=G.device)
    z_full[active] = z
    dual = float(space.min_linear(q[:k] + G[active].T @ z) - (t[active] * z).sum()) if cap is None else math.nan
    if status == Status.OPTIMAL and cap is None and not _exact(float(q @ x), dual, G.dtype):
        status = Status.MAX_ITERATIONS  # every row holds, but the master's answer is not its optimum
    return _Outcome(x=x, z=z_full, rounds=rounds, status=status, dual_bound=dual)


def _exact(value: float, dual: float, dtype: torch.dtype) -> bool:
    """Whether ``value`` meets its weak-duality bound ``dual`` to :data:`EXACT_GAP` (relative to ``1 + |value|``;
    at least 100 rounding units of ``dtype``)."""
    return abs(value - dual) <= max(EXACT_GAP, 100 * torch.finfo(dtype).eps) * (1.0 + abs(value))


class _Progress:
    """Progress records for the callback: every round of every problem, shaped ``(P, *batch)``."""

    def __init__(self, callback: ProgressCallback | None, senses: tuple[str, ...], batch: tuple[int, ...],
                 k: int, cfg: CuttingPlaneConfig, like: Tensor) -> None:
        self.callback, self.senses, self.batch, self.cfg = callback, senses, batch, cfg
        self.value = torch.full((len(senses), *batch), math.nan, dtype=like.dtype, device=like.device)
        self.violation = torch.full_like(self.value, math.nan)
        # no bound yet: -inf below a minimum, +inf above a maximum
        inf = torch.tensor([-math.inf if s == "min" else math.inf for s in senses], dtype=like.dtype, device=like.device)
        self.dual = inf.view(-1, *([1] * len(batch))).expand_as(self.value).clone()
        self.theta = torch.zeros(*self.value.shape, k, dtype=like.dtype, device=like.device)
        self.done, self.t0 = 0, time.perf_counter()

    def at(self, p: int, b: int | None, c_theta: Tensor, sign: float):
        def report(rounds: int, x: Tensor, violation: float) -> bool:
            if self.callback is None:
                return False
            idx = (p,) if b is None else (p, b)
            k = self.theta.shape[-1]
            self.theta[idx] = x[:k]
            self.value[idx] = c_theta @ x[:k]
            self.violation[idx] = violation
            total = self.cfg.max_rounds * self.value.numel()
            prog = SolverProgress(method="cutting-plane", senses=self.senses, iteration=self.done * self.cfg.max_rounds
                                  + rounds, max_iterations=total, value=self.value.clone(),
                                  dual_bound=self.dual.clone(), violation=self.violation.clone(),
                                  theta=self.theta.clone(), seconds=time.perf_counter() - self.t0)
            return bool(self.callback(prog))
        return report


def cutting_plane_bounds(fs: FeasibleSet, c: Tensor, config: CuttingPlaneConfig | None = None, *,
                         senses: Sequence[str] = ("min", "max"),
                         callback: ProgressCallback | None = None) -> tuple[BoundResult, ...]:
    """Exact ``senses`` bounds of ``<c, r>`` over ``fs`` (single or batched; no demonstrations), box or ball.

    Args:
        fs: a feasible set of linear rows (comparisons and linear feedback).
        c: ``(*batch, H, S, A)`` or ``(H, S, A)``.
        config: :class:`CuttingPlaneConfig`.
        senses, callback: as every solver (``iterations`` counts rounds; a callback returning ``True`` stops).

    Raises:
        InfeasibleFeedbackError: the master problem found rows that no reward satisfies.
        InputDataError: the set has demonstrations.
    """
    cfg = config or CuttingPlaneConfig()
    senses = check_senses(senses)
    c = check_objective(fs, c)
    space, batch = fs.space, fs.batch_shape
    sign = sense_signs(senses, space.dtype, space.device)
    c_theta = space.pullback(c)  # (*batch, k)
    elements = [None] if batch == () else list(range(batch[0]))
    progress = _Progress(callback, senses, batch, space.dim, cfg, c_theta)
    t0 = time.perf_counter()
    out: list[list[_Outcome]] = [[] for _ in senses]
    for b in elements:
        single = fs if b is None else fs[b]
        G, t = linear_rows(single)
        ct = c_theta if b is None else c_theta[b]
        for p in range(len(senses)):
            q = float(sign[p]) * ct
            res = _generate(single, G, t, q, space.minimizer(q), None, cfg,
                            progress.at(p, b, ct, float(sign[p])))
            out[p].append(_pad(res, fs, b))
            progress.done += 1
    seconds = time.perf_counter() - t0
    return tuple(_result(fs, sense, float(sign[p]), c_theta, out[p], seconds) for p, sense in enumerate(senses))


def _pad(res: _Outcome, fs: FeasibleSet, b: int | None) -> _Outcome:
    """Multipliers of an element of a batch padded to the batch's constraint count (padding rows get 0)."""
    if b is None or res.z.numel() == fs.n_constraints:
        return res
    z = torch.zeros(fs.n_constraints, dtype=res.z.dtype, device=res.z.device)
    mT, mP, mL = fs.block_sizes[b][1:]
    counts = fs.counts
    parts = torch.split(res.z, [mT, mP, mL])
    starts = (0, counts[1], counts[1] + counts[2])
    for part, start in zip(parts, starts):
        z[start:start + part.numel()] = part
    return _Outcome(res.x, z, res.rounds, res.status, res.dual_bound)


def _result(fs: FeasibleSet, sense: str, sign: float, c_theta: Tensor, outs: list[_Outcome],
            seconds: float) -> BoundResult:
    batch = fs.batch_shape
    theta = torch.stack([o.x for o in outs]).reshape(*batch, -1)
    statuses = {o.status for o in outs}
    status = next(s for s in (Status.STOPPED, Status.TIME_LIMIT, Status.MAX_ITERATIONS, Status.OPTIMAL)
                  if s in statuses)
    if status in (Status.TIME_LIMIT, Status.MAX_ITERATIONS):
        inexact = sum(o.status in (Status.TIME_LIMIT, Status.MAX_ITERATIONS) for o in outs)
        warnings.warn(f"cutting-plane: the {sense} bound of {inexact} of {len(outs)} problem(s) is not exact "
                      f"({status}); its value is a feasible reward's, its dual_bound still a valid bound",
                      ConvergenceWarning, stacklevel=4)
    return BoundResult(
        sense=sense, value=(c_theta * theta).sum(-1), theta=theta, reward=fs.space.reward(theta),
        multipliers=torch.stack([o.z for o in outs]).reshape(*batch, -1), max_violation=fs.violation(theta),
        status=status, method="cutting-plane", iterations=max(o.rounds for o in outs), seconds=seconds,
        dual_bound=sign * torch.tensor([o.dual_bound for o in outs], dtype=theta.dtype,
                                       device=theta.device).reshape(batch))


@dataclass(frozen=True, eq=False)
class SlackResult:
    """Slater slack ``xi`` (see :func:`robrel_torch.solvers.lp.slater_slack`) and the reward ``theta (k,)`` attaining it."""

    xi: float
    theta: Tensor


def slater_slack(fs: FeasibleSet, *, cap: float | None = None, config: CuttingPlaneConfig | None = None) -> SlackResult:
    """Largest ``xi <= cap`` (default ``H``) with some reward in the set satisfying ``g_i(theta) <= -xi`` for every
    row, by constraint generation (the same ``xi`` as :func:`robrel_torch.solvers.lp.slater_slack`); box or ball."""
    cfg = config or CuttingPlaneConfig()
    if fs.batch_shape != ():
        raise InputDataError("slater_slack: takes a single feasible set")
    G, t = linear_rows(fs)
    space = fs.space
    cap = float(space.shape[0] if cap is None else cap)
    k = space.dim
    q = torch.zeros(k + 1, dtype=space.dtype, device=space.device)
    q[k] = -1.0
    x0 = torch.cat([space.center(), torch.tensor([cap], dtype=space.dtype, device=space.device)])
    res = _generate(fs, G, t, q, x0, cap, cfg, lambda *a: False)
    if res.status != Status.OPTIMAL:
        raise RobrelError(f"slater_slack: constraint generation stopped ({res.status}) after {res.rounds} rounds")
    xi = float(res.x[k])
    if G.shape[0]:  # the exact slack of the returned reward (the master's xi is its relaxation's)
        xi = min(xi, float((t - G @ res.x[:k]).min()))
    return SlackResult(xi=xi, theta=res.x[:k])
