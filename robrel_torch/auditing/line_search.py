"""Feasible rewards from the solver's: move towards the Slater point only as far as the exact constraints require.

For a reward ``theta`` (projected onto the box) and a feasible Slater point ``theta_s`` (constraint
values ``g_s <= 0``), the segment ``theta(beta) = (1 - beta) theta + beta theta_s`` is feasible exactly
for ``beta`` in an interval ``[beta*, 1]`` (the feasible set is convex).  :func:`feasible_mix` finds
``beta*`` on the exact constraint values:

- a linear row (comparisons, linear feedback) is affine along the segment: it holds from
  ``beta_i = g_i / (g_i - g_s,i)`` on, in closed form; ``beta_lin`` is the largest over the violated rows;
- a demonstration row is convex along the segment, so its chord gives a ``beta`` where it holds for
  sure; between ``beta_lin`` and the chords' largest, ``rounds`` rounds of a grid search on the exact
  values (backward induction at :data:`GRID` points at once, a bisection with ``GRID`` branches: the
  first feasible point and the one before bracket ``beta*``) bring ``beta`` to within ``GRID^-rounds``
  of that interval of the smallest one;
- the result is verified exactly (every constraint ``<= 0`` in float64, and the box); a ``beta`` that
  rounding defeats is moved up (to ``1``, the Slater point itself, at worst).

Every tensor is batched along a leading ``(*E, *batch)``; one evaluation of the constraints serves
every reward of a step.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..model.feasible_set import FeasibleSet
from ..solvers.slack_problem import demo_values, exact_values

__all__ = ["feasible_mix", "bracket", "settle", "holds", "MARGIN", "GRID", "GRID_ENTRIES"]

#: ``beta`` is raised by this relative margin (and as much absolutely) above the computed ``beta*`` so that the
#: rows it makes tight hold despite rounding.
MARGIN = 1e-10
#: Points of each round of the grid search ...
GRID = 16
#: ... fewer when the rewards of one round would exceed this many entries (memory).
GRID_ENTRIES = 1 << 23


def _mix(fs: FeasibleSet, theta: Tensor, theta_s: Tensor, beta: Tensor) -> Tensor:
    return fs.space.project(theta + beta.unsqueeze(-1) * (theta_s - theta))


def _values(fs: FeasibleSet, theta: Tensor) -> Tensor:
    return exact_values(fs, theta)


def _crossings(g: Tensor, g_s: Tensor) -> Tensor:
    """``(*E, *batch, n)``: the ``beta`` from which each row holds along the segment (0 where it holds already)."""
    drop = g - g_s
    beta = torch.where(drop > 0, g / drop.clamp_min(1e-300), torch.ones_like(g))
    return torch.where(g > 0, beta.clamp(0, 1), torch.zeros_like(g))


def _demo_ok(fs: FeasibleSet, theta: Tensor) -> Tensor:
    return demo_values(fs, theta).amax(-1) <= 0


def bracket(fs: FeasibleSet, theta: Tensor, g_s: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(theta (*E, *batch, k) projected onto the box, lo, hi (*E, *batch))``: ``beta* >= lo`` (the linear rows'
    ``beta``, exact) and ``beta = hi`` is feasible (the demonstrations' chords; ``hi = lo`` without them)."""
    theta = fs.space.project(theta)
    g = _values(fs, theta)
    beta_row = _crossings(g, g_s.to(torch.float64))
    mD = fs.n_demonstrations
    lo = beta_row[..., mD:].amax(-1) if beta_row.shape[-1] > mD else g.new_zeros(g.shape[:-1])
    hi = torch.maximum(lo, beta_row[..., :mD].amax(-1)) if mD else lo
    return theta, lo, hi


def settle(fs: FeasibleSet, theta: Tensor, theta_s: Tensor, lo: Tensor, hi: Tensor, *,
           rounds: int = 6) -> tuple[Tensor, Tensor, Tensor]:
    """The smallest feasible ``beta`` of a :func:`bracket` (grid search on the demonstrations), verified: see
    :func:`feasible_mix`."""
    if fs.n_demonstrations:
        hi = _grid_search(fs, theta, theta_s, lo, hi, rounds)
    return _verified(fs, theta, theta_s, hi.to(theta.dtype))


def feasible_mix(fs: FeasibleSet, theta: Tensor, theta_s: Tensor, g_s: Tensor, *,
                 rounds: int = 6) -> tuple[Tensor, Tensor, Tensor]:
    """The rewards ``theta (*E, *batch, k)`` moved towards the Slater point ``theta_s (*batch, k)`` (constraint
    values ``g_s (*batch, n)``, all ``<= 0``) just far enough to be feasible.

    Returns ``(mixed (*E, *batch, k), beta (*E, *batch), ok (*E, *batch) bool)``: ``ok`` where every
    constraint holds exactly at ``mixed`` and it lies in the box (``False`` only when even the Slater
    point fails, e.g. it is not feasible).
    """
    theta, lo, hi = bracket(fs, theta, g_s)
    return settle(fs, theta, theta_s, lo, hi, rounds=rounds)


def _grid_search(fs: FeasibleSet, theta: Tensor, theta_s: Tensor, lo: Tensor, hi: Tensor, rounds: int) -> Tensor:
    """The smallest ``beta`` found where every demonstration row holds, between ``lo`` (the linear rows')
    and ``hi`` (a chord's: feasible), by ``rounds`` rounds of :data:`GRID` points evaluated at once."""
    H, S, A = fs.space.shape
    per_point = max(1, theta[..., 0].numel() * H * S * A * max(1, fs.n_demonstrations))
    G = int(max(2, min(GRID, GRID_ENTRIES // per_point)))
    steps = torch.arange(G, dtype=torch.float64, device=lo.device).view(G, *([1] * lo.dim())) / G
    for _ in range(rounds):
        if not bool((hi - lo > 1e-15).any()):
            break
        points = lo + steps * (hi - lo)  # (G, *E, *batch): lo, ..., hi - (hi - lo) / G
        mixed = _mix(fs, theta.unsqueeze(0).expand(G, *theta.shape), theta_s, points.to(theta.dtype))
        ok = _demo_ok(fs, mixed)  # (G, *E, *batch), feasible from some index on (convexity)
        first = torch.where(ok.any(0), ok.to(torch.int64).argmax(0), torch.full_like(lo, G, dtype=torch.int64))
        new_hi = torch.where(first < G, points.gather(0, first.clamp(max=G - 1).unsqueeze(0)).squeeze(0), hi)
        new_lo = torch.where(first > 0, points.gather(0, (first - 1).clamp(min=0).unsqueeze(0)).squeeze(0), lo)
        hi, lo = new_hi, torch.where(first > 0, new_lo, new_hi)
    return hi


def _verified(fs: FeasibleSet, theta: Tensor, theta_s: Tensor, beta: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``beta`` raised by :data:`MARGIN`, checked on every constraint exactly; raised further where rounding
    defeats it (``1 - beta`` shrunk by ``10^-6``, then ``beta = 1``: the Slater point)."""
    beta = torch.where(beta > 0, (beta * (1 + MARGIN) + MARGIN).clamp(max=1), beta)
    out = _mix(fs, theta, theta_s, beta)
    ok = holds(fs, out)
    for retry in (lambda b: 1 - (1 - b) * 1e-6, torch.ones_like):
        if bool(ok.all()):
            break
        again = torch.where(ok, beta, retry(beta))
        cand = _mix(fs, theta, theta_s, again)
        out = torch.where(ok.unsqueeze(-1), out, cand)
        beta = again
        ok = ok | holds(fs, cand)
    return out, beta, ok


def holds(fs: FeasibleSet, theta: Tensor) -> Tensor:
    """Every constraint ``<= 0`` (computed exactly, float64) and the box, ``(*E, *batch)``."""
    values = exact_values(fs, theta)
    worst = values.amax(-1) if values.shape[-1] else values.new_zeros(values.shape[:-1])
    return (worst <= 0) & fs.space.contains(theta, 0.0)
