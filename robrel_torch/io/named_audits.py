"""Named audits: every audit of a bundle, solved in stacked chunks by :func:`~robrel_torch.auditing.pipeline.audit`.

:func:`solve_audits` stacks the audits' feasible sets (:meth:`FeasibleSet.stack`), runs the one
audit pipeline on each chunk (any solver; the LP solves the elements one by one inside the solver
table) and hands each :class:`~robrel_torch.auditing.audit_report.AuditReport` to the one
serializer, :func:`robrel_torch.io.report_format.audit_entries` (format ``robrel-report/1``).

A failing audit never loses the others: an empty feasible set found by the pipeline's
feasibility check (or by the LP), or any other :class:`RobrelError` of one audit, becomes an
error entry; the error of an empty set names the conflicting constraints
(:mod:`robrel_torch.auditing.diagnosis`: contradictory preference cycles first, exact and cheap,
then an irreducible infeasible subset by deletion filtering).

This is the one module of :mod:`robrel_torch.auditing` that imports :mod:`robrel_torch.io` (for
the report format).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from torch import Tensor

from ..errors import InfeasibleFeedbackError, InputDataError, RobrelError
from .report_format import RELAX_MODES, audit_entries, error_entry, relaxation_entry, reward_entries
from ..model.feasible_set import FeasibleSet
from ..model.tensor_input import is_integer, is_real
from ..model.scalar_input import check_flag
from ..solvers.pdsm import PDSMConfig
from ..solvers.result import ProgressCallback
from ..solvers.table import METHODS, SolverConfig, choose_method, solver_entry
from ..auditing.diagnosis import CONFLICT_LIMIT, EMPTY_SLACK, find_conflict, infeasible_error, is_empty, subset
from ..auditing.pipeline import audit_objective
from ..auditing.reward_deployment import deploy_reward, deployment_config

__all__ = ["EMPTY_SLACK", "CONFLICT_LIMIT", "MAX_BATCH", "subset", "is_empty", "find_conflict", "infeasible_error",
           "solve_audits", "solve_reward_audits", "error_entry"]

#: Largest number of audits stacked into one batched solve (``solve_audits(chunk_size=...)``).
MAX_BATCH = 4096


@dataclass(frozen=True, eq=False)
class _Run:
    """The settings every chunk of one :func:`solve_audits` call shares."""

    c: Tensor
    method: str
    config: SolverConfig | None
    device: str | torch.device | None
    estimates: tuple[float, ...]
    sources: tuple[str, ...]
    rewards: tuple[Tensor, ...]
    callback: ProgressCallback | None
    feasibility: str
    #: ``None``: the m/M audit of ``c``; ``"linf"``: deploy a reward (:func:`solve_reward_audits`)
    loss: str | None = None
    #: ``"uniform"`` / ``"total"``: audit an empty set's smallest relaxation instead of failing it
    relax: str | None = None
    #: intra-op threads of each solve (``None``: chosen by size)
    threads: int | None = None
    #: certify every audit (``audit(certify=True)``)
    certify: bool = False


def solve_audits(
    audits: Sequence[tuple[str, FeasibleSet]],
    c: Tensor,
    *,
    method: str = "auto",
    config: SolverConfig | None = None,
    device: str | torch.device | None = None,
    estimates: Sequence[float] = (),
    reward_models: Sequence[tuple[str, Tensor]] = (),
    callback: ProgressCallback | None = None,
    on_entry: Callable[[dict], None] | None = None,
    check_feasibility: bool = True,
    chunk_size: int | None = None,
    relax: str | None = None,
    threads: int | None = None,
    certify: bool = False,
) -> list[dict]:
    """Solve ``audits`` (name, single feasible set sharing space and demonstrations) for ``c (H, S, A)``.

    ``method``: ``"auto"`` (default; chosen once, for the largest audit, so that every audit of
    the call runs the same solver), ``"lp"``, ``"pdsm"`` or ``"pdhg"``; the entries' ``solver.method``
    names the solver that ran.  First-order solvers run one batched solve per chunk of
    ``chunk_size`` audits (default :data:`MAX_BATCH`; each audit of a batch is solved
    independently and stops on its own: a member that meets the stopping rule is frozen and the batch
    compacted to the others, ``docs/batch-audits.md``); the LP runs
    audit by audit.  ``check_feasibility``: the Slater-slack LP of every audit first
    (``audit(feasibility="check")``), else ``"skip"``.  Returns one report entry per audit, in the
    given order; ``on_entry`` is called with each finished entry (for a journal), chunk by chunk.
    ``relax``: ``"uniform"`` or ``"total"`` (:data:`~robrel_torch.io.report_format.RELAX_MODES`): an
    audit whose feasible set is empty is audited alone on its smallest relaxation
    (``audit(feasibility="relax")`` / ``"relax-total"``) and its entry says what was relaxed and by
    how much (``"relaxation"``), instead of failing.  ``threads``: intra-op threads of each solve
    (default: chosen by size, see :func:`~robrel_torch.auditing.threads.choose_threads`).
    ``certify``: certify every audit (``audit(certify=True)``): each entry gains ``"certificate"`` and its
    estimates' ``worst_case_loss`` are the certified ones.

    Raises:
        InputDataError: an unknown ``method`` or ``relax``, a ``config`` of another solver, a bad
            ``chunk_size``, ``relax`` without ``check_feasibility``.
    """
    chunk = _chunk(chunk_size)
    _check_audits(audits)
    check_flag(certify, "certify")
    check_flag(check_feasibility, "check_feasibility")
    if not isinstance(estimates, (list, tuple)) or not all(is_real(x) and math.isfinite(x) for x in estimates):
        raise InputDataError(f"estimates: expected a list of finite numbers, got {estimates!r:.80}")
    if relax is not None and (not isinstance(relax, str) or relax not in RELAX_MODES):
        raise InputDataError(f"relax: expected one of {', '.join(RELAX_MODES)}, got {relax!r}")
    if relax is not None and not check_feasibility:
        raise InputDataError("relax: needs the feasibility check (check_feasibility=True) to find the empty sets")
    if not audits:
        return []
    solver = _resolve_method(audits, method, config)
    run = _Run(c=c, method=solver, config=_without_history(solver, config), device=device,
               estimates=tuple(float(x) for x in estimates), sources=tuple(src for src, _ in reward_models),
               rewards=tuple(theta for _, theta in reward_models), callback=callback,
               feasibility="check" if check_feasibility else "skip", relax=relax, threads=threads,
               certify=bool(certify))
    return _solve_all(audits, run, on_entry, chunk)


def solve_reward_audits(
    audits: Sequence[tuple[str, FeasibleSet]],
    *,
    loss: str = "linf",
    method: str = "auto",
    config: SolverConfig | None = None,
    device: str | torch.device | None = None,
    reward_models: Sequence[tuple[str, Tensor]] = (),
    callback: ProgressCallback | None = None,
    on_entry: Callable[[dict], None] | None = None,
    check_feasibility: bool = True,
    chunk_size: int | None = None,
) -> list[dict]:
    """:func:`solve_audits` for ``[application] kind = "reward"``: each audit's reward deployment
    (:func:`~robrel_torch.auditing.reward_deployment.deploy_reward`: the Chebyshev centre under ``loss``, ``2 k``
    bound problems per audit, a chunk solved as one batch) and each reward model's worst-case loss, as
    :func:`~robrel_torch.io.report_format.reward_entries`.  Chunks, journaling and error isolation as there."""
    chunk = _chunk(chunk_size)
    if not audits:
        return []
    solver = _resolve_method(audits, method, config)
    run = _Run(c=torch.zeros(0), method=solver, config=_without_history(solver, deployment_config(solver, config)),
               device=device, estimates=(), sources=tuple(src for src, _ in reward_models),
               rewards=tuple(theta for _, theta in reward_models), callback=callback,
               feasibility="check" if check_feasibility else "skip", loss=loss)
    return _solve_all(audits, run, on_entry, chunk)


def _check_audits(audits: object) -> None:
    """``audits`` is a list of ``(name, FeasibleSet)`` pairs."""
    if not isinstance(audits, (list, tuple)):
        raise InputDataError(f"audits: expected a list of (name, FeasibleSet) pairs, got {type(audits).__name__}")
    for i, item in enumerate(audits):
        if not (isinstance(item, (tuple, list)) and len(item) == 2 and isinstance(item[0], str)
                and isinstance(item[1], FeasibleSet)):
            raise InputDataError(f"audits[{i}]: expected a (name, FeasibleSet) pair, got {item!r:.80}")


def _chunk(chunk_size: int | None) -> int:
    if chunk_size is None:
        return MAX_BATCH
    if not (is_integer(chunk_size) and chunk_size >= 1):
        raise InputDataError(f"chunk_size: expected a positive integer, got {chunk_size!r}")
    return int(chunk_size)


def _solve_all(audits: Sequence[tuple[str, FeasibleSet]], run: _Run, on_entry: Callable[[dict], None] | None,
               chunk: int) -> list[dict]:
    """Every audit's entry, in the given order, chunk by chunk (``on_entry`` after each chunk's entries)."""
    step = 1 if run.method == "lp" else chunk  # the LP has nothing to batch: journal every audit
    entries: dict[str, dict] = {}
    for start in range(0, len(audits), step):
        for entry in _solve_chunk(list(audits[start:start + step]), run):
            entries[entry["audit"]] = entry
            if on_entry is not None:
                on_entry(entry)
    return [entries[name] for name, _ in audits]


def _resolve_method(audits: Sequence[tuple[str, FeasibleSet]], method: str, config: SolverConfig | None) -> str:
    """The solver of every chunk; a bad method or config is a usage error, raised before anything is solved."""
    if not isinstance(method, str) or method not in METHODS:
        raise InputDataError(f"method must be one of {METHODS}, got {method!r}")
    if method == "auto":
        largest = max((fs for _, fs in audits), key=lambda fs: fs.n_constraints)
        return choose_method(largest, config)
    entry = solver_entry(method)
    if config is not None and not isinstance(config, entry.config_type):
        raise InputDataError(f"config: method {method!r} takes {entry.config_type.__name__}, "
                             f"got {type(config).__name__}")
    return method


def _without_history(method: str, config: SolverConfig | None) -> SolverConfig | None:
    """The entries carry no solver trace, so PDSM keeps none (``history=False``: for a chunk of many audits the
    trace is the solve's largest tensor, and recording it costs 5-10% of a 256-audit batch)."""
    if method != "pdsm":
        return config
    return PDSMConfig(history=False) if config is None else dataclasses.replace(config, history=False)


def _solve_chunk(part: list[tuple[str, FeasibleSet]], run: _Run) -> list[dict]:
    """The entries of one chunk, in order; a failure is narrowed down to the audits that cause it."""
    names = [name for name, _ in part]
    try:
        stacked = FeasibleSet.stack([fs for _, fs in part])
        if run.loss is not None:
            deployment = deploy_reward(stacked, loss=run.loss, rewards=run.rewards, method=run.method,
                                       config=run.config, device=run.device, callback=run.callback,
                                       feasibility=run.feasibility, names=names)
            return reward_entries(deployment, names, run.sources)
        report = audit_objective(stacked, run.c, run.estimates,
                                 rewards=run.rewards, method=run.method, config=run.config, device=run.device,
                                 callback=run.callback, feasibility=run.feasibility, names=names,
                                 threads=run.threads, certify=run.certify)
    except InfeasibleFeedbackError as exc:
        if not exc.elements:  # found by the solver: which audit is unknown
            return _isolate(part, run, exc)
        empty = set(exc.elements)
        failed = [_empty_entry(name, fs, exc, run) for i, (name, fs) in enumerate(part) if i in empty]
        rest = [item for i, item in enumerate(part) if i not in empty]
        by_name = {e["audit"]: e for e in failed + (_solve_chunk(rest, run) if rest else [])}
        return [by_name[name] for name in names]
    except RobrelError as exc:
        return _isolate(part, run, exc)
    return audit_entries(report, names, part[0][1].space, run.sources)


def _isolate(part: list[tuple[str, FeasibleSet]], run: _Run, exc: RobrelError) -> list[dict]:
    """A chunk failed as a whole: the error entry of a lone audit, else every audit solved alone."""
    if len(part) == 1:
        return [_failure(*part[0], exc)]
    return [entry for item in part for entry in _solve_chunk([item], run)]


def _empty_entry(name: str, fs: FeasibleSet, exc: InfeasibleFeedbackError, run: _Run) -> dict:
    """The entry of an audit whose feasible set is empty: its relaxation's audit under ``run.relax``, else the failure."""
    if run.relax is None or run.loss is not None:
        return _failure(name, fs, exc)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            report = audit_objective(fs, run.c, run.estimates, rewards=run.rewards, method=run.method,
                                     config=run.config, device=run.device, callback=run.callback,
                                     feasibility=RELAX_MODES[run.relax], threads=run.threads)
    except RobrelError as other:
        return _failure(name, fs, other)
    finally:
        for w in caught:  # the set's warnings, said of the audit
            warnings.warn(f"audit {name}: {w.message}", w.category, stacklevel=4)
    entry = audit_entries(report, [name], fs.space, run.sources)[0]
    if report.relaxation is not None:  # (alone, the set may be found non-empty after all: then nothing was relaxed)
        entry["relaxation"] = relaxation_entry(run.relax, report.relaxation, fs.labels)
    return entry


def _failure(name: str, fs: FeasibleSet, exc: RobrelError) -> dict:
    """The error entry of one audit; an empty feasible set's error names its conflicting constraints."""
    if isinstance(exc, InfeasibleFeedbackError):
        try:
            exc = infeasible_error(fs)
        except RobrelError as other:
            exc = other
    return error_entry(name, exc)
