"""Constraints that no reward satisfies on their own: a threshold below the least value of its left side.

A trajectory comparison with ``t = -1e25`` (a typo, or ``compare-assertions --margin 1e300``) makes the
feasible set empty whatever the other feedback says, and it is beyond the exact LP's range: HiGHS reads a
bound of magnitude ``1e20`` or more as infinite and refuses the model.  :func:`unsatisfiable_rows` finds such
constraints from :meth:`~robrel_torch.model.feasible_set.FeasibleSet.least_values` in ``O(n k)``, without a
solve, so that the feasibility step and the LPs can name them instead of failing inside the solver.

The test is one-sided: a flagged constraint cannot hold (its threshold lies below a lower bound of its left
side), while a set whose constraints each can hold may still be empty together; the Slater-slack LP decides
those.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..errors import InfeasibleFeedbackError
from .feasible_set import FeasibleSet

__all__ = ["UNSATISFIABLE_TOL", "unsatisfiable_rows", "unsatisfiable_error", "raise_if_unsatisfiable"]

#: A threshold more than this below its constraint's least value cannot hold (the Slater slack's "empty" cut-off).
UNSATISFIABLE_TOL = 1e-9
#: How many of an element's unsatisfiable constraints a message names.
NAMED = 3


def unsatisfiable_rows(fs: FeasibleSet, tol: float = UNSATISFIABLE_TOL, least: Tensor | None = None) -> Tensor:
    """``(*batch, n)`` bool: constraints whose threshold is below the least value of their left side by more than
    :func:`_margin` (:meth:`~robrel_torch.model.feasible_set.FeasibleSet.least_values`, or ``least`` when the caller
    has computed them); each makes its set empty."""
    t = fs.tensors.thresholds()
    least = fs.least_values() if least is None else least
    return t < least - _margin(fs, t, least, tol)


def _margin(fs: FeasibleSet, t: Tensor, least: Tensor, tol: float) -> Tensor:
    """``tol`` plus the rounding of ``least`` in the set's dtype, ``256 eps (|t| + |least| + H)``: in float32 an
    optimal expert's bound (0 in exact arithmetic) can come out at ``+1e-7``, above its threshold 0."""
    eps = torch.finfo(least.dtype).eps
    return tol + 256 * eps * (t.abs() + least.abs() + fs.space.shape[0])


def _describe(labels: tuple[str | None, ...], t: Tensor, least: Tensor, bad: Tensor) -> tuple[str, list[str]]:
    """A clause naming the first :data:`NAMED` unsatisfiable constraints of one element (thresholds ``t (n,)``,
    least values ``least (n,)``, mask ``bad (n,)``), and the labels of all of them."""
    rows = bad.nonzero().flatten().tolist()
    names = [labels[i] or f"constraint {i + 1}" for i in rows]
    parts = [f"{names[j]} (threshold {float(t[i]):.4g}, while its left side is at least {float(least[i]):.4g})"
             for j, i in enumerate(rows[:NAMED])]
    more = f" and {len(rows) - NAMED} more" if len(rows) > NAMED else ""
    return f"{', '.join(parts)}{more} cannot hold for any reward of the reward space", names


def unsatisfiable_error(fs: FeasibleSet, subjects: list[str] | None = None) -> InfeasibleFeedbackError | None:
    """The :class:`InfeasibleFeedbackError` of a set with unsatisfiable constraints, or ``None`` when it has none.

    ``subjects``: how the message names the batch's elements (default ``batch element i``); ``conflicting``
    holds the labels of a single set's unsatisfiable constraints, ``elements`` the empty elements of a batch.
    """
    t, least = fs.tensors.thresholds(), fs.least_values()
    bad = unsatisfiable_rows(fs, least=least)
    if not bool(bad.any()):
        return None
    hint = "; use feasibility='relax' to audit the smallest relaxation"
    if fs.batch_shape == ():
        clause, names = _describe(fs.constraint_labels(), t, least, bad)
        return InfeasibleFeedbackError(f"the feasible set is empty: {clause}{hint}", conflicting=tuple(names))
    elements = bad.any(-1).nonzero().flatten().tolist()
    clauses = []
    for b in elements:
        clause, _ = _describe(fs.constraint_labels(b), t[b], least[b], bad[b])
        who = subjects[b] if subjects is not None else f"batch element {b}"
        clauses.append(f"{who}: {clause}")
    return InfeasibleFeedbackError(f"the feasible set is empty ({'; '.join(clauses)}){hint}", elements=elements)


def raise_if_unsatisfiable(fs: FeasibleSet, subjects: list[str] | None = None) -> None:
    """Raise :func:`unsatisfiable_error`'s error when ``fs`` has a constraint no reward satisfies on its own."""
    error = unsatisfiable_error(fs, subjects)
    if error is not None:
        raise error
