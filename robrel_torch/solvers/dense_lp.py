"""A dense primal-dual interior-point LP solver (Mehrotra predictor-corrector) in torch.

Solves ``min <c, x>`` subject to ``A x <= b`` and ``lower <= x <= upper`` (entries of the bounds may
be infinite) for a few thousand dense rows over a few hundred variables: the master problems of
:mod:`~robrel_torch.solvers.cutting_plane`.  Each iteration forms the normal matrix
``A^T W A + D`` (``k x k``, one matrix product of cost ``m k^2``) and solves it by Cholesky, so the
cost does not depend on how many rows are dense (HiGHS' simplex pays ``O(m k)`` per pivot on dense
rows, and takes thousands of pivots).  Same code on CPU and CUDA; float64 throughout, whatever the inputs'
dtype (a float32 master problem cannot reach the default ``tol = 1e-10``: its normal matrix turned non-finite on
the way and ``torch.linalg.lstsq`` failed with an internal assertion); ``x`` and ``z`` are returned in the dtype of
``c``.

Infeasible start: ``x`` at the middle of its bounds, every slack at least 1, every multiplier 1;
separate primal and dual step lengths (0.99 of the way to the boundary).  Stops when the relative
primal and dual residuals and the relative duality gap are all below ``tol``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputDataError

__all__ = ["DenseLPResult", "dense_lp"]

#: A run of this many iterations without meeting the tolerances ends with ``status="max_iterations"``.
MAX_ITERATIONS = 200
#: Multipliers above this (relative to ``1 + ||c||``) mean the rows admit no point: ``status="infeasible"``.
DIVERGED = 1e13
#: A run whose best residual (the largest of the relative primal and dual residuals and gap, over ``tol``) has not
#: improved for this many iterations stops with ``status="max_iterations"`` and returns its best iterate.  A
#: tolerance near float64's reach (``1e-10`` on a master problem with zero-cost columns no row touches) was met
#: within a factor of 2.2 by the 14th iteration; the iterates then wandered as ``mu`` fell 100x an iteration, the
#: normal matrix overflowed at the 160th, and ``torch.linalg.lstsq`` failed with an internal assertion.
STALL_ITERATIONS = 10


@dataclass(frozen=True, eq=False)
class DenseLPResult:
    """Solution of :func:`dense_lp`.

    Attributes:
        x: ``(k,)`` the primal solution.
        z: ``(m,)`` multipliers of the rows ``A x <= b`` (``>= 0``).
        value: ``<c, x>``.
        dual_value: the dual objective at the final multipliers.
        iterations: interior-point iterations.
        status: ``"optimal"``, ``"infeasible"`` (the multipliers diverged: no ``x`` satisfies every
            row within the bounds) or ``"max_iterations"``.
    """

    x: Tensor
    z: Tensor
    value: float
    dual_value: float
    iterations: int
    status: str


@dataclass(eq=False)
class _Blocks:
    """The inequalities ``G x <= h`` of the LP: the rows, then the finite lower and upper bounds."""

    A: Tensor
    b: Tensor
    lo_idx: Tensor
    lo: Tensor
    hi_idx: Tensor
    hi: Tensor

    def apply(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``G x`` per block: rows ``A x``, ``-x`` on lower-bounded and ``x`` on upper-bounded coordinates."""
        return self.A @ x, -x[self.lo_idx], x[self.hi_idx]

    def adjoint(self, za: Tensor, zl: Tensor, zu: Tensor, k: int) -> Tensor:
        """``G^T z``, ``(k,)``."""
        out = self.A.T @ za
        out = out.index_add(0, self.lo_idx, -zl)
        return out.index_add(0, self.hi_idx, zu)

    def rhs(self) -> tuple[Tensor, Tensor, Tensor]:
        return self.b, -self.lo, self.hi


def _start(lower: Tensor, upper: Tensor) -> Tensor:
    """The middle of finite bounds, one inside a one-sided bound, 0 when free."""
    lo_f, hi_f = torch.isfinite(lower), torch.isfinite(upper)
    zero = torch.zeros_like(lower)
    mid = torch.where(lo_f & hi_f, (torch.where(lo_f, lower, zero) + torch.where(hi_f, upper, zero)) / 2, zero)
    mid = torch.where(lo_f & ~hi_f, torch.where(lo_f, lower, zero) + 1, mid)
    return torch.where(~lo_f & hi_f, torch.where(hi_f, upper, zero) - 1, mid)


def _max_step(v: Tensor, dv: Tensor) -> float:
    """Largest ``a <= 1`` with ``v + a dv >= 0`` (``v > 0``)."""
    neg = dv < 0
    if not bool(neg.any()):
        return 1.0
    return min(1.0, float((-v[neg] / dv[neg]).min()))


def _solve_normal(M: Tensor, r: Tensor) -> Tensor:
    """``M^{-1} r`` for the symmetric positive (semi)definite normal matrix, regularised when singular."""
    reg = 0.0
    scale = float(M.diagonal().abs().max().clamp_min(1e-300))
    eye = torch.eye(M.shape[0], dtype=M.dtype, device=M.device)
    for _ in range(8):
        L, info = torch.linalg.cholesky_ex(M + reg * eye)
        if int(info) == 0:
            return torch.cholesky_solve(r.unsqueeze(-1), L).squeeze(-1)
        reg = scale * 1e-14 if reg == 0.0 else reg * 100
    return torch.linalg.lstsq(M, r.unsqueeze(-1)).solution.squeeze(-1)


def _values(c: Tensor, x: Tensor, h: tuple[Tensor, ...], z: list[Tensor]) -> tuple[float, float]:
    """The primal value ``<c, x>`` and the dual objective ``-<h, z>`` over every block."""
    return float(c @ x), -sum(float((hb * zv).sum()) for hb, zv in zip(h, z))


def _normal_matrix(G: _Blocks, w: list[Tensor], k: int) -> Tensor:
    """``G^T W G`` ``(k, k)``: ``A^T W_A A`` plus the bound blocks' weights on the diagonal."""
    M = (G.A.T * w[0]) @ G.A
    diag = torch.zeros(k, dtype=G.A.dtype, device=G.A.device)
    diag = diag.index_add(0, G.lo_idx, w[1]).index_add(0, G.hi_idx, w[2])
    return M + torch.diag(diag)


def dense_lp(c: Tensor, A: Tensor, b: Tensor, lower: Tensor, upper: Tensor, *, tol: float = 1e-10,
             max_iterations: int = MAX_ITERATIONS) -> DenseLPResult:
    """``min <c (k,), x>`` s.t. ``A (m, k) x <= b (m,)``, ``lower <= x <= upper`` (``(k,)``, may be infinite).

    Raises:
        InputDataError: shapes do not match, or a lower bound exceeds its upper bound.
    """
    k = c.shape[0]
    if A.shape != (b.shape[0], k) or lower.shape != (k,) or upper.shape != (k,):
        raise InputDataError(f"dense_lp: shapes c {tuple(c.shape)}, A {tuple(A.shape)}, b {tuple(b.shape)}, "
                             f"bounds {tuple(lower.shape)} / {tuple(upper.shape)} do not match")
    if bool((lower > upper).any()):
        raise InputDataError("dense_lp: a lower bound exceeds its upper bound")
    out_dtype = c.dtype
    c, A, b, lower, upper = (v.to(torch.float64) for v in (c, A, b, lower, upper))
    lo_idx = torch.isfinite(lower).nonzero().reshape(-1)
    hi_idx = torch.isfinite(upper).nonzero().reshape(-1)
    G = _Blocks(A, b, lo_idx, lower[lo_idx], hi_idx, upper[hi_idx])
    x = _start(lower, upper)
    h = G.rhs()
    s = [torch.clamp(hb - gx, min=1.0) for hb, gx in zip(h, G.apply(x))]
    z = [torch.ones_like(v) for v in s]
    n_ineq = sum(v.numel() for v in s)
    h_scale = 1.0 + max((float(v.abs().max()) for v in h if v.numel()), default=0.0)
    c_scale = 1.0 + float(c.abs().max())
    status, it = "max_iterations", 0
    best, best_score, since_best = (x, z), math.inf, 0
    for it in range(1, max_iterations + 1):
        r_d = c + G.adjoint(*z, k)
        r_p = [gx + sv - hb for gx, sv, hb in zip(G.apply(x), s, h)]
        gap = sum(float((sv * zv).sum()) for sv, zv in zip(s, z))
        mu = gap / max(n_ineq, 1)
        value, dual_value = _values(c, x, h, z)
        p_res = max((float(v.abs().max()) for v in r_p if v.numel()), default=0.0) / h_scale
        d_res = float(r_d.abs().max()) / c_scale
        score = max(p_res, d_res, abs(value - dual_value) / (1.0 + abs(value))) / tol
        if score <= 1.0:
            status = "optimal"
            break
        if max(float(zv.abs().max()) for zv in z if zv.numel()) > DIVERGED * c_scale:
            status = "infeasible"
            break
        if score < best_score:
            best, best_score, since_best = (x, z), score, 0
        else:
            since_best += 1
        w = [zv / sv for zv, sv in zip(z, s)]
        M = _normal_matrix(G, w, k)
        if since_best >= STALL_ITERATIONS or not bool(torch.isfinite(M).all()):
            break

        def direction(r_c: list[Tensor]) -> tuple[Tensor, list[Tensor], list[Tensor]]:
            # dz = (-r_c + z r_p) / s + w G dx;  G^T W G dx = -r_d - G^T ((-r_c + z r_p) / s)
            q = [(-rc + zv * rp) / sv for rc, zv, rp, sv in zip(r_c, z, r_p, s)]
            dx = _solve_normal(M, -r_d - G.adjoint(*q, k))
            gdx = G.apply(dx)
            ds = [-rp - g for rp, g in zip(r_p, gdx)]
            dz = [qv + wv * g for qv, wv, g in zip(q, w, gdx)]
            return dx, ds, dz

        dx, ds, dz = direction([sv * zv for sv, zv in zip(s, z)])
        a_p = min((_max_step(sv, d) for sv, d in zip(s, ds)), default=1.0)
        a_d = min((_max_step(zv, d) for zv, d in zip(z, dz)), default=1.0)
        mu_aff = sum(float(((sv + a_p * d1) * (zv + a_d * d2)).sum()) for sv, d1, zv, d2 in zip(s, ds, z, dz))
        sigma = (mu_aff / max(gap, 1e-300)) ** 3
        r_c = [sv * zv + d1 * d2 - sigma * mu for sv, zv, d1, d2 in zip(s, z, ds, dz)]
        dx, ds, dz = direction(r_c)
        a_p = 0.99 * min((_max_step(sv, d) for sv, d in zip(s, ds)), default=1.0 / 0.99)
        a_d = 0.99 * min((_max_step(zv, d) for zv, d in zip(z, dz)), default=1.0 / 0.99)
        a_p, a_d = min(a_p, 1.0), min(a_d, 1.0)
        x = x + a_p * dx
        s = [sv + a_p * d for sv, d in zip(s, ds)]
        z = [zv + a_d * d for zv, d in zip(z, dz)]
    if status == "max_iterations":  # the best iterate seen, not the last (the run may have wandered off)
        x, z = best
    value, dual_value = _values(c, x, h, z)
    return DenseLPResult(x=x.to(out_dtype), z=z[0].to(out_dtype), value=value, dual_value=dual_value, iterations=it,
                         status=status)
