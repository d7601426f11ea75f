"""The audit: assessing a policy preference robustly (sections 4-5 of the paper).

:func:`audit` is the one pipeline every entry point runs (the Python API, the ``robrel`` command
through :func:`~robrel_torch.io.named_audits.solve_audits`, data-driven audits, dask), a
short driver over named steps:

1. validate the inputs (occupancies or the objective ``c = d^pi1 - d^pi2``, estimates, rewards);
2. the feasibility step (:func:`~robrel_torch.auditing.feasibility.check_feasibility`): empty
   sets, relaxations, the Slater point and slack and its :class:`~robrel_torch.errors.SlaterWarning`;
3. solve both bounds with the solver table (:func:`~robrel_torch.solvers.table.solve_bounds`:
   the exact LP, PDSM or PDHG; ``"auto"`` picks by size); under ``certify=True`` a first-order
   solver stops on the certified gap (:mod:`~robrel_torch.auditing.certified_gap`);
4. certify them (:mod:`~robrel_torch.auditing.certificate`), on request;
5. audit the given rewards and estimates, and build the
   :class:`~robrel_torch.auditing.audit_report.AuditReport` (worst-case losses ``max(x - m, M - x)``).

An audited estimate can be a number ``x`` (what a trained reward model says) or a reward
(theta, or a tabular ``(H, S, A)`` reward): the report then gives the ``x`` it implies and
whether that reward lies in the feasible set, per element of a batch.
"""

from __future__ import annotations

import time
import warnings
from typing import Sequence

import torch
from torch import Tensor

from ..errors import ConvergenceWarning, InputDataError
from ..model.scalar_input import is_choice
from ..model.feasible_set import FeasibleSet
from ..model.feedback import check_occupancy
from ..model.tensor_input import as_tensor
from ..solvers.result import ProgressCallback
from ..solvers.table import METHODS, SolverConfig, check_config, choose_method, solve_bounds
from .audit_report import (AuditReport, RewardEstimate, read_estimates, report_from_bounds, reward_estimate,
                           worst_case_loss)
from .certificate import LP_VALUE_TOLERANCE, Certificate, CertifiedBounds, certify_bounds
from .certified_gap import CERTIFY_TOL, CertifiedGapRule, certified_config
from .feasibility import (AUTO_LP_VARIABLES, FEASIBILITY_MODES, FEASIBILITY_TOLERANCE, SLATER_TOLERANCE,
                          Feasibility, check_feasibility)
from .slater_point import SlaterPoint
from .threads import choose_threads, intra_op_threads

__all__ = ["AuditReport", "Certificate", "RewardEstimate", "SlaterPoint", "audit", "audit_objective",
           "check_audit_arguments", "worst_case_loss", "choose_method", "FEASIBILITY_TOLERANCE", "FEASIBILITY_MODES", "SLATER_TOLERANCE",
           "AUTO_LP_VARIABLES", "LP_VALUE_TOLERANCE", "CERTIFY_TOL"]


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
    names: Sequence[str] | None = None,
    threads: int | None = None,
    certify_tol: float = CERTIFY_TOL,
    slater: SlaterPoint | None = None,
) -> AuditReport:
    """Audit the policy preference ``J^pi1 - J^pi2`` over ``feasible_set``.

    Args:
        feasible_set: single, or a batch ``(B,)`` from :meth:`FeasibleSet.stack`.
        d_pi1, d_pi2: occupancies ``(H, S, A)`` (or ``(B, H, S, A)`` for a batch) of the
            compared policies in the application environment.
        x: estimates to audit (a number or a sequence); their worst-case losses are reported.
        rewards: rewards to audit, each theta ``(k,)`` or a tabular ``(H, S, A)`` reward (one
            reward for every element of a batch), or ``(B, k)`` / ``(B, H, S, A)`` (one per
            element); each gives a :class:`RewardEstimate` of shape ``(*batch,)``.
        method: ``"auto"`` (default: the fastest solver for the problem's size, see
            :func:`~robrel_torch.solvers.table.choose_method`; a ``config`` names its solver),
            ``"pdsm"`` (the paper's primal-dual subgradient method), ``"lp"`` (exact, scipy
            HiGHS) or ``"pdhg"`` (a PDLP-style first-order method on the value-variable LP,
            for large problems).  ``report.method`` says which ran.
        config: the solver's config (:class:`~robrel_torch.solvers.lp.LPConfig`,
            :class:`~robrel_torch.solvers.pdsm.PDSMConfig` or
            :class:`~robrel_torch.solvers.pdhg.PDHGConfig`); it names its solver under ``method="auto"``.
        callback: a :class:`~robrel_torch.solvers.result.SolverProgress` at every check of the solver.
        device: run on this device (``"cpu"``, ``"cuda"``); default: the feasible set's.
        certify: also compute a :class:`Certificate` (intervals that provably contain ``m`` and
            ``M``) and report the certified worst-case losses of ``x`` and of the audited rewards.
            A first-order solver then stops on the certified gap: once both certified intervals of
            every element are at most ``certify_tol * H`` wide (its own tolerances are switched
            off; its iteration budget and time limit stay those of ``config``).
        feasibility: before solving, decide whether the feasible set is empty and compute its
            Slater slack ``xi`` (an LP per element): ``"check"`` (raise
            :class:`InfeasibleFeedbackError` when some element is empty, warn
            :class:`SlaterWarning` when ``xi ~ 0``), ``"auto"`` (default: check when the LP is
            small, ``<= 20,000`` variables, or when certifying), ``"skip"``, ``"relax"`` (on an
            empty single set, audit the smallest uniform relaxation ``t_i + |xi|`` instead and
            report it) or ``"relax-total"`` (per constraint, the relaxation of least total violation).
        names: one name per element of a batch, used in warnings and errors instead of indices.
        threads: intra-op threads (``torch.set_num_threads``) of the solve; default: chosen from
            the problem's size (one where the work per iteration is small, see
            :func:`~robrel_torch.auditing.threads.choose_threads`; a set ``OMP_NUM_THREADS`` is
            kept).  The caller's setting is restored afterwards.
        certify_tol: the certified-gap target, in units of ``H`` (default :data:`CERTIFY_TOL`; the unit is
            ``fs.space.tolerance_unit()``, ``H * min(1, spread)``, as for the solvers' tolerances).
        slater: a :class:`SlaterPoint` of an earlier audit of the same feedback (or of less feedback,
            e.g. ``report.slater``): re-verified exactly on this set and reused where it is still
            strictly feasible, instead of computing a new one.

    Raises:
        InfeasibleFeedbackError: the feasible set is empty (found by the check or the LP); for
            a batch, ``error.elements`` lists the empty elements when the check found them.
        InputDataError: shapes or values are malformed, or ``device`` is not available here.
    """
    check_audit_arguments(feasible_set, rewards, certify, names, slater, config)
    fs = feasible_set if device is None else feasible_set.to(device)
    c = application_objective(fs, d_pi1, d_pi2)
    return audit_objective(fs, c, x, rewards=rewards, method=method, config=config, callback=callback,
                           certify=certify, feasibility=feasibility, names=names, threads=threads,
                           certify_tol=certify_tol, slater=slater)


def application_objective(fs: FeasibleSet, d_pi1: Tensor, d_pi2: Tensor) -> Tensor:
    """``c = d_pi1 - d_pi2`` ``(*batch, H, S, A)`` after checking both occupancies (``(H, S, A)`` or ``(*batch, H, S, A)``)."""
    space = fs.space
    shape, batch = tuple(space.shape), fs.batch_shape
    d1, d2 = as_tensor(d_pi1, "d_pi1"), as_tensor(d_pi2, "d_pi2")
    for name, d in (("d_pi1", d1), ("d_pi2", d2)):
        if tuple(d.shape[-3:]) != shape or d.dim() not in (3, 3 + len(batch)):
            raise InputDataError(f"{name}: expected an occupancy of shape {batch + shape} or {shape}, got {tuple(d.shape)}")
        for row in d.reshape(-1, *shape):
            check_occupancy(row, name, shape)
    return (d1.to(space.device, space.dtype) - d2.to(space.device, space.dtype)).expand(*batch, *shape).contiguous()


def audit_objective(
    feasible_set: FeasibleSet,
    c: Tensor,
    x: Tensor | float | Sequence[float] | None = None,
    *,
    rewards: Sequence[Tensor] = (),
    method: str = "auto",
    config: SolverConfig | None = None,
    device: torch.device | str | None = None,
    callback: ProgressCallback | None = None,
    certify: bool = False,
    feasibility: str = "auto",
    names: Sequence[str] | None = None,
    threads: int | None = None,
    certify_tol: float = CERTIFY_TOL,
    slater: SlaterPoint | None = None,
) -> AuditReport:
    """:func:`audit` for a given objective ``c = d^pi1 - d^pi2``, ``(H, S, A)`` or ``(*batch, H, S, A)``
    (what a bundle stores); every other argument as for :func:`audit`."""
    check_audit_arguments(feasible_set, rewards, certify, names, slater, config)
    fs = feasible_set if device is None else feasible_set.to(device)
    c = _objective(fs, c)
    est = read_estimates(x)
    thetas = [reward_parameters(fs, rew, i) for i, rew in enumerate(rewards)]
    _check_names(fs, names)
    if not is_choice(method, METHODS):
        raise InputDataError(f"method must be one of {METHODS}, got {method!r}")
    if not (isinstance(certify_tol, (int, float)) and certify_tol > 0):
        raise InputDataError(f"certify_tol must be a positive number (units of H), got {certify_tol!r}")
    with intra_op_threads(choose_threads(fs, threads)):
        run = choose_method(fs, config) if method == "auto" else method
        feas = check_feasibility(fs, feasibility, certify=certify, names=names, slater=slater)
        fs = feas.feasible_set
        t0 = time.perf_counter()
        lo, hi, bounds = _solve(fs, c, run, config, callback, feas if certify else None, certify_tol)
        seconds = time.perf_counter() - t0
        certificate = certify_bounds(fs, c, lo, hi, feas.slater, bounds) if certify else None
        if bounds is not None and getattr(config, "warn", True):
            _warn_if_wide(certificate, certify_tol * fs.space.tolerance_unit(), lo)
        # the audited rewards' worst-case losses: the certified (outer) ones when certifying, as for the numbers x
        m, M = (lo.value, hi.value) if certificate is None else (certificate.m_lower, certificate.M_upper)
        audited = tuple(reward_estimate(fs, c, theta, m, M) for theta in thetas)
    return report_from_bounds(lo, hi, estimates=est, seconds=seconds, rewards=audited, certificate=certificate,
                              feasibility=feas)


def _solve(fs: FeasibleSet, c: Tensor, run: str, config: SolverConfig | None, callback: ProgressCallback | None,
           certify: Feasibility | None, tol: float):
    """Both bounds; when certifying with a first-order solver, stopped by the certified-gap rule.

    Returns ``(lo, hi, bounds)``: ``bounds`` the certified bounds the rule collected (``None`` otherwise).
    """
    if certify is None or run == "lp":
        lo, hi = solve_bounds(fs, c, method=run, config=config, callback=callback)
        return lo, hi, None
    bounds = CertifiedBounds(fs, c, certify.slater)
    rule = CertifiedGapRule(bounds, tol * fs.space.tolerance_unit(), callback)
    lo, hi = solve_bounds(fs, c, method=run, config=certified_config(run, config), callback=rule)
    return lo, hi, bounds


def _warn_if_wide(certificate: Certificate, target: float, lo) -> None:
    """A :class:`ConvergenceWarning` when some certified interval is wider than ``target`` (the budget ran out)."""
    if bool((certificate.gap <= target).all()):
        return
    worst_m, worst_M = float(certificate.m_width.max()), float(certificate.M_width.max())
    warnings.warn(f"certify: {lo.method} stopped ({lo.status}) after {lo.iterations} iterations with certified "
                  f"intervals up to {worst_m:.3g} (m) and {worst_M:.3g} (M) wide, above the target {target:.3g} "
                  f"(certify_tol x the tolerance unit); raise the iteration budget", ConvergenceWarning, stacklevel=4)


def _objective(fs: FeasibleSet, c: Tensor) -> Tensor:
    """``c`` as ``(*batch, H, S, A)`` in the space's dtype and device, checked to be finite."""
    space = fs.space
    shape, batch = tuple(space.shape), fs.batch_shape
    c = as_tensor(c, "c")
    if tuple(c.shape) not in (shape, batch + shape):
        raise InputDataError(f"c: expected shape {batch + shape} or {shape}, got {tuple(c.shape)}")
    if not torch.isfinite(c).all():
        raise InputDataError("c: the objective d_pi1 - d_pi2 must be finite")
    return c.to(space.device, space.dtype).expand(*batch, *shape).contiguous()


def reward_parameters(fs: FeasibleSet, reward: Tensor, i: int) -> Tensor:
    """theta ``(*batch, k)`` of audited reward ``i``: ``(k,)`` / ``(H, S, A)`` shared by the batch, or one per element."""
    space, batch = fs.space, fs.batch_shape
    r = as_tensor(reward, f"rewards[{i}]", space.dtype, space.device)
    if not bool(torch.isfinite(r).all()):
        raise InputDataError(f"rewards[{i}]: non-finite entries (a diverged reward model?); every entry must be finite")
    single = ((space.dim,), tuple(space.shape))
    if tuple(r.shape) in single or not batch:
        return space.parameters_of(r).expand(*batch, space.dim)
    if tuple(r.shape[:len(batch)]) != batch or tuple(r.shape[len(batch):]) not in single:
        raise InputDataError(f"rewards[{i}]: expected shape {single[0]}, {single[1]} or with the batch shape "
                             f"{batch} in front, got {tuple(r.shape)}")
    flat = r.reshape(-1, *r.shape[len(batch):])
    return torch.stack([space.parameters_of(row) for row in flat]).reshape(*batch, space.dim)


def check_audit_arguments(fs: object, rewards: object = (), certify: object = False, names: object = None,
                          slater: object = None, config: object = None) -> None:
    """The types of :func:`audit`'s arguments that are not tensors (those are read by :func:`as_tensor`), for every
    audit entry point (:func:`audit`, :func:`audit_objective`, ``deploy_reward``, ``audit_trajectories``)."""
    if not isinstance(fs, FeasibleSet):
        raise InputDataError(f"feasible_set: expected a FeasibleSet, got {type(fs).__name__}")
    if fs.batch_shape == (0,):
        raise InputDataError("feasible_set: an empty batch (0 elements), nothing to audit")
    if not isinstance(rewards, (list, tuple)):
        raise InputDataError(f"rewards: expected a list of rewards, got {type(rewards).__name__}")
    if not isinstance(certify, bool):
        raise InputDataError(f"certify: expected true or false, got {certify!r}")
    if names is not None and not (isinstance(names, (list, tuple)) and all(isinstance(n, str) for n in names)):
        raise InputDataError(f"names: expected a list of strings, got {names!r}")
    if slater is not None and not isinstance(slater, SlaterPoint):
        raise InputDataError(f"slater: expected a SlaterPoint (e.g. report.slater), got {type(slater).__name__}")
    check_config(config)


def _check_names(fs: FeasibleSet, names: Sequence[str] | None) -> None:
    if names is None:
        return
    expected = fs.batch_shape[0] if len(fs.batch_shape) == 1 else None
    if expected is None or len(names) != expected:
        raise InputDataError(f"names: expected one name per batch element of a batch {fs.batch_shape}, "
                             f"got {len(names)} names")
