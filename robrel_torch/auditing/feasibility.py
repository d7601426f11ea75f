"""The feasibility step of an audit: is the feasible set empty, and is it strictly feasible?

Before solving, :func:`check_feasibility` names the constraints that no reward satisfies on their own
(:func:`~robrel_torch.model.unsatisfiable.unsatisfiable_error`, without a solve), then computes the Slater slack ``xi`` of every element of
the feasible set, the largest margin with which some reward in the box satisfies every
constraint, and a reward attaining it (the Slater point, :mod:`~robrel_torch.auditing.slater_point`):
on small sets by the exact LP (:func:`~robrel_torch.solvers.lp.slater_slack`, one per element),
on large ones by a first-order solve whose point is verified exactly (``xi`` is then its verified
slack, a lower bound on the largest), the exact LP deciding what the first-order solve leaves open.
Sets of many linear rows and L2 balls use constraint generation
(:func:`~robrel_torch.solvers.table.slack_of`).

- ``xi < EMPTY_SLACK``: the set is empty.  An :class:`InfeasibleFeedbackError` whose
  ``elements`` are the empty batch elements, or, under ``feasibility="relax"`` /
  ``"relax-total"``, the smallest relaxation of the thresholds is audited instead;
- ``xi < SLATER_TOLERANCE * unit``: feasible, but no reward is strictly feasible: a
  :class:`SlaterWarning`, since the theorem's guarantees for PDSM need Slater's condition.  ``unit`` is
  ``fs.space.tolerance_unit()`` (``H * min(1, spread)``, as for the solvers' tolerances): a set and its copy
  with the box and thresholds scaled by ``1e-3`` pass or fail the test together.

:func:`reward_membership` is the test "this reward lies in the feasible set" applied to
audited rewards, to :data:`FEASIBILITY_TOLERANCE`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from ..errors import InfeasibleFeedbackError, InputDataError, SlaterWarning
from ..model.scalar_input import is_choice
from ..model.feasible_set import FeasibleSet
from ..model.unsatisfiable import raise_if_unsatisfiable
from ..solvers.lp import lp_size, minimum_total_violation
from ..solvers.table import slack_of
from .slater_point import SlaterPoint, exact_point, slater_point

__all__ = ["FEASIBILITY_MODES", "AUTO_LP_VARIABLES", "EMPTY_SLACK", "SLATER_TOLERANCE", "FEASIBILITY_TOLERANCE",
           "Feasibility", "slater_slacks", "strict_slack", "check_feasibility", "empty_error",
           "warn_if_not_strictly_feasible", "reward_membership"]

#: ``feasibility=`` modes of :func:`~robrel_torch.auditing.pipeline.audit`.
FEASIBILITY_MODES = ("auto", "check", "skip", "relax", "relax-total")
#: ``feasibility="auto"`` runs the Slater-slack LP only up to this many LP variables.
AUTO_LP_VARIABLES = 20_000
#: A Slater slack below this means the feasible set is empty.
EMPTY_SLACK = -1e-9
#: Slack below ``SLATER_TOLERANCE * fs.space.tolerance_unit()`` counts as "no strictly feasible reward".
SLATER_TOLERANCE = 1e-6
#: Tolerance of "lies in the feasible set" for audited rewards (box and every constraint).
FEASIBILITY_TOLERANCE = 1e-6
#: A float32 set's relaxation is raised by this many of its rounding units (relative to ``1 + |t_i + delta_i|``): the
#: smallest relaxation leaves a set without slack, and rounding ``t_i + delta_i`` to float32 had emptied it again
#: (``feasibility="relax"`` then failed in HiGHS, "model_status is Unknown", and ``"relax-total"`` said "empty").
RELAX_ROUNDING_UNITS = 4
#: The relaxation modes refuse a threshold more than this many times ``1 + |least value|`` below its constraint's
#: least value: float64 keeps 16 digits, so adding such a relaxation to every threshold keeps fewer than 7 of them.
RELAXABLE_GAP = 1e9


@dataclass(frozen=True, eq=False)
class Feasibility:
    """What the feasibility step found.

    Attributes:
        feasible_set: the set to solve (the relaxed one after a relaxation).
        slack: ``(*batch,)`` float64 Slater slack ``xi`` of ``feasible_set``, ``None`` when not computed.
        slater_point: ``(*batch, k)`` a reward attaining it (the most strictly feasible one), or ``None``.
        relaxation: ``(n,)`` threshold increases applied to an empty set, else ``None``.
        slater: the :class:`~robrel_torch.auditing.slater_point.SlaterPoint` (verified slack, upper bound), or ``None``.
    """

    feasible_set: FeasibleSet
    slack: Tensor | None = None
    slater_point: Tensor | None = None
    relaxation: Tensor | None = None
    slater: SlaterPoint | None = None


def slater_slacks(fs: FeasibleSet) -> tuple[Tensor, Tensor]:
    """Slater slack ``(*batch,)`` float64 and the most strictly feasible reward ``(*batch, k)`` (one LP per element),
    on the feasible set's device."""
    dev = fs.space.device
    if fs.batch_shape == ():
        s = slack_of(fs)
        return torch.tensor(s.xi, dtype=torch.float64, device=dev), s.theta
    res = [slack_of(fs[b]) for b in range(fs.batch_shape[0])]
    return torch.tensor([r.xi for r in res], dtype=torch.float64, device=dev), torch.stack([r.theta for r in res])


def _subjects(fs: FeasibleSet, names: Sequence[str] | None, indices: Sequence[int]) -> list[str]:
    """How messages name the elements ``indices``: ``the feasible set``, ``audit NAME`` or ``batch element i``."""
    if fs.batch_shape == ():
        return ["the feasible set"]
    if names is not None:
        return [f"audit {names[i]}" for i in indices]
    return [f"batch element {i}" for i in indices]


def empty_error(fs: FeasibleSet, xi: Tensor, names: Sequence[str] | None = None) -> InfeasibleFeedbackError:
    """The error of a feasible set with empty elements (``xi (*batch,) < EMPTY_SLACK``); ``elements`` lists them."""
    bad = [i for i, v in enumerate(xi.reshape(-1).tolist()) if v < EMPTY_SLACK]
    where = "" if fs.batch_shape == () else f" ({', '.join(_subjects(fs, names, bad))})"
    return InfeasibleFeedbackError(
        f"the feasible set is empty{where}: no reward in the box satisfies every constraint "
        f"(Slater slack {float(xi.min()):.4g} < 0); use feasibility='relax' to audit the smallest relaxation",
        elements=() if fs.batch_shape == () else bad)


def strict_slack(fs: FeasibleSet) -> float:
    """The least Slater slack of a strictly feasible set: ``SLATER_TOLERANCE * fs.space.tolerance_unit()``."""
    return SLATER_TOLERANCE * fs.space.tolerance_unit()


def warn_if_not_strictly_feasible(fs: FeasibleSet, xi: Tensor, names: Sequence[str] | None = None) -> None:
    """One :class:`SlaterWarning` per element whose slack ``xi (*batch,)`` is below :func:`strict_slack`."""
    limit = strict_slack(fs)
    flat = xi.reshape(-1).tolist()
    low = [i for i, v in enumerate(flat) if v < limit]
    for i, subject in zip(low, _subjects(fs, names, low)):
        warnings.warn(f"{subject}: no strictly feasible reward (Slater slack {flat[i]:.3g}); the theorem's "
                      "guarantees for PDSM do not apply", SlaterWarning, stacklevel=4)


def _relax(fs: FeasibleSet, mode: str, xi: Tensor) -> tuple[FeasibleSet, Tensor]:
    """The relaxation of an empty single set: uniform ``|xi|`` (``"relax"``) or of least total violation."""
    if fs.batch_shape != ():
        raise InputDataError("feasibility='relax': relax the audits of a batch one at a time")
    if mode == "relax":
        relaxation = torch.full((fs.n_constraints,), -float(xi), dtype=fs.space.dtype, device=fs.space.device)
    else:
        fs.space.require_box("feasibility='relax-total' (an LP)")
        _, relaxation = minimum_total_violation(fs)
    if fs.space.dtype != torch.float64:  # the smallest relaxation leaves no slack: keep it through the rounding
        t = fs.tensors.thresholds().to(relaxation)
        relaxation = relaxation + RELAX_ROUNDING_UNITS * torch.finfo(fs.space.dtype).eps * (1 + (t + relaxation).abs())
    warnings.warn(f"the feasible set is empty (Slater slack {float(xi):.4g}); auditing the relaxation "
                  f"t_i + delta_i with sum(delta) = {float(relaxation.sum()):.4g} instead", SlaterWarning,
                  stacklevel=4)
    return fs.with_thresholds(relaxation), relaxation


def check_feasibility(fs: FeasibleSet, mode: str = "check", *, certify: bool = False,
                      names: Sequence[str] | None = None, slater: SlaterPoint | None = None) -> Feasibility:
    """The feasibility step of :func:`~robrel_torch.auditing.pipeline.audit` (see its ``feasibility=``).

    ``"skip"`` (and ``"auto"`` above :data:`AUTO_LP_VARIABLES` LP variables) computes nothing
    unless ``certify`` (a certificate needs the Slater point).  ``names``: one per batch
    element, used in the messages.  ``slater``: an earlier Slater point to re-verify and reuse
    (:func:`~robrel_torch.auditing.slater_point.slater_point`).

    The Slater point comes from :func:`~robrel_torch.auditing.slater_point.slater_point` (the exact LP on
    small sets, a first-order solve on large ones).  An element is decided by it when its verified
    slack is ``>= strict_slack(fs)`` (strictly feasible) or its upper bound is below
    it (no strictly feasible reward; empty below :data:`EMPTY_SLACK`); the
    exact LP decides the others.  The relaxation modes run the exact LP throughout.

    Raises:
        InfeasibleFeedbackError: some element is empty (``elements`` lists them) and ``mode``
            does not relax.
    """
    if not is_choice(mode, FEASIBILITY_MODES):
        raise InputDataError(f"feasibility must be one of {FEASIBILITY_MODES}, got {mode!r}")
    if mode in ("relax", "relax-total"):
        _require_relaxable(fs)
        return _relaxed(fs, mode, names)
    if mode != "skip" or certify:
        _raise_if_unsatisfiable(fs, names)
    if not certify and (mode == "skip" or (mode == "auto" and lp_size(fs) > AUTO_LP_VARIABLES)):
        return Feasibility(fs)
    limit = strict_slack(fs)
    point = slater_point(fs, previous=slater, floor=limit)
    point = _decided(fs, point, limit)
    xi = point.xi
    if bool((xi < EMPTY_SLACK).any()):
        raise empty_error(fs, xi, names)
    warn_if_not_strictly_feasible(fs, xi, names)
    return Feasibility(fs, xi, point.theta, None, point)


def _raise_if_unsatisfiable(fs: FeasibleSet, names: Sequence[str] | None) -> None:
    """The error of :func:`~robrel_torch.model.unsatisfiable.unsatisfiable_error` (a constraint no reward of the
    space satisfies), found in ``O(n k)`` before any LP: even where ``"auto"`` skips the LP on a large set."""
    raise_if_unsatisfiable(fs, None if fs.batch_shape == () else _subjects(fs, names, range(fs.batch_shape[0])))


def _require_relaxable(fs: FeasibleSet) -> None:
    """Raise :class:`InputDataError` when a threshold lies more than :data:`RELAXABLE_GAP` scales below its
    constraint's least value (a relaxation that large would swamp every other threshold)."""
    t, least = fs.tensors.thresholds(), fs.least_values()
    far = (least - t) > RELAXABLE_GAP * (1 + least.abs())
    if not bool(far.any()):
        return
    n = t.shape[-1]
    flat = int(far.reshape(-1).nonzero()[0])
    b, i = divmod(flat, n)
    label = fs.constraint_labels(None if fs.batch_shape == () else b)[i] or f"constraint {i + 1}"
    raise InputDataError(
        f"feasibility='relax': {label} has threshold {float(t.reshape(-1, n)[b, i]):.4g}, more than "
        f"{RELAXABLE_GAP:g} times its scale below the least value its left side takes "
        f"({float(least.reshape(-1, n)[b, i]):.4g}); relaxing it would swamp every other threshold: fix the threshold")


def _decided(fs: FeasibleSet, point: SlaterPoint, limit: float) -> SlaterPoint:
    """``point``, with the exact LP's where it decides neither "strictly feasible" nor "not strictly feasible"."""
    strict = point.slack >= limit
    none_strict = (point.upper < limit) & ((point.slack >= EMPTY_SLACK) | (point.upper < EMPTY_SLACK))
    undecided = ~(point.exact | strict | none_strict)
    if not bool(undecided.any()):
        return point
    return point.select(~undecided, exact_point(fs))


def _relaxed(fs: FeasibleSet, mode: str, names: Sequence[str] | None) -> Feasibility:
    """The exact LP's feasibility step; an empty single set is replaced by its smallest relaxation."""
    point = exact_point(fs)
    relaxation = None
    if bool((point.xi < EMPTY_SLACK).any()):
        fs, relaxation = _relax(fs, mode, point.xi)
        point = exact_point(fs)
    warn_if_not_strictly_feasible(fs, point.xi, names)
    return Feasibility(fs, point.xi, point.theta, relaxation, point)


def reward_membership(fs: FeasibleSet, theta: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Whether rewards ``theta (*batch, k)`` lie in the feasible set, to :data:`FEASIBILITY_TOLERANCE`.

    Returns ``(values (*batch, n), max_violation (*batch,), inside (*batch,) bool)``: every
    constraint value, the largest violation (0 when all hold) and "the box and every
    constraint hold".
    """
    with torch.no_grad():
        values = fs.values(theta)
        if values.shape[-1]:
            violation = values.max(-1).values.clamp_min(0)
        else:
            violation = values.new_zeros(values.shape[:-1])
        inside = fs.space.contains(theta, FEASIBILITY_TOLERANCE) & (violation <= FEASIBILITY_TOLERANCE)
    return values, violation, inside
