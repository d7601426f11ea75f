"""The value-variable LP of a feasible set as a matrix-free operator ``K`` (for PDHG).

Variables ``x = [theta, V]``: ``theta`` (in its box) and, per demonstration ``d``, values
``V^d_h(s)`` for ``h = 0..H-1`` (``V_H = 0``); rows ``y = [Bellman, demonstrations, trajectory
comparisons, policy comparisons]``:

    r_h(s,a) + sum_s' p^d_h(s'|s,a) V^d_{h+1}(s') - V^d_h(s) <= 0      (Bellman rows)
    <mu_d, V^d_0> - <d^E_d, r> <= t_d                                    (demonstrations)
    <row_i, r> <= t_i                                                    (comparisons)

with ``r = Phi theta`` (the LP of :mod:`robrel_torch.solvers.lp`).  ``K x`` is a
backward-induction-like pass (continuations ``P V_{h+1}`` for all stages at once) and ``K^T y`` an
occupancy-like pass (mass ``y P`` pushed to the next stage), on dense ``(mD, H, S, A, S)``
transitions or :class:`~robrel_torch.model.sparse_dynamics.SparseTransitions` (one block-diagonal
CSR product each way).  :func:`value_box` bounds the values stage-wise, which changes no bound but
makes every variable bounded.
"""

from __future__ import annotations

import math
import warnings

import torch
from torch import Tensor

from ..model.feasible_set import FeasibleSet
from ..model.sparse_dynamics import SparseTransitions, block_csr
from ..model.stage_product import stage_continuation

__all__ = ["LPOperator", "value_box"]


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
        self.rsign = None
        if self.mD:
            if isinstance(dynamics, SparseTransitions):
                self.P = SparseTransitions(dynamics.index[:, : H - 1].contiguous(),
                                           f(dynamics.prob[:, : H - 1].to(dt)).contiguous(), S)
                if H > 1:
                    self.csr = _int32_indices(block_csr(self.P.index, self.P.prob))  # (demonstration, stage) blocks
            else:
                self.P = f(dynamics[:, : H - 1].to(dt)).contiguous()
            self.mu = f(fs.demo_initial.to(dt))
            # bad demonstrations (sign -1): Bellman rows on -r, demonstration row +<d^E, r>; |K| is unchanged
            self.rsign = None if not self.signed or bool((fs.demo_sign > 0).all()) else \
                fs.demo_sign.to(dt).view(self.mD, 1, 1, 1)
            self.expert = (-fs.demo_expert.to(dt) if self.signed else f(fs.demo_expert.to(dt))).reshape(self.mD, self.X)
            if self.rsign is not None:
                self.expert = self.expert * self.rsign.view(self.mD, 1)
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
            out = self.csr[0] @ Vn.reshape(Lf, mD * Hm * S).T.contiguous()  # (mD*Hm*S*A, Lf)
            return out.T.reshape(*L, mD, Hm, S, A)
        # one batched product over every demonstration and stage, in this CPU's faster layout (model/stage_product.py)
        Vt = Vn.reshape(Lf, mD * Hm, S).transpose(0, 1).contiguous()  # (mD*Hm, Lf, S)
        out = stage_continuation(self.P.reshape(mD * Hm, S * A, S), Vt)  # (Lf, mD*Hm, S*A)
        return out.reshape(*L, mD, Hm, S, A)

    def _flow(self, yB: Tensor) -> Tensor:
        """``(*L, mD, H-1, S, A)`` multipliers -> ``(*L, mD, H-1, S)`` mass at the next stage."""
        L = yB.shape[:-4]
        mD, Hm, S, A = self.mD, self.H - 1, self.S, self.A
        Lf = int(math.prod(L))
        if self.csr is not None:
            out = self.csr[1] @ yB.reshape(Lf, mD * Hm * S * A).T.contiguous()  # (mD*Hm*S, Lf)
            return out.T.reshape(*L, mD, Hm, S)
        yt = yB.reshape(Lf, mD * Hm, S * A).transpose(0, 1).contiguous()  # contiguous rows: 1.2x faster
        out = torch.bmm(yt, self.P.reshape(mD * Hm, S * A, S))  # (mD*Hm, Lf, S)
        return out.transpose(0, 1).reshape(*L, mD, Hm, S)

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
            rb = r.reshape(*L, 1, H, S, A) if self.rsign is None else r.reshape(*L, 1, H, S, A) * self.rsign
            torch.add(rb, V.unsqueeze(-1), alpha=self.vcoef, out=bell)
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
            g_r += (yB.sum(-4) if self.rsign is None else (yB * self.rsign).sum(-4)).reshape(*L, self.X)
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


def _int32_indices(mats: tuple[Tensor, Tensor]) -> tuple[Tensor, Tensor]:
    """The CSR matrices with int32 row and column indices where they fit (MKL and cuSPARSE take int32:
    with int64 indices every product first converts them, 2x the time of the product at (200, 5, 20))."""
    if max(int(m.values().numel()) for m in mats) >= 2 ** 31 - 1:
        return mats
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "sparse CSR support is in beta"
        return tuple(torch.sparse_csr_tensor(m.crow_indices().to(torch.int32), m.col_indices().to(torch.int32),
                                             m.values(), m.shape, check_invariants=False) for m in mats)


def value_box(fs: FeasibleSet, dt: torch.dtype) -> tuple[Tensor, Tensor]:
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
