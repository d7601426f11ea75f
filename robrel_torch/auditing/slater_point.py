"""The Slater point of an audit: a verified strictly feasible reward, computed once and reused.

The certificate (:mod:`~robrel_torch.auditing.certificate`) moves the solver's rewards towards a
strictly feasible reward until every constraint holds; the feasibility step
(:mod:`~robrel_torch.auditing.feasibility`) decides from it that a set is not empty.
:func:`slater_point` computes it:

- with the exact Slater-slack LP (:func:`~robrel_torch.solvers.table.slack_of`: the LP, or constraint
  generation for many linear rows or an L2 ball; one per element)
  when the LP has at most :data:`SLATER_LP_VARIABLES` variables (HiGHS is faster there: 0.09 s vs
  0.39 s at (12, 3, 5), 1.3 s vs 0.5 s at (20, 3, 8), one thread), or when asked (``method="lp"``);
- otherwise with a first-order solver on the Slater LP written as a bound problem
  (:func:`~robrel_torch.solvers.slater.slater_solve`, PDSM by default: 0.8 s at (50, 4, 10) and 2.9 s
  at (100, 5, 20) for 98% and 93% of the exact slack, where the exact LP takes minutes).

Whatever found it, the point's ``slack`` is verified exactly (backward induction for demonstrations,
the linear rows as they are: :func:`~robrel_torch.solvers.slack_problem.exact_slack`).  One point
serves a whole batch: identical elements (the same feedback audited for several applications) are
solved once, and :func:`slater_point` with ``previous=`` re-verifies an earlier point on the current
set and keeps it where it is still strictly feasible with at least :data:`REUSE_FRACTION` of its
former slack (``RobustAuditor`` does this at every refresh: as feedback grows the set shrinks, and a
point stays feasible only while it satisfies the new rows), computing a new one elsewhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet, require_feasible_set
from ..model.tensor_input import is_real
from ..solvers.lp import lp_size
from ..solvers.table import slack_of
from ..solvers.slack_problem import exact_slack
from ..solvers.slater import SLATER_METHODS, slater_solve

__all__ = ["SlaterPoint", "slater_point", "verify_slater_point", "exact_point", "SLATER_LP_VARIABLES",
           "REUSE_FRACTION", "SLATER_POINT_METHODS"]

#: ``method="auto"`` uses the exact LP up to this many LP variables, a first-order solve above.
SLATER_LP_VARIABLES = 500
#: A re-verified point is kept while its slack is at least this fraction of the slack it had.
REUSE_FRACTION = 0.5
#: ``slater_point(method=...)`` values.
SLATER_POINT_METHODS = ("auto", "lp") + SLATER_METHODS


@dataclass(frozen=True, eq=False)
class SlaterPoint:
    """A reward of the box and what is known of the feasible set's Slater slack ``xi*``, per element.

    Attributes:
        theta: ``(*batch, k)`` the point.
        slack: ``(*batch,)`` float64, its exact slack ``-max_i g_i(theta)`` on the set it was last verified
            on (``> 0``: strictly feasible, ``>= 0``: feasible).
        upper: ``(*batch,)`` float64, an upper bound on ``xi*`` of the set it was computed for (the exact
            LP's optimum where ``exact``); it stays one for every smaller set (more feedback).
        exact: ``(*batch,)`` bool, the point is the exact LP's (``upper`` is then ``xi*`` itself).
        method: how it was found: ``"lp"``, ``"pdsm"``, ``"pdhg"``, ``"mixed"`` (elements differ) or
            ``"reused"`` (every element re-verified from an earlier point).
    """

    theta: Tensor
    slack: Tensor
    upper: Tensor
    exact: Tensor
    method: str

    @property
    def xi(self) -> Tensor:
        """``(*batch,)`` the Slater slack as reported: the exact LP's optimum where it ran, else the verified slack
        (a certified lower bound on ``xi*``)."""
        return torch.where(self.exact, self.upper, self.slack)

    def select(self, keep: Tensor, other: "SlaterPoint") -> "SlaterPoint":
        """This point where ``keep (*batch,)``, ``other``'s elsewhere."""
        def pick(a: Tensor, b: Tensor) -> Tensor:
            k = keep.reshape(keep.shape + (1,) * (a.dim() - keep.dim()))
            return torch.where(k, a, b)
        method = self.method if bool(keep.all()) else other.method if not bool(keep.any()) else "mixed"
        return SlaterPoint(**{f.name: pick(getattr(self, f.name), getattr(other, f.name))
                              for f in fields(self) if f.name != "method"}, method=method)


def verify_slater_point(fs: FeasibleSet, point: SlaterPoint) -> SlaterPoint:
    """``point`` re-verified on ``fs``: its exact slack there (``upper`` kept: still a bound when ``fs`` has more
    feedback than the set it was computed for); ``method="reused"``.

    Raises:
        InputDataError: the point does not fit ``fs`` (shape ``(*batch, k)``).
    """
    want = tuple(fs.batch_shape) + (fs.space.dim,)
    if tuple(point.theta.shape) != want:
        raise InputDataError(f"slater point: expected theta of shape {want}, got {tuple(point.theta.shape)}")
    theta = fs.space.project(point.theta.to(fs.space.device, fs.space.dtype))
    slack = exact_slack(fs, theta)
    return SlaterPoint(theta=theta, slack=slack, upper=point.upper.to(slack.device), exact=torch.zeros_like(slack,
                       dtype=torch.bool), method="reused")


def slater_point(fs: FeasibleSet, method: str = "auto", *, previous: SlaterPoint | None = None,
                 floor: float = 0.0) -> SlaterPoint:
    """The Slater point of ``fs`` (single or a batch ``(B,)``).

    Args:
        fs: the feasible set.
        method: ``"auto"`` (the exact LP up to :data:`SLATER_LP_VARIABLES` LP variables, else PDSM on the
            slack problem), ``"lp"``, ``"pdsm"`` or ``"pdhg"``.
        previous: an earlier point (of this set, or of a set with less feedback): re-verified and kept where
            still strictly feasible with at least :data:`REUSE_FRACTION` of its slack; the other elements
            are computed.
        floor: a first-order solve stops an element whose upper bound falls below this.
    """
    require_feasible_set(fs, "slater point")
    if not isinstance(method, str) or method not in SLATER_POINT_METHODS:
        raise InputDataError(f"slater point: method must be one of {SLATER_POINT_METHODS}, got {method!r}")
    if previous is not None and not isinstance(previous, SlaterPoint):
        raise InputDataError(f"slater point: previous must be a SlaterPoint, got {type(previous).__name__}")
    if not (is_real(floor) and math.isfinite(floor)):
        raise InputDataError(f"slater point: floor must be a finite number, got {floor!r}")
    if previous is not None:
        reused = verify_slater_point(fs, previous)
        keep = (reused.slack > 0) & (reused.slack >= REUSE_FRACTION * previous.slack.to(reused.slack.device))
        if bool(keep.all()):
            return reused
        return reused.select(keep, _solve_elements(fs, ~keep, method, floor))
    return _solve_elements(fs, torch.ones(fs.batch_shape, dtype=torch.bool, device=fs.space.device), method, floor)


def _solve_elements(fs: FeasibleSet, todo: Tensor, method: str, floor: float) -> SlaterPoint:
    """A point for the elements ``todo (*batch,)`` (identical elements solved once); the others are placeholders."""
    if fs.batch_shape == ():
        return _solve(fs, method, floor)
    todo_list = [b for b, t in enumerate(todo.tolist()) if t]
    reps = _representatives(fs)
    unique = sorted({reps[b] for b in todo_list})
    sub = fs if len(unique) == fs.batch_shape[0] else FeasibleSet.stack([fs[b] for b in unique])
    solved = _solve(sub, method, floor)
    where = {b: i for i, b in enumerate(unique)}
    index = torch.tensor([where.get(reps[b], 0) for b in range(fs.batch_shape[0])], device=fs.space.device)
    return SlaterPoint(theta=solved.theta[index], slack=solved.slack[index], upper=solved.upper[index],
                       exact=solved.exact[index], method=solved.method)


def _solve(fs: FeasibleSet, method: str, floor: float) -> SlaterPoint:
    """One point per element of ``fs``, by the exact LP or a first-order solve."""
    if method == "lp" or (method == "auto" and (lp_size(fs) <= SLATER_LP_VARIABLES or fs.n_demonstrations == 0)):
        return exact_point(fs)  # (without demonstrations: the LP, or constraint generation for many rows / a ball)
    res = slater_solve(fs, "pdsm" if method == "auto" else method, floor=floor)
    return SlaterPoint(theta=res.theta, slack=res.slack, upper=res.upper,
                       exact=torch.zeros_like(res.slack, dtype=torch.bool), method=res.method)


def exact_point(fs: FeasibleSet) -> SlaterPoint:
    """The exact LP's Slater point of every element of ``fs`` (one LP each), verified."""
    singles = [fs] if fs.batch_shape == () else [fs[b] for b in range(fs.batch_shape[0])]
    res = [slack_of(one) for one in singles]
    dev = fs.space.device
    theta = torch.stack([r.theta.to(dev) for r in res]).reshape(*fs.batch_shape, fs.space.dim)
    theta = fs.space.project(theta)
    upper = torch.tensor([r.xi for r in res], dtype=torch.float64, device=dev).reshape(fs.batch_shape)
    return SlaterPoint(theta=theta, slack=exact_slack(fs, theta), upper=upper,
                       exact=torch.ones_like(upper, dtype=torch.bool), method="lp")


def _representatives(fs: FeasibleSet) -> list[int]:
    """For each element of a batch, the first element with the same constraints (same counts and tensors)."""
    t = fs.tensors
    B = fs.batch_shape[0]
    batched = [f.name for f in fields(t) if getattr(t, f.name).dim() and getattr(t, f.name).shape[0] == B
               and not f.name.startswith("demo_")]
    g = torch.Generator().manual_seed(0)
    prints = []
    for name in batched:
        x = getattr(t, name).reshape(B, -1)
        w = torch.rand(x.shape[1], generator=g, dtype=torch.float64).to(x.device)
        prints.append((x.to(torch.float64) @ w).tolist() if x.shape[1] else [0.0] * B)
    groups: dict[tuple, list[int]] = {}
    out = []
    for b in range(B):
        key = (fs.block_sizes[b], tuple(p[b] for p in prints))
        match = next((r for r in groups.get(key, []) if all(torch.equal(getattr(t, n)[b], getattr(t, n)[r])
                                                          for n in batched)), None)
        if match is None:
            groups.setdefault(key, []).append(b)
            match = b
        out.append(match)
    return out
