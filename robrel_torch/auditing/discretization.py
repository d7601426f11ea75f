"""Validation through discretization (appendix G.4 of the paper): a grid over a small theta box.

Every grid point is tested against every constraint; the feasible ones give

- ``m_grid = min <c_theta, theta>`` and ``M_grid = max <c_theta, theta>`` over feasible points,
- ``theta_min``, ``theta_max`` (the grid rewards attaining them) and their average, the
  grid's robust reward.

Since grid points are feasible, ``m <= m_grid`` and ``M_grid <= M`` exactly.  When the
feasible set contains a grid point within one cell of each optimiser, the gaps are at most
``||c_theta||_1 * step`` (:attr:`GridBounds.resolution`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet, require_feasible_set
from ..model.scalar_input import check_flag, check_int, check_real
from ..solvers.shared import check_objective

__all__ = ["GridBounds", "grid_bounds", "grid_points"]

#: Largest number of grid points :func:`grid_bounds` accepts.
MAX_POINTS = 50_000_000


@dataclass(frozen=True, eq=False)
class GridBounds:
    """Bounds found on a grid.

    Attributes:
        m, M: min and max of ``<c, r>`` over feasible grid points.
        theta_min, theta_max: ``(k,)`` the grid points attaining them; ``theta_robust`` their average.
        feasible: ``(F, k)`` the feasible grid points (for plots), or an empty tensor when not kept.
        n_points, n_feasible: grid size and how many points are feasible.
        step: the grid step; resolution: ``||c_theta||_1 * step``.
    """

    m: float
    M: float
    theta_min: Tensor
    theta_max: Tensor
    theta_robust: Tensor
    feasible: Tensor
    n_points: int
    n_feasible: int
    step: float
    resolution: float


def _axis_size(lo: float, hi: float, step: float, dtype: torch.dtype) -> tuple[int, bool]:
    """``(n, tail)``: the points ``lo + step * i`` of one axis up to ``hi`` (``n`` of them, the last one computed
    in ``dtype`` as :func:`_axis` computes it), and whether ``hi`` itself follows because the steps miss it."""
    n = int(math.floor((hi - lo) / step + 1e-9)) + 1
    last = lo + step * torch.tensor(float(n - 1), dtype=dtype)
    return n, hi - float(last) > 1e-12


def _axis(lo: float, hi: float, step: float, dtype: torch.dtype) -> Tensor:
    """The grid's points on one axis (:func:`_axis_size`)."""
    n, tail = _axis_size(lo, hi, step, dtype)
    ax = lo + step * torch.arange(n, dtype=dtype)
    return torch.cat([ax, torch.tensor([hi], dtype=dtype)]) if tail else ax


def _grid_size(lower: Tensor, upper: Tensor, step: float) -> int:
    """The number of points of :func:`grid_points`, exactly, without building them."""
    return math.prod(n + tail for n, tail in (_axis_size(lo, hi, step, lower.dtype)
                                              for lo, hi in zip(lower.tolist(), upper.tolist())))


def grid_points(lower: Tensor, upper: Tensor, step: float) -> Tensor:
    """All points ``(n, k)`` of the grid ``lower + step * i`` inside the box (the upper corner included)."""
    axes = [_axis(lo, hi, step, lower.dtype) for lo, hi in zip(lower.tolist(), upper.tolist())]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(axes)).to(lower.device)


def grid_bounds(fs: FeasibleSet, c: Tensor, *, step: float = 0.01, tol: float = 1e-12, chunk: int = 65536,
                keep_points: bool = False) -> GridBounds:
    """Min and max of ``<c, r>`` over the feasible points of a grid over the theta box.

    Args:
        fs: a single feasible set whose reward space has few parameters (``k <= 4``).
        c: ``(H, S, A)`` objective (``d^pi1 - d^pi2``).
        step: grid step in theta units.
        tol: a point is feasible when every constraint value is ``<= tol``.
        keep_points: also return the feasible points (for the feasible-set figure).

    Raises:
        InputDataError: the space is too large for a grid, or no grid point is feasible.
    """
    space = require_feasible_set(fs, "grid_bounds").space
    k = space.dim
    if fs.batch_shape != ():
        raise InputDataError("grid_bounds: takes a single feasible set")
    step = check_real(step, "grid_bounds: step")
    tol = check_real(tol, "grid_bounds: tol", low_open=False)
    chunk = check_int(chunk, "grid_bounds: chunk")
    check_flag(keep_points, "grid_bounds: keep_points")
    c = check_objective(fs, c)
    if k > 4:
        raise InputDataError(f"grid_bounds: a grid over k={k} parameters is too large (at most 4)")
    n_points = _grid_size(space.lower, space.upper, step)
    if n_points > MAX_POINTS:
        raise InputDataError(f"grid_bounds: {n_points} points exceed {MAX_POINTS}; use a larger step")
    pts = grid_points(space.lower, space.upper, step)
    ctheta = space.pullback(c)
    best_lo, best_hi = math.inf, -math.inf
    th_lo = th_hi = None
    kept = []
    n_feas = 0
    with torch.no_grad():
        for start in range(0, pts.shape[0], chunk):
            p = pts[start:start + chunk]
            ok = fs.values(p).max(-1).values <= tol if fs.n_constraints else torch.ones(p.shape[0], dtype=torch.bool)
            ok = ok & space.contains(p, 0.0)  # a ball: the grid covers its bounding box
            if not bool(ok.any()):
                continue
            q = p[ok]
            n_feas += int(q.shape[0])
            val = q @ ctheta
            i, j = int(val.argmin()), int(val.argmax())
            if float(val[i]) < best_lo:
                best_lo, th_lo = float(val[i]), q[i].clone()
            if float(val[j]) > best_hi:
                best_hi, th_hi = float(val[j]), q[j].clone()
            if keep_points:
                kept.append(q)
    if th_lo is None or th_hi is None:
        raise InputDataError(f"grid_bounds: no grid point with step {step} is feasible (the set may be empty or thin)")
    feasible = torch.cat(kept) if kept else torch.zeros(0, k, dtype=space.dtype)
    return GridBounds(m=best_lo, M=best_hi, theta_min=th_lo, theta_max=th_hi, theta_robust=(th_lo + th_hi) / 2,
                      feasible=feasible, n_points=int(pts.shape[0]), n_feasible=n_feas, step=float(step),
                      resolution=float(ctheta.abs().sum()) * step)
