"""The stopping rule of ``certify=True``: stop when every certified interval is narrow enough.

:class:`CertifiedGapRule` is a solver callback (the solver contract: returning ``True`` stops the
solve with ``Status.STOPPED``).  At every check it offers the progress record's best dual bounds and
candidate rewards to a :class:`~robrel_torch.auditing.certificate.CertifiedBounds` (the rewards made
feasible by a short line search, :data:`CHECK_ROUNDS` rounds of its grid) and stops once the certified
intervals of ``m`` and ``M`` of every element of the batch are at most ``tol * H`` wide.
:func:`certified_config` switches the solver's own stopping rule off (its tolerances scaled far down,
its warning off) so that this rule decides; the iteration budget and time limit stay the config's.
"""

from __future__ import annotations

import dataclasses

from torch import Tensor

from ..solvers.pdhg import PDHGConfig
from ..solvers.pdsm import PDSMConfig
from ..solvers.result import ProgressCallback, SolverProgress
from ..solvers.table import SolverConfig, solver_entry
from .certificate import CertifiedBounds

__all__ = ["CertifiedGapRule", "certified_config", "CERTIFY_TOL", "CHECK_ROUNDS"]

#: Default target width of the certified intervals, in units of ``H``.
CERTIFY_TOL = 0.01
#: Rounds of the line search's grid at a check (``16^-2``; the final certificate takes more).
CHECK_ROUNDS = 2


class CertifiedGapRule:
    """A progress callback that stops the solve when every certified interval is at most ``target`` wide.

    Args:
        bounds: where the certified bounds are collected (its ``fs``, ``c`` and Slater point).
        target: the width both intervals of every element must reach (absolute, e.g. ``CERTIFY_TOL * H``).
        callback: the caller's own callback, called first; the solve also stops when it asks to.

    After the solve, :attr:`met` says whether the target was reached and :attr:`bounds` holds
    the best certified bounds of every check.
    """

    def __init__(self, bounds: CertifiedBounds, target: float, callback: ProgressCallback | None = None) -> None:
        self.bounds, self.target, self.callback = bounds, float(target), callback
        self.met = False

    def __call__(self, progress: SolverProgress) -> bool:
        stop = bool(self.callback(progress)) if self.callback is not None else False
        if tuple(progress.senses) != ("min", "max"):
            return stop
        self.bounds.offer_outer(progress.dual_bound[0], progress.dual_bound[1])
        self.bounds.offer_inner(progress.theta, rounds=CHECK_ROUNDS, target=self.target)
        self.met = bool((self.bounds.widths() <= self.target).all())
        return stop or self.met

    def widths(self) -> Tensor:
        """``(2, *batch)`` the current certified widths of ``m`` and ``M``."""
        return self.bounds.widths()


def certified_config(method: str, config: SolverConfig | None) -> SolverConfig | None:
    """``config`` (or the method's default) with its own stopping rule switched off: tolerances scaled by ``1e-9``
    (PDHG: both, so its candidates rank as before), warnings off.  The LP's config is returned unchanged."""
    entry = solver_entry(method)
    if method == "lp":
        return config
    cfg = config if config is not None else entry.config_type()
    if isinstance(cfg, PDHGConfig):
        return dataclasses.replace(cfg, tol=cfg.tol * 1e-9, feasibility_tol=cfg.feasibility_tol * 1e-9, warn=False)
    if isinstance(cfg, PDSMConfig):
        return dataclasses.replace(cfg, tol=cfg.tol * 1e-9, warn=False)
    return cfg
