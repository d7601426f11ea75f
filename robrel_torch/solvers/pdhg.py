"""Primal-dual hybrid gradient (PDLP-style) on the value-variable LP of the feasible set.

The LP is the one of :mod:`robrel_torch.solvers.lp`: variables ``theta`` (in its box) and, per
demonstration ``d``, values ``V^d_h(s)`` for ``h = 0..H-1`` (``V_H = 0``); constraints

    r_h(s,a) + sum_s' p^d_h(s'|s,a) V^d_{h+1}(s') - V^d_h(s) <= 0      (Bellman rows)
    <mu_d, V^d_0> - <d^E_d, r> <= t_d                                    (demonstrations)
    <row_i, r> <= t_i                                                    (comparisons)

with ``r = Phi theta``.  The values are boxed in ``[(H-h) r_lo, (H-h) r_hi]`` stage-wise (the
range of every optimal value function over the reward box), which changes no bound but makes
every variable bounded, so that each dual iterate gives a weak-duality bound in closed form.

The LP matrix is never built: ``K x`` is a backward-induction-like pass (continuations
``P V_{h+1}`` for all stages at once) and ``K^T y`` an occupancy-like pass (mass ``y P``
pushed to the next stage), on the dense ``(mD, H, S, A, S)`` transitions or on
:class:`~robrel_torch.model.sparse_dynamics.SparseTransitions` (gather / scatter_add, ``O(nnz)``).

Algorithm (Applegate et al. 2021, "PDLP"; Lu & Yang 2023, "cuPDLP"):

- diagonal preconditioning: ``ruiz_iterations`` of l2 Ruiz equilibration, then
  Pock-Chambolle (alpha = 1), both computed with matrix-free passes of ``|K|`` / ``K∘K``;
- steps ``tau = eta / omega``, ``sigma = eta * omega`` split by a primal weight ``omega``;
  ``eta`` adaptive (PDLP's rule: a step is accepted when ``eta <= ||dz||_omega^2 /
  (2 |dy^T K dx|)``, which the iteration computes from products it has anyway), started at
  ``0.95 / ||K~||_2`` (power iteration); or the constant ``0.95 / ||K~||_2`` (``step="constant"``);
- the primal weight started at ``||c~|| / ||u~ - l~||`` (objective over the extent of the
  scaled box: every variable of this LP is bounded, and ``omega`` estimates
  ``||y*|| / ||x*||``), or PDLP's ``||c~|| / ||q~||`` (``primal_weight="rhs"``); PDLP's rule
  is far too large here, where the right-hand side is mostly the zeros of the Bellman rows:
  the restarts then spend thousands of iterations walking ``omega`` down;
- adaptive restarts on the KKT error (to the better of the current and step-weighted averaged
  iterate, criteria beta = 0.2 / 0.8 / 0.36 of cuPDLP), primal-weight update at each restart;
- every ``check_every`` iterations: the exact constraint violation of the candidate reward
  (backward induction), its objective, and the dual bound of the dual candidate.

Everything is batched along a leading ``(n_senses, B)`` shape (both bounds of ``B`` audits),
device-agnostic, and synchronises with the host only at checks.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from ..errors import ConvergenceWarning, InputDataError
from ..model.feasible_set import FeasibleSet
from ..model.mdp import backward_induction
from .result import BoundResult, ProgressCallback, SolverProgress, Status
from .shared import check_objective, check_senses
from ..model.sparse_dynamics import SparseTransitions, block_csr

__all__ = ["PDHGConfig", "pdhg_bounds", "LPOperator"]


@dataclass(frozen=True)
class PDHGConfig:
    """Settings of :func:`pdhg_bounds`.

    Attributes:
        iterations: maximum number of iterations.
        tol: stop when, for every problem of the batch, the returned reward's weak-duality
            gap ``|value - dual_bound|`` is below ``tol * H`` ...
        feasibility_tol: ... and its exact maximum constraint violation below ``feasibility_tol * H``.
        check_every: iterations between two checks (stopping rule, restarts).
        ruiz_iterations: l2 Ruiz equilibration passes before Pock-Chambolle scaling.
        sparse: ``True`` / ``False`` force the transition storage; ``None`` chooses from the density.
        scheme: ``"halpern"`` (reflected restarted Halpern PDHG, r2HPDHG / cuPDLPx: anchors the
            iterates to the last restart point, restarts on the fixed-point residual) or
            ``"average"`` (restarted averaged PDHG, PDLP / cuPDLP: restarts to the better of
            the current and averaged iterate on the KKT error).
        reflection: the Halpern scheme's reflection ``rho`` in ``[0, 1]`` (``0``: plain Halpern).
        step: ``"adaptive"`` (PDLP's adaptive step size; ``"average"`` scheme only) or
            ``"constant"`` (``0.95 / ||K~||_2``; the Halpern scheme always uses it).
        primal_weight: initial primal weight: ``"box"`` (``||c~|| / ||u~ - l~||``), ``"rhs"``
            (PDLP's ``||c~|| / ||q~||``) or a positive number (in the preconditioned space).
        time_limit: stop at the first check after this many seconds (``status="time_limit"``); ``None``: no limit.
        dtype: computation dtype (default: the feasible set's, float64 by default).
        warn: emit :class:`ConvergenceWarning` when the tolerances are not met.
    """

    iterations: int = 100000
    tol: float = 5e-3
    feasibility_tol: float = 2e-3
    check_every: int = 64
    ruiz_iterations: int = 10
    sparse: bool | None = None
    scheme: str = "average"
    reflection: float = 1.0
    step: str = "adaptive"
    primal_weight: str | float = "box"
    time_limit: float | None = None
    dtype: torch.dtype | None = None
    warn: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise InputDataError(f"iterations must be a positive integer, got {self.iterations!r}")
        for name in ("tol", "feasibility_tol"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise InputDataError(f"{name} must be positive and finite, got {v!r}")
        if self.check_every < 1 or self.ruiz_iterations < 0:
            raise InputDataError("check_every must be >= 1 and ruiz_iterations >= 0")
        if self.scheme not in ("halpern", "average"):
            raise InputDataError(f"scheme must be 'halpern' or 'average', got {self.scheme!r}")
        if self.time_limit is not None and not self.time_limit > 0:
            raise InputDataError(f"time_limit must be positive, got {self.time_limit!r}")
        if self.step not in ("adaptive", "constant"):
            raise InputDataError(f"step must be 'adaptive' or 'constant', got {self.step!r}")
        pw = self.primal_weight
        if isinstance(pw, str):
            if pw not in ("box", "rhs"):
                raise InputDataError(f"primal_weight must be 'box', 'rhs' or a positive number, got {pw!r}")
        elif isinstance(pw, bool) or not (isinstance(pw, (int, float)) and math.isfinite(pw) and pw > 0):
            raise InputDataError(f"primal_weight must be 'box', 'rhs' or a positive number, got {pw!r}")
        if not 0.0 <= self.reflection <= 1.0:
            raise InputDataError(f"reflection must be in [0, 1], got {self.reflection!r}")


def _transform(mode: str):
    return {"signed": (lambda t: t), "abs": torch.abs, "sq": torch.square}[mode]


class LPOperator:
    """Matrix-free ``K`` of the value-variable LP, for a feasible set with batch ``B``.

    Primal vector ``x (*L, k + mD*H*S)`` = ``[theta, V]``; dual vector
    ``y (*L, mD*H*S*A + mD + mT + mP)`` = ``[Bellman, demonstrations, trajectory, policy]``,
    with ``L = (n, B)``.  ``mode`` ``"abs"`` / ``"sq"`` gives (upper bounds of) the entrywise
    absolute value / square of ``K``, used for the preconditioner.
    """

    #: Trajectory-comparison entries processed per chunk (bounds the temporaries).
    CHUNK = 1 << 16

    def __init__(self, fs: FeasibleSet, dynamics, mode: str = "signed", dtype: torch.dtype | None = None) -> None:
        f = _transform(mode)
        sp = fs.space
        dt = dtype or sp.dtype
        dev = sp.device
        H, S, A = sp.shape
        self.H, self.S, self.A = H, S, A
        self.X = H * S * A
        self.k = sp.dim
        self.B = fs.batch_shape[0] if fs.batch_shape else 1
        self.mode = mode
        self.signed = mode == "signed"
        self.phi = None if sp.features is None else f(sp.features.reshape(self.X, self.k).to(dt))
        self.mD = fs.n_demonstrations
        self.mT = fs.n_trajectory_comparisons
        self.mP = fs.n_policy_comparisons
        self.dtype, self.device = dt, dev
        self.csr = None
        if self.mD:
            if isinstance(dynamics, SparseTransitions):
                self.P = SparseTransitions(dynamics.index[:, : H - 1].contiguous(),
                                           f(dynamics.prob[:, : H - 1].to(dt)).contiguous(), S)
                if H > 1:
                    self.csr = block_csr(self.P.index, self.P.prob)  # over (demonstration, stage) blocks
            else:
                self.P = f(dynamics[:, : H - 1].to(dt)).contiguous()
            self.mu = f(fs.demo_initial.to(dt))
            self.expert = (-fs.demo_expert.to(dt) if self.signed else f(fs.demo_expert.to(dt))).reshape(self.mD, self.X)
            self.expert_t = self.expert.T.contiguous()
            self.ones_a = torch.ones(A, dtype=dt, device=dev)
            self.vcoef = -1.0 if self.signed else 1.0
        if self.mT:
            self.tc_pref = fs.tc_preferred.reshape(self.B, self.mT * H)
            self.tc_rej = fs.tc_rejected.reshape(self.B, self.mT * H)
            self.pref_sign = -1.0 if self.signed else 1.0
            # |K|, K∘K: an entry where the preferred and rejected pairs coincide is 0 (padding rows too)
            self.tc_w = None if self.signed else (self.tc_pref != self.tc_rej)  # bool: 1 byte an entry
        if self.mP:
            self.pc = f(fs.pc_coef.to(dt)).reshape(self.B, self.mP, self.X)
        self.nV = self.mD * H * S
        self.nB = self.mD * H * S * A
        self.nx = self.k + self.nV
        self.ny = self.nB + self.mD + self.mT + self.mP

    # ------------------------------------------------------------------ pieces
    def reward(self, theta: Tensor) -> Tensor:
        return theta if self.phi is None else theta @ self.phi.T

    def _cont(self, Vn: Tensor) -> Tensor:
        """``(*L, mD, H-1, S)`` next values -> ``(*L, mD, H-1, S, A)`` continuations."""
        L = Vn.shape[:-3]
        mD, Hm, S, A = self.mD, self.H - 1, self.S, self.A
        Lf = int(math.prod(L))
        if self.csr is not None:  # one block-diagonal CSR product over every demonstration and stage
            out = self.csr[0] @ Vn.reshape(Lf, mD * Hm * S).T  # (mD*Hm*S*A, Lf)
            return out.T.reshape(*L, mD, Hm, S, A)
        Vt = Vn.reshape(Lf, mD * Hm, S).permute(1, 2, 0)
        out = torch.bmm(self.P.reshape(mD * Hm, S * A, S), Vt)  # (mD*Hm, S*A, Lf)
        return out.permute(2, 0, 1).reshape(*L, mD, Hm, S, A)

    def _flow(self, yB: Tensor) -> Tensor:
        """``(*L, mD, H-1, S, A)`` multipliers -> ``(*L, mD, H-1, S)`` mass at the next stage."""
        L = yB.shape[:-4]
        mD, Hm, S, A = self.mD, self.H - 1, self.S, self.A
        Lf = int(math.prod(L))
        if self.csr is not None:
            out = self.csr[1] @ yB.reshape(Lf, mD * Hm * S * A).T  # (mD*Hm*S, Lf)
            return out.T.reshape(*L, mD, Hm, S)
        yt = yB.reshape(Lf, mD * Hm, S * A).permute(1, 0, 2)
        out = torch.bmm(yt, self.P.reshape(mD * Hm, S * A, S))  # (mD*Hm, Lf, S)
        return out.permute(1, 0, 2).reshape(*L, mD, Hm, S)

    def _tc_forward(self, r: Tensor) -> Tensor:
        n = r.shape[0]
        H, mT = self.H, self.mT
        step = max(1, self.CHUNK // max(1, n * self.B * H)) * H
        outs = []
        for lo in range(0, mT * H, step):
            hi = min(mT * H, lo + step)
            rej = torch.gather(r, -1, self.tc_rej[:, lo:hi].long().expand(n, self.B, hi - lo))
            pref = torch.gather(r, -1, self.tc_pref[:, lo:hi].long().expand(n, self.B, hi - lo))
            val = rej + self.pref_sign * pref
            if self.tc_w is not None:
                val = val * self.tc_w[:, lo:hi]
            outs.append(val.reshape(n, self.B, -1, H).sum(-1))
        return torch.cat(outs, -1)

    def _tc_transpose(self, g_r: Tensor, yT: Tensor) -> None:
        n = yT.shape[0]
        H, mT = self.H, self.mT
        step_c = max(1, self.CHUNK // max(1, n * self.B * H))
        for lo in range(0, mT, step_c):
            hi = min(mT, lo + step_c)
            src = yT[..., lo:hi].unsqueeze(-1).expand(n, self.B, hi - lo, H).reshape(n, self.B, (hi - lo) * H)
            if self.tc_w is not None:
                src = src * self.tc_w[:, lo * H:hi * H]
            g_r.scatter_add_(-1, self.tc_rej[:, lo * H:hi * H].long().expand(n, self.B, -1), src)
            g_r.scatter_add_(-1, self.tc_pref[:, lo * H:hi * H].long().expand(n, self.B, -1), self.pref_sign * src)

    def comparisons(self, r: Tensor) -> Tensor:
        """Linear comparison rows ``(n, B, mT + mP)`` at rewards ``r (n, B, X)``."""
        parts = []
        if self.mT:
            parts.append(self._tc_forward(r))
        if self.mP:
            parts.append(torch.einsum("nbx,bpx->nbp", r, self.pc))
        if not parts:
            return r.new_zeros(*r.shape[:-1], 0)
        return torch.cat(parts, -1)

    # ------------------------------------------------------------------ K and K^T
    def forward(self, x: Tensor) -> Tensor:
        """``K x``: ``(n, B, nx) -> (n, B, ny)``."""
        L = x.shape[:-1]
        H, S, A = self.H, self.S, self.A
        r = self.reward(x[..., : self.k])
        out = x.new_empty(*L, self.ny)
        off = 0
        if self.mD:
            V = x[..., self.k:].reshape(*L, self.mD, H, S)
            bell = out[..., : self.nB].view(*L, self.mD, H, S, A)
            torch.add(r.reshape(*L, 1, H, S, A), V.unsqueeze(-1), alpha=self.vcoef, out=bell)
            if H > 1:
                bell[..., : H - 1, :, :] += self._cont(V[..., 1:, :])
            demo = out[..., self.nB: self.nB + self.mD]
            torch.matmul(r, self.expert_t, out=demo)
            demo += (self.mu * V[..., 0, :]).sum(-1)
            off = self.nB + self.mD
        if self.mT or self.mP:
            out[..., off:] = self.comparisons(r)
        return out

    def transpose(self, y: Tensor) -> Tensor:
        """``K^T y``: ``(n, B, ny) -> (n, B, nx)``."""
        L = y.shape[:-1]
        H, S, A = self.H, self.S, self.A
        out = y.new_empty(*L, self.nx)
        g_r = out[..., : self.k] if self.phi is None else y.new_empty(*L, self.X)
        off = 0
        if self.mD:
            yB = y[..., : self.nB].reshape(*L, self.mD, H, S, A)
            yD = y[..., self.nB: self.nB + self.mD]
            off = self.nB + self.mD
            torch.matmul(yD, self.expert, out=g_r)
            g_r += yB.sum(-4).reshape(*L, self.X)
            gV = out[..., self.k:].view(*L, self.mD, H, S)
            torch.matmul(yB, self.ones_a, out=gV)
            if self.vcoef != 1.0:
                gV *= self.vcoef
            if H > 1:
                gV[..., 1:, :] += self._flow(yB[..., : H - 1, :, :])
            gV[..., 0, :] += yD.unsqueeze(-1) * self.mu
        else:
            g_r.zero_()
        if self.mT:
            self._tc_transpose(g_r, y[..., off: off + self.mT])
            off += self.mT
        if self.mP:
            g_r += torch.einsum("nbp,bpx->nbx", y[..., off: off + self.mP], self.pc)
        if self.phi is not None:
            torch.matmul(g_r, self.phi, out=out[..., : self.k])
        return out


def _box_min(g: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """``sum_j min(g_j lo_j, g_j hi_j)`` over the last axis."""
    return torch.minimum(g * lo, g * hi).sum(-1)


def _value_box(fs: FeasibleSet, dt) -> tuple[Tensor, Tensor]:
    """Stage-wise range ``(H, )`` of optimal values over the reward box."""
    sp = fs.space
    H, S, A = sp.shape
    lo, hi = sp.lower.to(dt), sp.upper.to(dt)
    if sp.features is None:
        rlo, rhi = lo.reshape(H, S, A), hi.reshape(H, S, A)
    else:
        phi = sp.features.to(dt)
        rlo = torch.minimum(phi * lo, phi * hi).sum(-1)
        rhi = torch.maximum(phi * lo, phi * hi).sum(-1)
    slo = rlo.reshape(H, -1).min(-1).values.flip(0).cumsum(0).flip(0)
    shi = rhi.reshape(H, -1).max(-1).values.flip(0).cumsum(0).flip(0)
    return slo, shi


def pdhg_bounds(fs: FeasibleSet, c: Tensor, config: PDHGConfig | None = None, *,
                senses: Sequence[str] = ("min", "max"),
                callback: ProgressCallback | None = None) -> tuple[BoundResult, ...]:
    """``min`` / ``max`` of ``<c, r>`` over ``fs`` (single or a batch ``(B,)``) by PDHG.

    Args:
        fs: a feasible set; a batch from :meth:`FeasibleSet.stack` is solved as one batch.
        c: ``(*batch, H, S, A)`` objective in reward space.
        config: :class:`PDHGConfig`.
        senses: the bounds to compute, solved together as one batch.
        callback: a :class:`~robrel_torch.solvers.result.SolverProgress` at every check, with the
            best candidate so far, its objective, the certified dual bound and its exact violation.

    Returns one :class:`BoundResult` per sense (``method="pdhg"``); ``dual_bound`` is a
    weak-duality bound (a lower bound on ``m`` for ``min``, an upper bound on ``M`` for ``max``)
    valid whatever the convergence; ``max_violation`` is exact (:meth:`FeasibleSet.violation`).
    """
    if fs.n_linear_feedback:
        raise InputDataError(f"pdhg_bounds: PDHG does not take linear feedback yet ({fs.n_linear_feedback} rows); "
                             "use method='lp' or 'pdsm'")
    cfg = config or PDHGConfig()
    senses = check_senses(senses)
    if len(fs.batch_shape) > 1:
        raise InputDataError("pdhg_bounds: batches must be one-dimensional (FeasibleSet.stack)")
    t0 = time.perf_counter()
    sp = fs.space
    dt = cfg.dtype or sp.dtype
    dev = sp.device
    H, S, A = sp.shape
    B = fs.batch_shape[0] if fs.batch_shape else 1
    n = len(senses)
    c = check_objective(fs, c, dt).expand(B, H, S, A)

    # --- dynamics and operators (original space)
    dyn = (fs if cfg.sparse is None else fs.with_dynamics(cfg.sparse)).demo_dynamics
    dyn = dyn.to(dtype=dt)
    op = LPOperator(fs, dyn, "signed", dt)
    op_abs = LPOperator(fs, dyn, "abs", dt)
    op_sq = LPOperator(fs, dyn, "sq", dt) if cfg.ruiz_iterations else None
    k, nx, ny, mD = op.k, op.nx, op.ny, op.mD
    sp_dt = sp.to(dtype=dt)

    # --- objective, rhs and boxes (original space); leading shape (n, B)
    sign = torch.tensor([1.0 if s == "min" else -1.0 for s in senses], dtype=dt, device=dev).view(n, 1, 1)
    c_th = sp_dt.pullback(c)  # (B, k)
    cvec = torch.cat([c_th, c_th.new_zeros(B, op.nV)], -1).unsqueeze(0) * sign  # (n, B, nx)
    q_parts = [torch.zeros(B, op.nB, dtype=dt, device=dev), fs.demo_t.to(dt).expand(B, mD)]
    q_parts += [fs.tc_t.to(dt).reshape(B, -1), fs.pc_t.to(dt).reshape(B, -1)]
    q = torch.cat(q_parts, -1).unsqueeze(0)  # (1, B, ny)
    vlo, vhi = _value_box(fs, dt)
    vlo_full = vlo.view(1, H, 1).expand(mD, H, S).reshape(-1)
    vhi_full = vhi.view(1, H, 1).expand(mD, H, S).reshape(-1)
    xlo = torch.cat([sp_dt.lower, vlo_full])  # (nx,)
    xhi = torch.cat([sp_dt.upper, vhi_full])

    # --- preconditioning: D1 (1, B, ny) rows, D2 (1, B, nx) columns; scaled x~ = x / D2, y~ = y / D1
    D1 = torch.ones(1, B, ny, dtype=dt, device=dev)
    D2 = torch.ones(1, B, nx, dtype=dt, device=dev)

    def safe_inv_sqrt(v: Tensor) -> Tensor:
        return torch.where(v > 0, v.clamp_min(1e-300).rsqrt(), torch.ones_like(v))

    for _ in range(cfg.ruiz_iterations):
        rows = D1 ** 2 * op_sq.forward(D2 ** 2)  # squared row norms of D1 K D2
        D1 = D1 * safe_inv_sqrt(rows.sqrt())
        cols = D2 ** 2 * op_sq.transpose(D1 ** 2)
        D2 = D2 * safe_inv_sqrt(cols.sqrt())
    rows = D1 * op_abs.forward(D2)
    D1 = D1 * safe_inv_sqrt(rows)
    cols = D2 * op_abs.transpose(D1)
    del op_abs, op_sq  # only the preconditioner needs |K| and K∘K
    D2 = D2 * safe_inv_sqrt(cols)

    def Kt(xs: Tensor) -> Tensor:  # scaled K x~
        return D1 * op.forward(D2 * xs)

    def KTt(ys: Tensor) -> Tensor:  # scaled K^T y~
        return D2 * op.transpose(D1 * ys)

    cs = cvec * D2  # (n, B, nx)
    qs = q * D1  # (1, B, ny)
    lo_s, hi_s = xlo / D2, xhi / D2  # (1, B, nx)

    # --- step size from ||K~||_2 (power iteration), per problem
    v = torch.ones(1, B, nx, dtype=dt, device=dev)
    norm_est = torch.ones(1, B, 1, dtype=dt, device=dev)
    if ny:
        for _ in range(30):
            w = KTt(Kt(v))
            nrm = torch.linalg.vector_norm(w, dim=-1, keepdim=True)
            norm_est = nrm.sqrt()
            v = w / nrm.clamp_min(1e-300)
    eta = 0.95 / norm_est.clamp_min(1e-12)  # (1, B, 1)
    cn = torch.linalg.vector_norm(cs, dim=-1, keepdim=True)
    qn = torch.linalg.vector_norm(qs, dim=-1, keepdim=True).expand_as(cn)
    if cfg.primal_weight == "rhs":
        omega = torch.where((cn > 1e-10) & (qn > 1e-10), cn / qn.clamp_min(1e-300), torch.ones_like(cn))
    elif cfg.primal_weight == "box":
        bn = torch.linalg.vector_norm(hi_s - lo_s, dim=-1, keepdim=True).expand_as(cn)
        omega = torch.where((cn > 1e-10) & (bn > 1e-10), cn / bn.clamp_min(1e-300), torch.ones_like(cn))
    else:
        omega = torch.full_like(cn, float(cfg.primal_weight))

    def proj(xs: Tensor) -> Tensor:
        return torch.clamp(xs, min=lo_s, max=hi_s)

    # --- state
    x = proj(torch.zeros(n, B, nx, dtype=dt, device=dev))
    y = torch.zeros(n, B, ny, dtype=dt, device=dev)
    Kx = Kt(x)
    x_sum, y_sum = torch.zeros_like(x), torch.zeros_like(y)  # (step-weighted) sums of the iterates since the last restart
    cnt = torch.zeros(n, B, 1, dtype=dt, device=dev)  # total weight of those sums (steps, or 1 an iterate)
    x_last, y_last = x.clone(), y.clone()  # last restart point
    kkt_last = torch.full((n, B), float("inf"), dtype=dt, device=dev)
    kkt_prev = torch.full((n, B), float("inf"), dtype=dt, device=dev)
    since = torch.zeros(n, B, dtype=dt, device=dev)  # iterations since restart
    best_db = torch.full((n, B), -float("inf"), dtype=dt, device=dev)
    best_y = torch.zeros(n, B, ny, dtype=dt, device=dev)
    best_theta = (x[..., :k] * D2[..., :k]).clone()
    best_score = torch.full((n, B), float("inf"), dtype=dt, device=dev)
    best_viol = torch.full((n, B), float("inf"), dtype=dt, device=dev)
    done = torch.zeros(n, B, dtype=torch.bool, device=dev)
    tol_gap, tol_feas = cfg.tol * H, cfg.feasibility_tol * H

    demo_t = fs.demo_t.to(dt)
    demo_init = fs.demo_initial.to(dt)
    comp_t = torch.cat([fs.tc_t.to(dt).reshape(B, -1), fs.pc_t.to(dt).reshape(B, -1)], -1)

    def exact_violation(theta: Tensor) -> Tensor:  # theta (n, B, k) original space -> (n, B)
        r = op.reward(theta)
        viol = theta.new_zeros(theta.shape[:-1])
        if mD:
            jstar = backward_induction(dyn, demo_init, r.reshape(n, B, 1, H, S, A)).value  # (n, B, mD)
            g_d = jstar + r @ op.expert.T - demo_t
            viol = torch.maximum(viol, g_d.max(-1).values)
        if op.mT or op.mP:
            g_c = op.comparisons(r) - comp_t
            viol = torch.maximum(viol, g_c.max(-1).values)
        return viol.clamp_min(0)

    def dual_bound(ys: Tensor, KTy: Tensor) -> Tensor:  # scaled dual -> (n, B) in scaled = original value
        lam = cs + KTy
        return -(qs * ys).sum(-1) + _box_min(lam, lo_s, hi_s)

    def kkt_error(pres: Tensor, gap: Tensor) -> Tensor:  # in the current primal weight
        return torch.sqrt(omega.squeeze(-1) * pres ** 2 + gap ** 2)

    def kkt(xs: Tensor, Kxs: Tensor, ys: Tensor, KTy: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """KKT error, dual bound, primal residual norm and gap, each ``(n, B)``."""
        pres = torch.linalg.vector_norm((Kxs - qs).clamp_min(0), dim=-1)
        db = dual_bound(ys, KTy)
        pobj = (cs * xs).sum(-1)
        gap = (pobj - db).abs()
        return kkt_error(pres, gap), db, pres, gap

    def pdhg_step(x: Tensor, Kx: Tensor, y: Tensor, tau: Tensor, sigma: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """One PDHG step ``T``: ``x+ = proj(x - tau (c + K^T y))``, ``y+ = max(0, y + sigma (2 K x+ - K x - q))``.

        Returns ``(x+, K x+, y+)``; the arithmetic runs in place on fresh tensors.
        """
        g = KTt(y)
        g += cs
        g *= -tau
        g += x
        x_new = proj(g)
        Kx_new = Kt(x_new)
        d = Kx_new * 2
        d -= Kx
        d -= qs
        d *= sigma
        d += y
        return x_new, Kx_new, d.clamp_min_(0)

    def offer(xs: Tensor) -> None:
        """Keep the scaled primal iterate ``xs`` as the candidate where its score (gap and exact violation) is best."""
        nonlocal best_score, best_theta, best_viol
        theta = xs[..., :k] * D2[..., :k]
        val = (cvec[..., :k] * theta).sum(-1)
        viol = exact_violation(theta)
        score = torch.maximum((val - best_db).abs() / tol_gap, viol / tol_feas)
        take = (score < best_score) & ~done
        best_score = torch.where(take, score, best_score)
        best_theta = torch.where(take.unsqueeze(-1), theta, best_theta)
        best_viol = torch.where(take, viol, best_viol)

    def finish_check(it: int) -> Status | None:
        """Mark converged problems, report to the callback; the stopping status, or ``None`` to go on."""
        nonlocal done
        done = done | (best_score <= 1.0)
        if callback is not None:
            value = (cvec[..., :k] * best_theta).sum(-1)
            lead = (n,) + tuple(fs.batch_shape)
            callback(SolverProgress(method="pdhg", senses=senses, iteration=it, max_iterations=total,
                                    value=(sign.view(n, 1) * value).reshape(lead),
                                    dual_bound=(sign.view(n, 1) * best_db).reshape(lead),
                                    violation=best_viol.reshape(lead), theta=best_theta.reshape(*lead, k),
                                    seconds=time.perf_counter() - t0))
        if bool(done.all()):
            return Status.CONVERGED
        if cfg.time_limit is not None and time.perf_counter() - t0 > cfg.time_limit:
            return Status.TIME_LIMIT
        return None

    it = 0
    total = cfg.iterations
    status = Status.MAX_ITERATIONS
    if cfg.scheme == "halpern":
        # reflected Halpern iteration on the PDHG operator T (Lu & Yang 2024, r2HPDHG; cuPDLPx):
        # z <- w ((1 + rho) T(z) - rho z) + (1 - w) z0, w = (j + 1) / (j + 2), j iterations since the restart
        rho = cfg.reflection
        x0, y0, Kx0 = x.clone(), y.clone(), Kx.clone()
        j = torch.zeros(n, B, 1, dtype=dt, device=dev)
        res_last = torch.full((n, B), float("inf"), dtype=dt, device=dev)
        res_prev = torch.full((n, B), float("inf"), dtype=dt, device=dev)
        x_last, y_last = x.clone(), y.clone()  # anchors of the last restart (primal weight)
        while it < total:
            steps = min(cfg.check_every, total - it)
            tau, sigma = eta / omega, eta * omega
            for _ in range(steps):
                xh, Kxh, yh = pdhg_step(x, Kx, y, tau, sigma)
                w = (j + 1) / (j + 2)
                xp, yp = x, y
                x = w * ((1 + rho) * xh - rho * x) + (1 - w) * x0
                y = w * ((1 + rho) * yh - rho * y) + (1 - w) * y0
                Kx = w * ((1 + rho) * Kxh - rho * Kx) + (1 - w) * Kx0
                j += 1
            it += steps
            # ---- check: the candidate T(z) = (xh, yh)
            KTyh = KTt(yh)
            _, db, _, _ = kkt(xh, Kxh, yh, KTyh)
            better = (db > best_db) & ~done
            best_db = torch.where(better, db, best_db)
            best_y = torch.where(better.unsqueeze(-1), yh, best_y)
            offer(xh)
            stop = finish_check(it)
            if stop:
                status = stop
                break
            # ---- restarts on the fixed-point residual ||z - T(z)|| in the primal-weighted norm
            om = omega.squeeze(-1)
            res = torch.sqrt(om * torch.linalg.vector_norm(xh - xp, dim=-1) ** 2
                             + torch.linalg.vector_norm(yh - yp, dim=-1) ** 2 / om)
            restart = (res <= 0.2 * res_last) | ((res <= 0.8 * res_last) & (res > res_prev)) \
                | (j.squeeze(-1) >= 0.36 * it)
            res_prev = res
            if bool(restart.any()):
                rs = restart.unsqueeze(-1)
                dx = torch.linalg.vector_norm(xh - x_last, dim=-1, keepdim=True)
                dy = torch.linalg.vector_norm(yh - y_last, dim=-1, keepdim=True)
                upd = rs & (dx > 1e-10) & (dy > 1e-10)
                new_omega = torch.exp(0.5 * torch.log(dy.clamp_min(1e-300) / dx.clamp_min(1e-300))
                                      + 0.5 * torch.log(omega))
                omega = torch.where(upd, new_omega, omega)
                x = torch.where(rs, xh, x)
                y = torch.where(rs, yh, y)
                Kx = torch.where(rs, Kxh, Kx)
                x0, y0, Kx0 = torch.where(rs, xh, x0), torch.where(rs, yh, y0), torch.where(rs, Kxh, Kx0)
                x_last, y_last = torch.where(rs, xh, x_last), torch.where(rs, yh, y_last)
                j = torch.where(rs, torch.zeros_like(j), j)
                res_last = torch.where(restart, res, res_last)
                res_prev = torch.where(restart, torch.full_like(res, float("inf")), res_prev)
    if cfg.scheme == "average":
        adaptive = cfg.step == "adaptive"
        eta_k = eta.expand(n, B, 1).clone()  # (n, B, 1) the step of each problem
        while it < total:
            steps = min(cfg.check_every, total - it)
            if adaptive:
                for j in range(steps):
                    # PDLP's adaptive step: accept where eta <= ||dz||^2_omega / (2 |dy^T K dx|), per problem
                    x_new, Kx_new, y_new = pdhg_step(x, Kx, y, eta_k / omega, eta_k * omega)
                    dx, dy = x_new - x, y_new - y
                    num = omega * dx.square().sum(-1, keepdim=True) + dy.square().sum(-1, keepdim=True) / omega
                    den = 2 * ((Kx_new - Kx) * dy).sum(-1, keepdim=True).abs()
                    limit = torch.where(den > 0, num / den.clamp_min(1e-300), torch.full_like(num, math.inf))
                    kth = it + j + 1
                    acc = eta_k <= limit
                    w = eta_k * acc  # the step weights the average (0 for a rejected step)
                    x = torch.where(acc, x_new, x)
                    Kx = torch.where(acc, Kx_new, Kx)
                    y = torch.where(acc, y_new, y)
                    x_sum += w * x
                    y_sum += w * y
                    cnt += w
                    eta_k = torch.minimum((1 - (kth + 1) ** -0.3) * limit, (1 + (kth + 1) ** -0.6) * eta_k)
            else:
                tau, sigma = eta / omega, eta * omega
                for _ in range(steps):
                    x, Kx, y = pdhg_step(x, Kx, y, tau, sigma)
                    x_sum += x
                    y_sum += y
                cnt += steps
            it += steps
            since += steps
            # ---- check: candidates (current, average)
            KTy = KTt(y)
            has = cnt > 0  # no accepted step since the restart: the average is the current iterate
            x_avg = torch.where(has, x_sum / cnt.clamp_min(1e-300), x)
            y_avg = torch.where(has, y_sum / cnt.clamp_min(1e-300), y)
            Kxa, KTya = Kt(x_avg), KTt(y_avg)
            kkt_c, db_c, pres_c, gap_c = kkt(x, Kx, y, KTy)
            kkt_a, db_a, pres_a, gap_a = kkt(x_avg, Kxa, y_avg, KTya)
            # dual bound (certified, monotone)
            for db, ys in ((db_c, y), (db_a, y_avg)):
                better = (db > best_db) & ~done
                best_db = torch.where(better, db, best_db)
                best_y = torch.where(better.unsqueeze(-1), ys, best_y)
            # primal candidates in original space
            offer(x)
            offer(x_avg)
            stop = finish_check(it)
            if stop:
                status = stop
                break
            # ---- restarts (cuPDLP criteria), masked per problem
            use_avg = kkt_a < kkt_c
            kkt_cand = torch.where(use_avg, kkt_a, kkt_c)
            restart = (kkt_cand <= 0.2 * kkt_last) | ((kkt_cand <= 0.8 * kkt_last) & (kkt_cand > kkt_prev)) \
                | (since >= 0.36 * it)
            kkt_prev = kkt_cand
            pres_cand = torch.where(use_avg, pres_a, pres_c)
            gap_cand = torch.where(use_avg, gap_a, gap_c)
            ua = use_avg.unsqueeze(-1)
            xc = torch.where(ua, x_avg, x)
            yc = torch.where(ua, y_avg, y)
            rs = restart.unsqueeze(-1)
            if bool(restart.any()):
                dx = torch.linalg.vector_norm(xc - x_last, dim=-1, keepdim=True)
                dy = torch.linalg.vector_norm(yc - y_last, dim=-1, keepdim=True)
                upd = rs & (dx > 1e-10) & (dy > 1e-10)
                new_omega = torch.exp(0.5 * torch.log(dy.clamp_min(1e-300) / dx.clamp_min(1e-300)) + 0.5 * torch.log(omega))
                omega = torch.where(upd, new_omega, omega)
                # the KKT error weighs the residual by omega: re-measure the restart point (and the
                # previous candidate) in the new weight, or a growing omega blocks every later restart
                kkt_prev = kkt_error(pres_cand, gap_cand)
                x = torch.where(rs, xc, x)
                y = torch.where(rs, yc, y)
                x_last = torch.where(rs, xc, x_last)
                y_last = torch.where(rs, yc, y_last)
                kkt_last = torch.where(restart, kkt_prev, kkt_last)
                since = torch.where(restart, torch.zeros_like(since), since)
                Kx = Kt(x)
                x_sum = torch.where(rs, torch.zeros_like(x_sum), x_sum)
                y_sum = torch.where(rs, torch.zeros_like(y_sum), y_sum)
                cnt = torch.where(rs, torch.zeros_like(cnt), cnt)
    seconds = time.perf_counter() - t0
    if status != Status.CONVERGED and cfg.warn:
        warnings.warn(f"PDHG stopped ({status}) after {it} iterations without meeting the tolerances "
                      f"(worst score {float(best_score.max()):.3g} > 1)", ConvergenceWarning, stacklevel=2)
    # ---- results
    y_orig = best_y * D1  # (n, B, ny) original multipliers of min sign*c
    mult = y_orig[..., op.nB:]
    out = []
    for i, s in enumerate(senses):
        th = best_theta[i]
        db = best_db[i]
        if fs.batch_shape == ():
            th, db, mu_i = th[0], db[0], mult[i, 0]
        else:
            mu_i = mult[i]
        value = (sp_dt.pullback(c if fs.batch_shape else c[0]) * th).sum(-1)
        theta_fs = th.to(sp.dtype)
        out.append(BoundResult(
            sense=s,
            value=value,
            theta=th,
            reward=sp_dt.reward(th),
            multipliers=mu_i,
            max_violation=fs.violation(theta_fs).to(dt),
            status=status,
            method="pdhg",
            iterations=it,
            seconds=seconds,
            dual_bound=db if s == "min" else -db,
        ))
    return tuple(out)
