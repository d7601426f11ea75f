"""The most strictly feasible reward by a first-order solver: the slack problem, solved until its point is good.

:func:`slater_solve` runs a solver of the table (default the adaptive PDSM) on the Slater LP written as
a bound problem (:func:`~robrel_torch.solvers.slack_problem.slack_problem`) and watches its checks
through the progress callback: at each check the candidate's original parameters (projected onto the
box) get their *exact* slack (:func:`~robrel_torch.solvers.slack_problem.exact_slack`: backward
induction for demonstrations, the linear rows as they are), the best point so far is kept, and the
solver's best weak-duality bound gives an upper bound on the Slater slack ``xi*``.  Every element of
a batch is done when

- its verified slack is positive and at least :data:`SLATER_QUALITY` of the upper bound, or
- its verified slack is positive and grew by less than :data:`SLATER_STALL` of itself over the last
  :data:`SLATER_PATIENCE_ITERATIONS` iterations (the primal point converges long before the dual bound: on the
  (50, 4, 10) family PDSM's point is within 3% of ``xi*`` after 1000 iterations, its bound after 2000), or
- the upper bound is below ``floor`` (nothing as strictly feasible as asked for exists: an empty set
  when ``floor <= 0``);

the solve stops once every element is done (or at its iteration budget).  Measured on the slack
problem of the (50, 4, 10) family, one thread: PDSM reaches 90% of ``xi*`` in 0.5 s, PDHG needs 6.5 s
for a first strictly feasible point (its dual bound lags, and its candidate is ranked on the
transformed problem's violation), hence PDSM by default.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.scalar_input import is_choice
from ..model.feasible_set import FeasibleSet
from .pdhg import PDHGConfig
from .pdsm import PDSMConfig
from .result import ProgressCallback, SolverProgress, Status
from .slack_problem import SlackProblem, exact_slack, slack_problem
from .table import solve_bounds

__all__ = ["SlaterSolve", "slater_solve", "SLATER_QUALITY", "SLATER_STALL", "SLATER_PATIENCE_ITERATIONS",
           "SLATER_ITERATIONS", "SLATER_METHODS"]

#: An element is done when its verified slack reaches this fraction of the upper bound ...
SLATER_QUALITY = 0.9
#: ... or grew by less than this fraction of itself ...
SLATER_STALL = 0.05
#: ... over this many iterations (the solver's checks that far back).  Tuned in checks of 100 iterations: 2 checks
#: stopped at 30% of the exact slack on a tabular set with linear feedback, where PDSM's point plateaus for 3
#: checks between cut updates; 4 reached it.  Counted in iterations since PDSM checks every 50: 4 of its checks
#: stopped a 2-feature set at 58% of the slack after 250 iterations, where 400 iterations reach all of it.
SLATER_PATIENCE_ITERATIONS = 400
#: The default iteration budget of the slack problem.
SLATER_ITERATIONS = 5000
#: The first-order solvers :func:`slater_solve` runs.
SLATER_METHODS = ("pdsm", "pdhg")


@dataclass(frozen=True, eq=False)
class SlaterSolve:
    """What :func:`slater_solve` found, per element of the batch.

    Attributes:
        theta: ``(*batch, k)`` the best point (in the box).
        slack: ``(*batch,)`` float64, its exact slack ``-max_i g_i(theta)`` (positive: strictly feasible).
        upper: ``(*batch,)`` float64, a weak-duality upper bound on the Slater slack ``xi*``.
        method: the solver that ran.
        status: how the solve ended (``Status.STOPPED`` when every element was done).
        iterations: iterations run.
        seconds: wall-clock time, the transformation included.
    """

    theta: Tensor
    slack: Tensor
    upper: Tensor
    method: str
    status: Status
    iterations: int
    seconds: float


class _Watch:
    """The progress callback of the slack problem: verifies each check's point, keeps the best, decides when to stop."""

    def __init__(self, problem: SlackProblem, quality: float, floor: float, callback: ProgressCallback | None) -> None:
        fs = problem.source
        self.problem, self.quality, self.floor, self.callback = problem, quality, floor, callback
        self.theta = fs.space.center().expand(*fs.batch_shape, fs.space.dim).clone()
        self.slack = exact_slack(fs, self.theta, problem.cap)
        self.upper = torch.full_like(self.slack, problem.cap)
        self.trail: list[tuple[int, Tensor]] = []  # (iteration, best verified slack) at each check

    def offer(self, theta_ext: Tensor, dual_bound: Tensor | None) -> None:
        """A point ``theta_ext (*batch, k')`` of the slack problem and its dual bound ``(*batch,)`` (of ``-xi``)."""
        fs = self.problem.source
        with torch.no_grad():
            theta = fs.space.project(self.problem.theta(theta_ext).to(fs.space.dtype))
            slack = exact_slack(fs, theta, self.problem.cap)
            better = slack > self.slack
            self.theta = torch.where(better.unsqueeze(-1), theta, self.theta)
            self.slack = torch.where(better, slack, self.slack)
            if dual_bound is not None:
                self.upper = torch.minimum(self.upper, -dual_bound.to(torch.float64))

    def done(self, iteration: int) -> Tensor:
        """``(*batch,)`` bool: the element needs no more iterations (at ``iteration``)."""
        positive = self.slack > 0
        good = positive & (self.slack >= self.quality * self.upper)
        stalled = torch.zeros_like(positive)
        back = [slack for it, slack in self.trail if it <= iteration - SLATER_PATIENCE_ITERATIONS]
        if back:  # the best slack of the last check at least the patience ago
            stalled = positive & (self.slack - back[-1] <= SLATER_STALL * self.slack)
        return good | stalled | (self.upper < self.floor)

    def __call__(self, progress: SolverProgress) -> bool:
        stop = bool(self.callback(progress)) if self.callback is not None else False
        self.offer(progress.theta[0], progress.dual_bound[0])
        self.trail.append((int(progress.iteration), self.slack.clone()))
        return stop or bool(self.done(int(progress.iteration)).all())


def _config(method: str, config: PDSMConfig | PDHGConfig | None) -> PDSMConfig | PDHGConfig:
    """The slack problem's config: the given one (or the default with :data:`SLATER_ITERATIONS`), its own
    stopping rule and warning off (the watch decides)."""
    if not is_choice(method, SLATER_METHODS):
        raise InputDataError(f"slater_solve: method must be one of {SLATER_METHODS}, got {method!r}")
    if method == "pdsm":
        cfg = config if isinstance(config, PDSMConfig) else PDSMConfig(iterations=SLATER_ITERATIONS)
        if cfg.schedule != "adaptive":  # the paper's schedule reports no dual bound while it runs
            cfg = PDSMConfig(iterations=cfg.iterations)
        return dataclasses.replace(cfg, tol=1e-12, warn=False)
    cfg = config if isinstance(config, PDHGConfig) else PDHGConfig(iterations=SLATER_ITERATIONS)
    return dataclasses.replace(cfg, tol=cfg.tol * 1e-9, feasibility_tol=cfg.feasibility_tol * 1e-9, warn=False)


def slater_solve(fs: FeasibleSet, method: str = "pdsm", config: PDSMConfig | PDHGConfig | None = None, *,
                 quality: float = SLATER_QUALITY, floor: float = 0.0,
                 callback: ProgressCallback | None = None) -> SlaterSolve:
    """A strictly feasible reward of ``fs`` (single or a batch ``(B,)``), as strictly feasible as a first-order
    solve finds cheaply (see the module docstring).

    Args:
        fs: the feasible set.
        method: ``"pdsm"`` (default) or ``"pdhg"`` (no linear feedback).
        config: the solver's config for the slack problem (its tolerances are ignored; default:
            :data:`SLATER_ITERATIONS` iterations).
        quality: stop an element once its verified slack is this fraction of the upper bound.
        floor: stop an element once the upper bound on its slack is below this.
        callback: the solver's progress on the slack problem (``theta`` of the transformed set).

    Returns a :class:`SlaterSolve`; ``slack`` is exact whatever the convergence, ``upper`` is a weak-duality bound.
    """
    if not 0 < quality <= 1:
        raise InputDataError(f"quality must be in (0, 1], got {quality!r}")
    t0 = time.perf_counter()
    cfg = _config(method, config)
    problem = slack_problem(fs)
    watch = _Watch(problem, quality, floor, callback)
    if fs.n_constraints == 0:
        return SlaterSolve(watch.theta, watch.slack, watch.upper, method, Status.OPTIMAL, 0, time.perf_counter() - t0)
    (res,) = solve_bounds(problem.feasible_set, problem.objective, method=method, config=cfg, senses=("min",),
                          callback=watch)
    watch.offer(res.theta, res.dual_bound)
    return SlaterSolve(theta=watch.theta, slack=watch.slack, upper=torch.maximum(watch.upper, watch.slack),
                       method=method, status=res.status, iterations=int(res.iterations or 0),
                       seconds=time.perf_counter() - t0)
