"""Batch audits: every audit of a bundle solved together (one batched PDSM over ``FeasibleSet.stack``).

Empty feasible sets are detected first with the exact Slater-slack LP, per audit, so that a bad
audit is reported with its error while the others are still solved; the error names the
conflicting constraints (:mod:`robrel_torch.auditing.diagnosis`: contradictory preference cycles first,
exact and cheap, then an irreducible infeasible subset by deletion filtering).

PDSM audits are solved in chunks of ``chunk_size`` audits (one batched solve per chunk), so that
a journal (``on_entry``) records progress after every chunk.
"""

from __future__ import annotations

import time
import warnings
from typing import Callable, Sequence

import torch
from torch import Tensor

from ..solvers.table import solve_bounds
from .pipeline import FEASIBILITY_TOLERANCE, SLATER_TOLERANCE
from .diagnosis import CONFLICT_LIMIT, EMPTY_SLACK, find_conflict, infeasible_error, is_empty, subset
from ..errors import InfeasibleFeedbackError, InputDataError, RobrelError, SlaterWarning
from ..model.feasible_set import FeasibleSet
from ..solvers.lp import slater_slack
from ..solvers.pdsm import PDSMConfig
from ..solvers.result import ProgressCallback

__all__ = ["EMPTY_SLACK", "CONFLICT_LIMIT", "subset", "is_empty", "find_conflict", "infeasible_error",
           "solve_audits", "entry_from_solution", "error_entry"]

#: Largest number of audits stacked into one batched PDSM solve (``solve_audits(chunk_size=...)``).
MAX_BATCH = 4096


def error_entry(name: str, exc: BaseException) -> dict:
    entry = {"audit": name, "error": {"type": type(exc).__name__, "message": str(exc)}}
    conflicting = getattr(exc, "conflicting", ())
    if conflicting:
        entry["error"]["conflicting"] = list(conflicting)
    return entry


def _reward_json(fs: FeasibleSet, theta: Tensor) -> list:
    theta = theta.detach().to("cpu", torch.float64)
    if fs.space.is_tabular:
        return theta.reshape(*fs.space.shape).tolist()
    return theta.tolist()


def entry_from_solution(name: str, fs: FeasibleSet, c: Tensor, m: float, M: float, theta_min: Tensor,
                        theta_max: Tensor, max_violation: float, method: str, iterations: int | None,
                        seconds: float, estimates: Sequence[float],
                        reward_models: Sequence[tuple[str, Tensor]]) -> dict:
    """The report entry of one solved audit (all numbers Python floats)."""
    m, M = float(m), float(M)
    ests = []
    for x in estimates:
        x = float(x)
        ests.append({"x": x, "source": "estimate", "worst_case_loss": float(max(x - m, M - x)),
                     "in_feasible_set": None})
    if reward_models:
        space = fs.space
        c_theta = space.pullback(c.to(space.device, space.dtype)).cpu().to(torch.float64)
        for src, theta in reward_models:
            theta = theta.to(torch.float64)
            x = float((c_theta * theta).sum())
            with torch.no_grad():
                fs_cpu = fs.to("cpu", torch.float64)
                vals = fs_cpu.values(theta)
                vio = float(vals.max().clamp_min(0)) if vals.numel() else 0.0
                inside = bool(fs_cpu.space.contains(theta, FEASIBILITY_TOLERANCE)) and vio <= FEASIBILITY_TOLERANCE
            ests.append({"x": x, "source": src, "worst_case_loss": float(max(x - m, M - x)),
                         "in_feasible_set": inside})
    return {
        "audit": name,
        "m": m,
        "M": M,
        "x_robust": (M + m) / 2,
        "uninformativeness": (M - m) / 2,
        "estimates": ests,
        "solver": {"method": method, "iterations": None if iterations is None else int(iterations),
                   "max_violation": float(max_violation), "seconds": float(seconds)},
        "reward_min": _reward_json(fs, theta_min),
        "reward_max": _reward_json(fs, theta_max),
    }


def solve_audits(
    audits: Sequence[tuple[str, FeasibleSet]],
    c: Tensor,
    *,
    method: str = "pdsm",
    config: PDSMConfig | None = None,
    device: str | torch.device | None = None,
    estimates: Sequence[float] = (),
    reward_models: Sequence[tuple[str, Tensor]] = (),
    callback: ProgressCallback | None = None,
    on_entry: Callable[[dict], None] | None = None,
    check_feasibility: bool = True,
    chunk_size: int | None = None,
) -> list[dict]:
    """Solve ``audits`` (name, single feasible set sharing space and demonstrations) for ``c (H, S, A)``.

    PDSM: one batched solve over every feasible audit (``FeasibleSet.stack``); LP: one exact
    solve per audit.  Returns one report entry per audit, in the given order; ``on_entry`` is
    called with each finished entry (for a journal).  ``callback``: the solver's
    :class:`~robrel_torch.solvers.result.SolverProgress`.  ``chunk_size``: audits per batched PDSM solve (default ``MAX_BATCH``);
    the results do not depend on it (each audit of a batch is solved independently).
    """
    chunk = MAX_BATCH if chunk_size is None else int(chunk_size)
    if chunk < 1:
        raise InputDataError(f"chunk_size: expected a positive integer, got {chunk_size!r}")
    entries: dict[str, dict] = {}

    def done(entry: dict) -> None:
        entries[entry["audit"]] = entry
        if on_entry is not None:
            on_entry(entry)

    def feasible(name: str, fs: FeasibleSet) -> bool:
        """Slater-slack check: an empty set is reported with its conflicts; xi ~ 0 is warned about."""
        if not check_feasibility:
            return True
        try:
            xi = slater_slack(fs).xi
            if xi < EMPTY_SLACK:
                done(error_entry(name, infeasible_error(fs)))
                return False
        except RobrelError as exc:
            done(error_entry(name, exc))
            return False
        if xi < SLATER_TOLERANCE * fs.space.shape[0]:
            warnings.warn(f"audit {name}: no strictly feasible reward (Slater slack {xi:.3g}); the theorem's "
                          "guarantees for PDSM do not apply", SlaterWarning, stacklevel=2)
        return True

    # LP: checked audit by audit, just before solving
    ok = [(name, fs) for name, fs in (audits if method != "lp" else ()) if feasible(name, fs)]

    if method == "lp":
        for i, (name, fs) in enumerate(audits):
            t0 = time.perf_counter()
            if not feasible(name, fs):
                continue
            try:
                fsd = fs if device is None else fs.to(device)
                cd = c.to(fsd.space.device, fsd.space.dtype)
                lo, hi = solve_bounds(fsd, cd, method="lp")
            except InfeasibleFeedbackError:
                done(error_entry(name, infeasible_error(fs)))
            except RobrelError as exc:
                done(error_entry(name, exc))
            else:
                secs = time.perf_counter() - t0
                done(entry_from_solution(name, fs, c, float(lo.value), float(hi.value), lo.theta, hi.theta,
                                         float(torch.maximum(lo.max_violation, hi.max_violation)), "lp", None,
                                         secs, estimates, reward_models))
    else:
        for start in range(0, len(ok), chunk):
            part = ok[start:start + chunk]
            t0 = time.perf_counter()
            try:
                batch = FeasibleSet.stack([fs for _, fs in part])
                if device is not None:
                    batch = batch.to(device)
                cb = c.to(batch.space.device, batch.space.dtype).expand(len(part), *c.shape).contiguous()
                lo, hi = solve_bounds(batch, cb, method="pdsm", config=config, callback=callback)
            except RobrelError as exc:
                for name, _ in part:
                    done(error_entry(name, exc))
                continue
            secs = (time.perf_counter() - t0) / len(part)
            vio = torch.maximum(lo.max_violation, hi.max_violation).cpu()
            lv, hv = lo.value.cpu().to(torch.float64), hi.value.cpu().to(torch.float64)
            for b, (name, fs) in enumerate(part):
                done(entry_from_solution(name, fs, c, float(lv[b]), float(hv[b]), lo.theta[b].cpu(),
                                         hi.theta[b].cpu(), float(vio[b]), "pdsm", lo.iterations, secs,
                                         estimates, reward_models))
    return [entries[name] for name, _ in audits]
