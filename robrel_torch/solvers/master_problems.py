"""The master problems of :mod:`~robrel_torch.solvers.cutting_plane`: a linear objective over a few rows.

``min <q, x>`` subject to ``A x <= b`` over ``x = theta`` (``k``) or ``x = (theta, xi)`` (``k + 1``, the
Slater problem, with ``xi <= cap``), ``theta`` in the reward set:

- a box: an LP, :func:`~robrel_torch.solvers.dense_lp.dense_lp` (dense interior point in torch);
- an L2 ball: a second-order cone program, solved by Clarabel (an interior-point conic solver;
  the optional dependency ``clarabel``, imported when a ball is solved).

Both return a :class:`MasterSolution` with the multipliers of the rows, from which the caller
builds a weak-duality bound valid for the whole feasible set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..errors import InputDataError, RobrelError
from ..model.rewards import RewardSpace
from .dense_lp import dense_lp

__all__ = ["MasterSolution", "solve_master"]


@dataclass(frozen=True, eq=False)
class MasterSolution:
    """``x (k or k+1,)``, the rows' multipliers ``z (m,) >= 0``, the status (``"optimal"``, ``"infeasible"``,
    ``"max_iterations"``) and the solver's iterations."""

    x: Tensor
    z: Tensor
    status: str
    iterations: int


def solve_master(space: RewardSpace, q: Tensor, A: Tensor, b: Tensor, cap: float | None, tol: float) -> MasterSolution:
    """``min <q, x>`` s.t. ``A x <= b``, ``theta`` in ``space``'s set and, when ``cap`` is given, ``x = (theta, xi)``
    with ``xi <= cap`` (``A`` then has ``k + 1`` columns)."""
    if space.radius is None:
        lower, upper = space.lower, space.upper
        if cap is not None:
            inf = torch.tensor([float("inf")], dtype=lower.dtype, device=lower.device)
            lower = torch.cat([lower, -inf])
            upper = torch.cat([upper, torch.tensor([float(cap)], dtype=upper.dtype, device=upper.device)])
        out = dense_lp(q, A, b, lower, upper, tol=tol)
        return MasterSolution(out.x, out.z.clamp_min(0), out.status, out.iterations)
    return _ball_master(space, q, A, b, cap, tol)


def _ball_master(space: RewardSpace, q: Tensor, A: Tensor, b: Tensor, cap: float | None, tol: float) -> MasterSolution:
    """The second-order cone program of a ball: rows in the non-negative cone, ``(radius, theta)`` in the
    second-order cone (and ``cap - xi >= 0``), in Clarabel's form ``s = b - A x`` in the cones."""
    try:
        import clarabel
    except ImportError:  # pragma: no cover - the extra is installed in CI
        raise InputDataError("the L2-ball reward class needs the conic solver Clarabel: pip install clarabel "
                             "(robrel_torch[text] installs it)") from None
    import scipy.sparse as sp

    k = space.dim
    m, n = A.shape
    rows = [sp.csc_matrix(A.detach().cpu().numpy())]
    rhs = [b.detach().cpu().numpy()]
    cones = []
    n_lin = m
    if cap is not None:
        e = np.zeros((1, n))
        e[0, k] = 1.0
        rows.append(sp.csc_matrix(e))
        rhs.append(np.array([float(cap)]))
        n_lin += 1
    cones.append(clarabel.NonnegativeConeT(n_lin))
    soc = sp.hstack([sp.vstack([sp.csc_matrix((1, k)), -sp.identity(k, format="csc")]),
                     sp.csc_matrix((k + 1, n - k))]).tocsc()
    rows.append(soc)
    rhs.append(np.concatenate([[space.radius], np.zeros(k)]))
    cones.append(clarabel.SecondOrderConeT(k + 1))
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = max(tol, 1e-12)
    solver = clarabel.DefaultSolver(sp.csc_matrix((n, n)), q.detach().cpu().numpy().astype(np.float64),
                                    sp.vstack(rows).tocsc(), np.concatenate(rhs), cones, settings)
    sol = solver.solve()
    name = str(sol.status)
    if "Infeasible" in name and "Dual" not in name:
        status = "infeasible"
    elif "Solved" in name:
        status = "optimal"
    elif "MaxIterations" in name or "MaxTime" in name:
        status = "max_iterations"
    else:
        raise RobrelError(f"the conic master problem failed (Clarabel status {name})")
    x = torch.as_tensor(np.array(sol.x), dtype=space.dtype, device=space.device)
    z = torch.as_tensor(np.array(sol.z)[:m], dtype=space.dtype, device=space.device).clamp_min(0)
    return MasterSolution(x, z, status, int(sol.iterations))
