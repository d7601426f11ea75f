"""The table of bound solvers: one signature, one config type each, and the ``"auto"`` choice.

Every solver is called as::

    solve(fs, c, config=None, *, senses=("min", "max"), callback=None) -> tuple[BoundResult, ...]

with ``fs`` a single or batched :class:`~robrel_torch.model.feasible_set.FeasibleSet`, ``c``
``(*batch, H, S, A)`` or ``(H, S, A)``, one :class:`~robrel_torch.solvers.result.BoundResult` per
sense, and ``callback`` receiving a :class:`~robrel_torch.solvers.result.SolverProgress` at every
check.  :data:`SOLVERS` maps a method name to its entry; :func:`solve_bounds` and
:func:`choose_method` are look-ups in it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet
from . import cutting_plane, lp, pdhg, pdsm
from .result import BoundResult, ProgressCallback

__all__ = ["SOLVERS", "METHODS", "SolverEntry", "SolverConfig", "solve_bounds", "choose_method", "solver_entry",
           "AUTO_LP_LIMIT", "AUTO_LP_NONZEROS", "AUTO_PDSM_PARAMETERS", "slack_of", "check_config"]

SolverConfig = lp.LPConfig | pdsm.PDSMConfig | pdhg.PDHGConfig | cutting_plane.CuttingPlaneConfig


def check_config(config: object) -> None:
    """``config`` is ``None`` or one of the solvers' configs (:data:`SolverConfig`)."""
    if config is not None and not isinstance(config, SolverConfig):
        raise InputDataError(f"config: expected an LPConfig, PDSMConfig, PDHGConfig or CuttingPlaneConfig, "
                             f"got {type(config).__name__}")


@dataclass(frozen=True)
class SolverEntry:
    """A row of the solver table: the method's name, its config type and its solve function."""

    name: str
    config_type: type
    solve: Callable[..., tuple[BoundResult, ...]]
    summary: str


SOLVERS: Mapping[str, SolverEntry] = {
    "lp": SolverEntry("lp", lp.LPConfig, lp.lp_bounds, "exact LP (scipy HiGHS), one problem at a time"),
    "pdsm": SolverEntry("pdsm", pdsm.PDSMConfig, pdsm.pdsm_bounds, "the paper's primal-dual subgradient method"),
    "pdhg": SolverEntry("pdhg", pdhg.PDHGConfig, pdhg.pdhg_bounds, "PDLP-style PDHG on the value-variable LP"),
    "cutting-plane": SolverEntry("cutting-plane", cutting_plane.CuttingPlaneConfig, cutting_plane.cutting_plane_bounds,
                                 "exact constraint generation over linear rows (no demonstrations), box or L2 ball"),
}
#: Every ``method=`` value: ``"auto"`` and the table's names.
METHODS = ("auto",) + tuple(SOLVERS)

#: ``method="auto"``: the exact LP up to this many LP variables ... (benchmarks/bench_families.py, issue 18:
#: at (30, 4, 8), 1,440 variables, PDHG was as fast as HiGHS or faster on all seven families, median 2x;
#: at (12, 3, 5), 300 variables, HiGHS was 3-4x faster than issue 5's PDHG, benchmarks/bench_scale.py)
AUTO_LP_LIMIT = 1_000
#: ... and this many constraint-matrix non-zeros (at (50, 4, 10) dense, 3,000 variables and 1.9e5
#: non-zeros, HiGHS took 3.1 s and the PDHG of issue 5 5 s; at (100, 5, 20), 1.4e4 variables and 1.9e6
#: non-zeros, HiGHS 77 s and PDHG 30-40 s).
AUTO_LP_NONZEROS = 500_000
#: ``method="auto"``: the cutting-plane method (dense master problems in the reward parameters) for sets without
#: demonstrations past the LP's limits and with at most this many parameters (RLHF logs: 384 features).
AUTO_CUTTING_PLANE_PARAMETERS = 1024
#: ``method="auto"``: PDSM for reward spaces with at most this many parameters (it converges in a few hundred
#: iterations on feature rewards), PDHG for larger (tabular) ones.
AUTO_PDSM_PARAMETERS = 64


def solver_entry(method: str) -> SolverEntry:
    """The table's entry for ``method``; an unknown name is an :class:`InputDataError` listing the known ones."""
    entry = SOLVERS.get(method)
    if entry is None:
        raise InputDataError(f"method must be one of {METHODS}, got {method!r}")
    return entry


def _entry_of_config(config: object) -> SolverEntry | None:
    for entry in SOLVERS.values():
        if isinstance(config, entry.config_type):
            return entry
    return None


def choose_method(fs: FeasibleSet, config: SolverConfig | None = None) -> str:
    """The solver ``method="auto"`` runs.

    A config names its solver (:class:`~robrel_torch.solvers.lp.LPConfig` the LP, and so on).
    Otherwise: ``"lp"`` up to :data:`AUTO_LP_LIMIT` LP variables and :data:`AUTO_LP_NONZEROS`
    non-zeros (:func:`~robrel_torch.solvers.lp.lp_nonzeros`), ``"pdsm"`` for at most
    :data:`AUTO_PDSM_PARAMETERS` reward parameters, else ``"pdhg"``; with linear feedback, which
    PDHG does not take yet, ``"pdsm"`` on feature rewards and ``"lp"`` on tabular ones.  A set without
    demonstrations past the LP's limits with at most :data:`AUTO_CUTTING_PLANE_PARAMETERS` parameters, or
    over an L2 ball (which only it and PDSM take), gets the exact ``"cutting-plane"`` (benchmarks/bench_rlhf.py:
    10^5 rows over 384 features).  The thresholds are the
    crossovers measured by ``benchmarks/bench_scale.py`` on a 2-core CPU, one thread: HiGHS wins
    below a few thousand variables, the adaptive PDSM on feature rewards, PDHG on large tabular ones.
    """
    if config is not None:
        entry = _entry_of_config(config)
        if entry is None:
            raise InputDataError(f"config: expected one of {[e.config_type.__name__ for e in SOLVERS.values()]}, "
                                 f"got {type(config).__name__}")
        return entry.name
    if fs.space.kind == "ball":
        return "pdsm" if fs.n_demonstrations else "cutting-plane"
    if lp.lp_size(fs) <= AUTO_LP_LIMIT and lp.lp_nonzeros(fs) <= AUTO_LP_NONZEROS:
        return "lp"
    if fs.n_demonstrations == 0 and fs.space.dim <= AUTO_CUTTING_PLANE_PARAMETERS:
        return "cutting-plane"
    if fs.n_linear_feedback:  # PDHG does not take linear feedback yet, nor PDSM's tabular rows
        return "pdsm" if fs.space.features is not None else "lp"
    return "pdsm" if fs.space.dim <= AUTO_PDSM_PARAMETERS else "pdhg"


def solve_bounds(fs: FeasibleSet, c: Tensor, *, method: str = "auto", config: SolverConfig | None = None,
                 senses: Sequence[str] = ("min", "max"), callback: ProgressCallback | None = None,
                 device: torch.device | str | None = None) -> tuple[BoundResult, ...]:
    """The ``senses`` bounds of ``<c, r>`` over ``fs`` (single or batched) with ``method``.

    ``"auto"``: :func:`choose_method`; ``BoundResult.method`` says which ran.  A ``config`` of
    another solver than ``method`` is an error.  ``device``: solve there (``fs.to(device)``; ``c``
    follows); default: the feasible set's.  An unavailable device is an :class:`InputDataError`.
    """
    if fs.batch_shape == (0,):
        raise InputDataError("solve_bounds: an empty batch (0 elements), nothing to solve")
    if device is not None:
        fs = fs.to(device)
    name = choose_method(fs, config) if method == "auto" else solver_entry(method).name
    entry = SOLVERS[name]
    if config is not None and not isinstance(config, entry.config_type):
        raise InputDataError(f"config: method {name!r} takes {entry.config_type.__name__}, "
                             f"got {type(config).__name__}")
    return entry.solve(fs, c, config, senses=tuple(senses), callback=callback)


def slack_of(fs: FeasibleSet) -> lp.SlackResult:
    """The Slater slack of a single feasible set (:func:`~robrel_torch.solvers.lp.slater_slack`): the exact LP,
    or constraint generation (:func:`~robrel_torch.solvers.cutting_plane.slater_slack`, the same ``xi``) for a set
    without demonstrations over an L2 ball or past the LP's non-zero limit."""
    if fs.n_demonstrations == 0 and (fs.space.kind == "ball" or lp.lp_nonzeros(fs) > AUTO_LP_NONZEROS):
        s = cutting_plane.slater_slack(fs)
        return lp.SlackResult(xi=s.xi, theta=s.theta)
    return lp.slater_slack(fs)
