"""The linear part of the adaptive PDSM's Lagrangian: subgradient cuts and comparison rows, scaled.

Each demonstration's max-over-policies term is replaced, inside an iteration, by the cuts
``<d^pi - d^E, r> <= t`` collected at the optimal policies the method met; together with the
(linear) comparisons they form a scaled linear operator ``J`` with ``J theta`` and ``J^T lam``
products for ``N = P * B`` problems at once.  Small problems materialise the comparison rows
(dense, or block-diagonal sparse CSR); large ones evaluate them by index gathers with autograd
(``O(m H)`` memory).
"""

from __future__ import annotations

import copy
import math
import warnings
from dataclasses import dataclass

import torch
from torch import Tensor

from ..model.feasible_set import FeasibleSet
from .compaction import select_blocks
from .cpu_cache import l2_cache_bytes
from .shared import generic_start, top_singular_pair

__all__ = ["LinearPart", "StepRows", "DENSE_LIMIT", "SPARSE_BELOW", "FLOAT32_FROM", "BLOCK_BYTES", "BLOCK_FROM_BYTES",
           "BLOCK_MIN_L2", "rows_times", "times_rows"]


#: Above this many entries per problem, comparisons are not materialised as rows (index gathers instead).
DENSE_LIMIT = 4_000_000
#: Rows with a smaller fraction of non-zeros are stored as a sparse CSR matrix.
SPARSE_BELOW = 0.1
#: From this many entries of materialised rows (all problems together: a batch of audits, not one audit), the
#: steps run in float32 (:meth:`LinearPart.step_dtype`) on a float32 copy of the rows: they are bound by
#: memory, and float32 halves it.  The checks (exact violation, weak-duality bound, stopping rule) stay in
#: the rows' own precision.
FLOAT32_FROM = 1 << 17
#: On the CPU, step rows of more than this many bytes (all problems together) are stepped in contiguous blocks of
#: problems of about :data:`BLOCK_BYTES` each, every block through all the steps between two checks before the
#: next (:meth:`StepRows.blocks`): a block's rows then stay in the core's L2 cache (2 MB on the machine this was
#: measured on) for both products of every step, instead of streaming the whole batch's rows from L3 twice a
#: step.  Problems are independent between checks, so the arithmetic is that of the whole batch, bit for bit
#: where the batched products round each problem as in one pass (on the AMD EPYC below, MKL's float32 product
#: rounds a block of an odd number of problems differently, by up to 2e-4 relative).
#: Tuned on 64 and 256 generated audits (``docs/benchmarks.md``): 1.5 MiB / 1 MiB beat 2 / 1.25, 2 / 1.5,
#: 1.5 / 0.75 and 1 / 0.5 MiB (the last slower than one pass: too many small calls).
BLOCK_FROM_BYTES = 3 << 19  # 1.5 MiB
BLOCK_BYTES = 1 << 20
#: ... and only on a CPU whose cores have at least this much L2 (or where the operating system does not say).
#: Blocks paid on an Intel Xeon with 2 MiB of L2 a core (256 audits: 2.13 s in one pass, 1.98 s in blocks); on
#: an AMD EPYC with 1 MiB they cost 1.15-1.4x at every block size from 0.25 to 4 MiB (one pass 0.86-0.91 s,
#: blocks of 1 MiB 1.09-1.18 s): its L3 serves the whole batch's rows about as fast, and each block pays every
#: step's operations again.
BLOCK_MIN_L2 = 2 << 20
#: This machine's L2 cache a core, in bytes (:func:`~robrel_torch.solvers.cpu_cache.l2_cache_bytes`; ``None``:
#: not known).
CPU_L2_BYTES = l2_cache_bytes()


def rows_times(rows: Tensor, v: Tensor) -> Tensor:
    """``(N, R)``: each problem's rows ``rows (N, R, k)`` times its vector ``v (N, k)``.

    Computed as the row vector ``v^T`` times ``rows^T`` (a strided view, no copy): on CPU this batched
    product runs about twice as fast as ``rows @ v`` for the small blocks of a batch of audits
    (``benchmarks/bench_batch_scale.py``)."""
    return torch.bmm(v.unsqueeze(1), rows.transpose(1, 2)).squeeze(1)


def gradient_on_rows(rows: Tensor, lam: Tensor, objective: Tensor) -> Tensor:
    """``objective + rows^T lam (N, k)`` for ``rows (N, R, k)``, ``lam (N, R)``, ``objective (N, k)``: one ``baddbmm``."""
    return torch.baddbmm(objective.unsqueeze(1), lam.unsqueeze(1), rows).squeeze(1)


def times_rows(lam: Tensor, rows: Tensor) -> Tensor:
    """``(N, k)``: each problem's row vector ``lam (N, R)`` times its rows ``rows (N, R, k)`` (``rows^T lam``)."""
    return torch.bmm(lam.unsqueeze(1), rows).squeeze(1)


def _normal_of(rows: Tensor):
    """``u (N, k) -> rows^T rows u``: the normal operator of each problem's rows ``(N, R, k)``."""
    return lambda u: times_rows(rows_times(rows, u), rows)


def _blocks_pay() -> bool:
    """Whether this machine's L2 is large enough for :meth:`StepRows.blocks` (:data:`BLOCK_MIN_L2`)."""
    return CPU_L2_BYTES is None or CPU_L2_BYTES >= BLOCK_MIN_L2


@dataclass(frozen=True, eq=False)
class StepRows:
    """The step's materialised rows of ``N`` problems, what :meth:`LinearPart.step_forward` and
    :meth:`LinearPart.step_gradient` use on the rows path: ``rows (N, R, k)`` in the step's dtype, ``rows_t``
    their transposed view ``(N, k, R)`` and the negated right-hand sides ``neg_t (N, 1, R)``.

    It is also the step operator of a block of problems (:meth:`block`): ``step_dtype``, ``step_forward`` and
    ``step_gradient`` as :class:`LinearPart` has them, on views of the rows."""

    rows: Tensor
    rows_t: Tensor
    neg_t: Tensor

    def step_dtype(self) -> torch.dtype:
        return self.rows.dtype

    def step_forward(self, theta: Tensor, lead: tuple[int, ...] = ()) -> tuple[Tensor, tuple]:
        """``J theta - t (N, R)`` for ``theta (N, k)``: one ``baddbmm``; the context of :meth:`step_gradient`."""
        return torch.baddbmm(self.neg_t, theta.unsqueeze(1), self.rows_t).squeeze(1), ("rows", self.rows)

    def step_gradient(self, ctx: tuple, lam: Tensor, objective: Tensor) -> Tensor:
        """``objective + J^T lam (N, k)`` for ``lam (N, R)``: one ``baddbmm``."""
        return gradient_on_rows(ctx[1], lam, objective)

    def value_bound(self, theta_norm: float) -> Tensor:
        """``(N, 1)``: a bound on ``||J theta - t||_2`` over ``||theta||_2 <= theta_norm``, ``||J||_F theta_norm +
        ||t||`` (the Frobenius norm bounds the spectral one), in the rows' dtype."""
        fro = torch.linalg.vector_norm(self.rows.flatten(1), dim=1, keepdim=True)
        return fro * theta_norm + torch.linalg.vector_norm(self.neg_t.flatten(1), dim=1, keepdim=True)

    def blocks(self) -> list[slice] | None:
        """Contiguous blocks of problems of about :data:`BLOCK_BYTES` of rows each, on the CPU when the rows
        exceed :data:`BLOCK_FROM_BYTES` and a core's L2 holds at least :data:`BLOCK_MIN_L2`; ``None``: one pass
        over the whole batch (small rows, a small L2, an accelerator)."""
        N = int(self.rows.shape[0])
        size = self.rows.numel() * self.rows.element_size()
        if self.rows.device.type != "cpu" or size <= BLOCK_FROM_BYTES or N < 2 or not _blocks_pay():
            return None
        n_blocks = min(N, math.ceil(size / BLOCK_BYTES))
        per = math.ceil(N / n_blocks)
        return [slice(j, min(j + per, N)) for j in range(0, N, per)]

    def singular_pair(self, start: Tensor, iters: int) -> tuple[Tensor, Tensor]:
        """:func:`~robrel_torch.solvers.shared.top_singular_pair` of each problem's rows from ``start (N, k)``, in
        the rows' dtype and in :meth:`blocks` (each block's rows in cache for all ``iters`` products); ``(N, 1)``
        and ``(N, k)`` in ``start``'s dtype."""
        u = start.to(self.rows.dtype)
        blocks = self.blocks() or [slice(0, int(self.rows.shape[0]))]
        pairs = [top_singular_pair(_normal_of(self.rows[sl]), u[sl], iters) for sl in blocks]
        sigma, vec = (torch.cat(x) if len(blocks) > 1 else x[0] for x in zip(*pairs))
        return sigma.to(start.dtype), vec.to(start.dtype)

    def block(self, sl: slice) -> "StepRows":
        """The step rows of the problems ``sl`` (views)."""
        return StepRows(self.rows[sl], self.rows_t[sl], self.neg_t[sl])


class LinearPart:
    """The scaled linear constraints of the adaptive schedule: subgradient cuts and comparisons.

    ``cuts (N, C, k)`` unit-norm cut rows with right-hand sides ``cut_t (N, C)`` (one block per
    problem ``N = P * B``), ``cut_demo (N, C)`` the demonstration each cut belongs to (``-1``
    for a slot this problem does not use: a zero row, ``0 <= 0``).  Slots are shared by the
    problems only as storage: each problem adds and drops its own cuts, so its rows are those it
    would have alone (plus zero rows).  Comparisons (a feasible set ``lin`` without demonstrations), scaled by
    ``lscale (N, nL)``, are either materialised as dense theta-space rows (small problems:
    one batched matrix product each way) or evaluated by index gathers with autograd
    (``O(m H)`` memory for many trajectory comparisons).

    The cut tensors are this part's own (made here, or copies: :meth:`select`, a warm start, the stored
    results take copies), so clearing and placing cuts writes into them in place; every tensor made from
    the rows (fused, float32, step rows) is then forgotten (:meth:`rows_changed`).
    """

    def __init__(self, lin: FeasibleSet, lscale: Tensor, N: int, k: int, dtype, device, P: int) -> None:
        self.lin = lin
        self.lscale = lscale
        self.nL = lin.n_constraints
        self.cuts = torch.zeros(N, 0, k, dtype=dtype, device=device)
        self.cut_t = torch.zeros(N, 0, dtype=dtype, device=device)
        self.cut_demo = torch.zeros(N, 0, dtype=torch.int64, device=device)
        self.cut_norm = torch.ones(N, 0, dtype=dtype, device=device)
        self._sig: Tensor | None = torch.zeros(N, 0, dtype=dtype, device=device)  # :meth:`_signatures`
        self._w: dict = {}  # :meth:`_signature_vector`, by dtype and device
        self.dense: Tensor | None = None
        self.dense_t: Tensor | None = None
        self.sparse: Tensor | None = None
        self.sparse_T: Tensor | None = None
        self.sparse_t: Tensor | None = None
        self.N, self.k = N, k
        if self.nL and self.nL * k <= DENSE_LIMIT and lin.space.features is None:
            self._tabular_rows(lin, lscale, N, k, P)
        elif self.nL and self.nL * k <= DENSE_LIMIT:
            rows, rhs = lin.comparison_rows()  # (*batch, nL, k)
            rows = rows.reshape(1, -1, self.nL, k).expand(P, -1, -1, -1).reshape(N, self.nL, k)
            rhs = rhs.reshape(1, -1, self.nL).expand(P, -1, -1).reshape(N, self.nL)
            rows = rows / lscale.unsqueeze(-1)
            rhs = rhs / lscale
            density = float((rows != 0).sum()) / max(rows.numel(), 1)
            if density >= SPARSE_BELOW:
                self.dense, self.dense_t = rows, rhs
            else:
                # block-diagonal sparse rows over the N problems: O(nnz) products each way
                n_idx, r_idx, c_idx = (rows != 0).nonzero(as_tuple=True)
                vals = rows[n_idx, r_idx, c_idx]
                shape = (N * self.nL, N * k)
                with warnings.catch_warnings():  # torch flags sparse CSR as beta; the products used here are stable
                    warnings.simplefilter("ignore", UserWarning)
                    coo = torch.sparse_coo_tensor(torch.stack([n_idx * self.nL + r_idx, n_idx * k + c_idx]), vals,
                                                  shape, check_invariants=True)
                    self.sparse = coo.coalesce().to_sparse_csr()
                    self.sparse_T = coo.transpose(0, 1).coalesce().to_sparse_csr()
                self.sparse_t = rhs
        self._G: Tensor | None = None
        self._G32: tuple[Tensor, Tensor] | None = None
        self._t: Tensor | None = None
        self._step: StepRows | None = None

    def _tabular_rows(self, lin: FeasibleSet, lscale: Tensor, N: int, k: int, P: int) -> None:
        """Comparison rows of a tabular space straight from their supports (never an ``(N, nL, k)`` tensor
        on the way): block-diagonal sparse CSR over the ``N`` problems, or dense rows when they are dense
        and small enough."""
        H = lin.space.shape[0]
        B = lin.batch_shape[0] if lin.batch_shape else 1
        mT, mP, mL, nL = lin.n_trajectory_comparisons, lin.n_policy_comparisons, lin.n_linear_feedback, self.nL
        dev, dt = lscale.device, lscale.dtype
        bs, rs, cs, vs = [], [], [], []
        if mT:
            grid_b = torch.arange(B, device=dev).view(B, 1, 1).expand(B, mT, H).reshape(-1)
            grid_r = torch.arange(mT, device=dev).view(1, mT, 1).expand(B, mT, H).reshape(-1)
            ones = torch.ones(B * mT * H, dtype=dt, device=dev)
            for idx, sgn in ((lin.tc_rejected, 1.0), (lin.tc_preferred, -1.0)):
                bs.append(grid_b); rs.append(grid_r); cs.append(idx.reshape(-1).long()); vs.append(sgn * ones)
        if mP:
            coef = lin.pc_coef.reshape(B, mP, k)
            bb, rr, cc = coef.nonzero(as_tuple=True)
            bs.append(bb); rs.append(rr + mT); cs.append(cc); vs.append(coef[bb, rr, cc].to(dt))
        if mL:
            coef = lin.lf_coef.reshape(B, mL, k)
            bb, rr, cc = coef.nonzero(as_tuple=True)
            bs.append(bb); rs.append(rr + mT + mP); cs.append(cc); vs.append(coef[bb, rr, cc].to(dt))
        b, r, c, v = (torch.cat(x) for x in (bs, rs, cs, vs))
        n = (torch.arange(P, device=dev).view(P, 1) * B + b.view(1, -1)).reshape(-1)  # problem n = p * B + b
        r, c, v = r.repeat(P), c.repeat(P), v.repeat(P) / lscale[n, r.repeat(P)]
        rhs = torch.cat([lin.tc_t.reshape(B, mT), lin.pc_t.reshape(B, mP), lin.lf_t.reshape(B, mL)], -1).to(dt)
        rhs = rhs.reshape(1, B, nL).expand(P, -1, -1).reshape(N, nL) / lscale
        with warnings.catch_warnings():  # torch flags sparse CSR as beta; the products used here are stable
            warnings.simplefilter("ignore", UserWarning)
            coo = torch.sparse_coo_tensor(torch.stack([n * nL + r, n * k + c]), v, (N * nL, N * k)).coalesce()
            density = coo._nnz() / max(N * nL * k, 1)
            if density >= SPARSE_BELOW and nL * k <= DENSE_LIMIT:
                ij, vals = coo.indices(), coo.values()
                dense = torch.zeros(N, nL, k, dtype=dt, device=dev)  # the diagonal blocks
                dense[ij[0] // nL, ij[0] % nL, ij[1] % k] = vals
                self.dense, self.dense_t = dense, rhs
            else:
                self.sparse = coo.to_sparse_csr()
                self.sparse_T = coo.transpose(0, 1).coalesce().to_sparse_csr()
                self.sparse_t = rhs

    @property
    def materialised(self) -> bool:
        """Whether the constraint rows are one dense tensor (cuts and dense comparisons, or cuts alone): not
        the sparse CSR comparisons, not the index gathers."""
        return self.sparse is None and (self.dense is not None or not self.nL)

    @property
    def C(self) -> int:
        return int(self.cuts.shape[1])

    def _fused(self) -> tuple[Tensor, Tensor]:
        """Cuts and dense comparisons as one tensor of rows ``(N, C + nL, k)`` and right-hand sides (the cuts
        themselves without dense comparisons), made again only when the rows changed (:meth:`rows_changed`)."""
        if self._G is None:
            if self.dense is not None:
                self._G = torch.cat([self.cuts, self.dense], 1)
                self._t = torch.cat([self.cut_t, self.dense_t], 1)  # type: ignore[list-item]
            else:
                self._G, self._t = self.cuts, self.cut_t
        return self._G, self._t  # type: ignore[return-value]

    def rows_changed(self) -> None:
        """Forget every tensor made from the rows (after the cuts changed, in place or not)."""
        self._G = self._t = None
        self._G32 = self._step = None

    def _float32_rows(self) -> tuple[Tensor, Tensor] | None:
        """The rows (cuts, then dense comparisons) and right-hand sides in float32 when the iteration should use
        them (float64 rows, at least :data:`FLOAT32_FROM` entries), else ``None``; made straight from the cuts and
        comparisons (no float64 copy of the fused rows on the way), again only when the rows changed."""
        if not self.materialised or self.cuts.dtype != torch.float64:
            return None
        C, R = self.C, self.C + self.nL
        if self.N * R * self.k < FLOAT32_FROM:
            return None
        if self._G32 is None:
            G = torch.empty(self.N, R, self.k, dtype=torch.float32, device=self.cuts.device)
            t = torch.empty(self.N, R, dtype=torch.float32, device=self.cuts.device)
            G[:, :C].copy_(self.cuts)
            t[:, :C].copy_(self.cut_t)
            if self.dense is not None:
                G[:, C:].copy_(self.dense)
                t[:, C:].copy_(self.dense_t)  # type: ignore[arg-type]
            self._G32 = (G, t)
        return self._G32

    def step_dtype(self) -> torch.dtype:
        """The precision of the iteration's steps: float32 on large materialised rows (:data:`FLOAT32_FROM`),
        else the rows' own."""
        return torch.float32 if self._float32_rows() is not None else self.cuts.dtype

    def step_rows(self) -> StepRows | None:
        """The step's materialised rows ``(N, R, k)`` (float32 from :data:`FLOAT32_FROM`), their transposed view
        and the negated right-hand sides ``(N, 1, R)``, made again only when the rows changed; ``None`` on the
        sparse and gather paths."""
        if not self.materialised:
            return None
        f32 = self._float32_rows()
        rows, t = f32 if f32 is not None else self._fused()
        if self._step is None or self._step.rows is not rows:
            self._step = StepRows(rows, rows.transpose(1, 2), t.neg().unsqueeze(1))
        return self._step

    def step_forward(self, theta: Tensor, lead: tuple[int, ...]) -> tuple[Tensor, tuple]:
        """:meth:`forward` for the iteration's step: the same values ``g (N, C + nL)`` and the context of
        :meth:`step_gradient`.  On materialised rows it is one ``baddbmm`` (:meth:`StepRows.step_forward`:
        ``J theta - t``, the product and the right-hand side in one call; a batch of small audits is bound by the
        number of calls), in float32 on large materialised rows (:data:`FLOAT32_FROM`), where the step passes a
        float32 ``theta`` (:meth:`step_dtype`); then :meth:`step_gradient` is float32 too."""
        rows = self.step_rows()
        if rows is None:
            return self.forward(theta, lead)
        return rows.step_forward(theta)

    def step_gradient(self, ctx: tuple, lam: Tensor, objective: Tensor) -> Tensor:
        """``objective + J^T lam (N, k)`` for the step, from :meth:`step_forward`'s context (one ``baddbmm`` on
        materialised rows)."""
        if ctx and ctx[0] == "rows":
            return gradient_on_rows(ctx[1], lam, objective)
        return torch.add(self.transpose(ctx, lam), objective)

    def cut_values(self, theta: Tensor) -> Tensor:
        """Scaled cut values ``(N, C)`` at ``theta (N, k)``, or ``(N, q, C)`` at ``q`` points ``(N, q, k)`` of each
        problem (one product: one read of the cuts).

        The ``q`` points as the columns of ``cuts @ theta^T``: on the AMD EPYC of ``docs/benchmarks.md`` this
        float64 product over a batch's cuts (8-15 MB) runs 1.5-2.1x as fast as the row form ``theta @ cuts^T``, and
        within a microsecond of it on one audit's."""
        if theta.dim() == 3:
            return torch.bmm(self.cuts, theta.transpose(1, 2)).transpose(1, 2) - self.cut_t.unsqueeze(1)
        return rows_times(self.cuts, theta) - self.cut_t

    def stacked_products(self, theta: Tensor, lam: Tensor,
                         cut_points: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor | None]:
        """Materialised rows only: the values ``J theta - t`` and ``J^T lam`` at ``q`` point sets stacked,
        ``theta (q N, k)`` and ``lam (q N, C + nL)`` (set ``j`` in rows ``j N .. (j + 1) N``): one product each way
        and block of rows (cuts, dense comparisons) for all ``q`` (one read of the rows, where :meth:`forward` and
        :meth:`transpose` read them once a set).  Returns ``(q N, C + nL)``, ``(q N, k)`` and, given ``e`` more points
        of each problem ``cut_points (N, e, k)``, the cut values (:meth:`cut_values`) at each problem's ``q`` points
        and then those, ``(N, q + e, C)``, from the same product (``None`` without them)."""
        N, k, C = self.N, self.k, self.C
        q = int(theta.shape[0]) // N
        th = theta.reshape(q, N, k).transpose(0, 1)  # (N, q, k)
        lm = lam.reshape(q, N, -1).transpose(0, 1)  # (N, q, C + nL)
        if cut_points is None:
            g, extra = self.cut_values(th), None  # (N, q, C)
        else:
            extra = self.cut_values(torch.cat([th, cut_points], 1))
            g = extra[:, :q]
        jt = torch.bmm(lm[..., :C], self.cuts)
        if self.dense is not None:
            dense_g = torch.bmm(th, self.dense.transpose(1, 2)) - self.dense_t.unsqueeze(1)  # type: ignore[union-attr]
            g, jt = torch.cat([g, dense_g], -1), jt.baddbmm_(lm[..., C:], self.dense)
        return g.transpose(0, 1).reshape(q * N, -1), jt.transpose(0, 1).reshape(q * N, k), extra

    def _sparse_values(self, theta: Tensor) -> Tensor:
        out = torch.sparse.mm(self.sparse, theta.reshape(-1, 1)).reshape(self.N, self.nL)  # type: ignore[arg-type]
        return out

    def forward(self, theta: Tensor, lead: tuple[int, ...]) -> tuple[Tensor, tuple]:
        """Scaled values ``g (N, C + nL)`` at ``theta (N, k)`` and what :meth:`transpose` needs."""
        if self.sparse is not None:
            return torch.cat([self.cut_values(theta), self._sparse_values(theta) - self.sparse_t], -1), ("sparse",)
        if self.dense is not None or not self.nL:
            G, t = self._fused()
            return rows_times(G, theta) - t, ()
        th_req = theta.detach().requires_grad_(True)
        g_lin = self.lin.values(th_req.reshape(*lead, -1)).reshape(theta.shape[0], -1) / self.lscale
        return torch.cat([self.cut_values(theta), g_lin.detach()], -1), (th_req, g_lin)

    def transpose(self, ctx: tuple, lam: Tensor) -> Tensor:
        """``J^T lam (N, k)``: the gradient in theta of ``<lam, g(theta)>`` (autograd on the gather path)."""
        if not ctx:
            G, _ = self._fused()
            return times_rows(lam, G)
        if ctx[0] == "sparse":
            lin = torch.sparse.mm(self.sparse_T, lam[:, self.C:].reshape(-1, 1)).reshape(self.N, self.k)  # type: ignore[arg-type]
            return times_rows(lam[:, : self.C], self.cuts) + lin
        th_req, g_lin = ctx
        out = times_rows(lam[:, : self.C], self.cuts)
        (jt,) = torch.autograd.grad(g_lin, th_req, lam[:, self.C:])
        return out + jt

    def values(self, theta: Tensor, lead: tuple[int, ...]) -> Tensor:
        """Scaled values ``(N, C + nL)`` at ``theta (N, k)``; differentiable in ``theta``."""
        if self.sparse is not None or self.dense is not None or not self.nL:
            return self.forward(theta, lead)[0]  # materialised rows: already differentiable
        g_lin = self.lin.values(theta.reshape(*lead, -1)).reshape(theta.shape[0], -1) / self.lscale
        return torch.cat([self.cut_values(theta), g_lin], -1)

    def jvp(self, theta: Tensor, v: Tensor, lead: tuple[int, ...]) -> Tensor:
        if self.sparse is not None:
            return torch.cat([rows_times(self.cuts, v), self._sparse_values(v)], -1)
        if self.dense is not None or not self.nL:
            G, _ = self._fused()
            return rows_times(G, v)
        parts = [rows_times(self.cuts, v)]
        parts.append(self.lin.jvp(theta.reshape(*lead, -1), v.reshape(*lead, -1)).reshape(v.shape[0], -1)
                     / self.lscale)
        return torch.cat(parts, -1)

    def operator_norm(self, theta: Tensor, lead: tuple[int, ...], iters: int = 40,
                      start: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Largest singular value ``(N, 1)`` of the scaled Jacobian and its right singular vector ``(N, k)``.

        Power iteration on ``J^T J``: ``iters`` products from ``start (N, k)`` (a unit vector per problem: the
        vector an earlier estimate returned) or, without one, every problem from the same fixed vector, so a
        problem's estimate never depends on its batch.  A problem whose ``start`` is zero (its rows were all
        zero at the earlier estimate) starts from the fixed vector too."""
        fixed = generic_start(theta.shape[-1], theta.dtype, theta.device).expand(theta.shape).contiguous()
        if start is None:
            start = fixed
        else:
            start = torch.where(torch.linalg.vector_norm(start, dim=-1, keepdim=True) > 0.5, start, fixed)

        if self._float32_rows() is not None:  # the step's float32 rows (a relative error of 1e-7 on the estimate)
            sigma, vec = self.step_rows().singular_pair(start, iters)  # type: ignore[union-attr]
            return sigma.clamp_min(1e-12), vec
        _, ctx0 = self.forward(theta, lead)
        reusable = not ctx0 or ctx0[0] == "sparse"  # materialised rows: the context does not depend on theta

        def normal(u: Tensor) -> Tensor:
            ctx = ctx0 if reusable else self.forward(theta, lead)[1]  # the gather path: a fresh autograd graph
            return self.transpose(ctx, self.jvp(theta, u, lead))

        sigma, vec = top_singular_pair(normal, start, iters)
        return sigma.clamp_min(1e-12), vec

    def select(self, idx: Tensor, lin: FeasibleSet) -> "LinearPart":
        """The linear part of problems ``idx (n,)`` only (``lin``: their comparisons, a batch ``(n,)`` or a single set)."""
        out = copy.copy(self)
        out.lin, out.lscale, out.N = lin, self.lscale[idx], int(idx.shape[0])
        out.cuts, out.cut_t = self.cuts[idx], self.cut_t[idx]
        out.cut_demo, out.cut_norm = self.cut_demo[idx], self.cut_norm[idx]
        out._sig = None if self._sig is None else self._sig[idx]
        if self.dense is not None:
            out.dense, out.dense_t = self.dense[idx], self.dense_t[idx]  # type: ignore[index]
        if self.sparse is not None:
            out.sparse = select_blocks(self.sparse, idx, self.nL, self.k)
            out.sparse_T = select_blocks(self.sparse_T, idx, self.k, self.nL)  # type: ignore[arg-type]
            out.sparse_t = self.sparse_t[idx]  # type: ignore[index]
        out.rows_changed()
        return out

    def clear_cuts(self, drop: Tensor) -> None:
        """Drop the cuts where ``drop (N, C)``: each becomes a zero row of its problem (``cut_demo = -1``)."""
        self.cuts.masked_fill_(drop.unsqueeze(-1), 0.0)  # in place: the cut tensors are this part's own
        self.cut_t.masked_fill_(drop, 0.0)
        self.cut_demo.masked_fill_(drop, -1)
        self.cut_norm.masked_fill_(drop, 1.0)
        if self._sig is not None:
            self._sig.masked_fill_(drop, 0.0)
        self.rows_changed()

    def keep_cuts(self, keep: Tensor) -> None:
        """Keep only the cut slots where ``keep (C,)``."""
        self.cuts, self.cut_t = self.cuts[:, keep], self.cut_t[:, keep]
        self.cut_demo, self.cut_norm = self.cut_demo[:, keep], self.cut_norm[:, keep]
        self._sig = None if self._sig is None else self._sig[:, keep]
        self.rows_changed()

    def set_cuts(self, cuts: Tensor, cut_t: Tensor, cut_demo: Tensor, cut_norm: Tensor) -> None:
        """Replace every cut (``cuts (N, C, k)`` unit rows, the others ``(N, C)``; this part's own tensors from now
        on: pass copies)."""
        self.cuts, self.cut_t, self.cut_demo, self.cut_norm = cuts, cut_t, cut_demo, cut_norm
        self._sig = None
        self.rows_changed()

    def add_cuts(self, rows: Tensor, t: Tensor, demo: Tensor, keep: Tensor) -> tuple[int, Tensor]:
        """Add cuts ``rows (N, q, k)`` (unscaled), ``t (N, q)``, for the entries where ``keep (N, q)``.

        Rows a problem already has (to 1e-12) are dropped (:meth:`_present`, through the signatures stored with the
        cuts); a problem's new cuts fill its free slots first (:meth:`_place`).  Returns the number of new slots
        (appended after the others) and which problems gained a cut ``(N,)``.
        """
        norm = torch.linalg.vector_norm(rows, dim=-1)
        keep = keep & (norm > 1e-12)
        rows = rows / norm.clamp_min(1e-300).unsqueeze(-1)
        t = t / norm.clamp_min(1e-300)
        sig = self._signature_of(rows)
        if self.C:
            keep = keep & ~self._present(rows, t, sig)
        if not bool(keep.any()):
            return 0, keep.any(1)
        return self._place(rows, t, demo, norm, sig, keep), keep.any(1)

    def _signature_vector(self, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, float]:
        """``w (k,)``, a fixed vector in ``[0.5, 1.5)`` (seeded, the same for every problem and batch), and the
        filter's tolerance for rows of ``dtype``: ``1e-12 ||w||_1`` (rows equal to 1e-12 entrywise) plus four times
        the rounding bound ``k eps ||w||_inf sqrt(k)`` of a unit row's product with ``w``."""
        key = (dtype, device)
        if key not in self._w:
            gen = torch.Generator(device="cpu").manual_seed(1)
            w = torch.rand(self.k, generator=gen, dtype=torch.float64) + 0.5
            eps = torch.finfo(dtype).eps
            tol = 1e-12 * float(w.sum()) + 4 * self.k * eps * float(w.max()) * math.sqrt(self.k)
            self._w[key] = (w.to(device, dtype), tol)
        return self._w[key]

    def _signature_of(self, rows: Tensor) -> Tensor:
        """``<row, w>`` of unit rows ``(..., k)``: ``(...)`` (:meth:`_present`'s filter)."""
        return rows @ self._signature_vector(rows.dtype, rows.device)[0]

    def _signatures(self) -> Tensor:
        """``(N, C)``: the signatures of the stored cuts, kept up to date by every change of the cuts (computed
        again from the cuts only after :meth:`set_cuts`)."""
        if self._sig is None:
            self._sig = self._signature_of(self.cuts)
        return self._sig

    def _place(self, rows: Tensor, t: Tensor, demo: Tensor, norm: Tensor, sig: Tensor, keep: Tensor) -> int:
        """Put each problem's new cuts (where ``keep (N, q)``) into its free slots (zero rows) in slot order,
        appending only the slots the problem with the most new cuts lacks; returns how many were appended."""
        free = self.cut_demo < 0
        extra = int((keep.sum(1) - free.sum(1)).clamp_min(0).max())
        if extra:
            N, dev = self.N, rows.device
            self.cuts = torch.cat([self.cuts, rows.new_zeros(N, extra, self.k)], 1)
            self.cut_t = torch.cat([self.cut_t, t.new_zeros(N, extra)], 1)
            self.cut_demo = torch.cat([self.cut_demo, torch.full((N, extra), -1, dtype=torch.int64, device=dev)], 1)
            self.cut_norm = torch.cat([self.cut_norm, norm.new_ones(N, extra)], 1)
            self._sig = torch.cat([self._signatures(), sig.new_zeros(N, extra)], 1)
            free = torch.cat([free, torch.ones(N, extra, dtype=torch.bool, device=dev)], 1)
        order = torch.argsort((~free).to(torch.int8), dim=1, stable=True)  # each problem's free slots first
        n_idx, q_idx = keep.nonzero(as_tuple=True)
        slot = order[n_idx, (keep.cumsum(1) - 1)[n_idx, q_idx]]
        self.cuts[n_idx, slot] = rows[n_idx, q_idx]
        self.cut_t[n_idx, slot] = t[n_idx, q_idx]
        self.cut_demo[n_idx, slot] = demo[n_idx, q_idx]
        self.cut_norm[n_idx, slot] = norm[n_idx, q_idx]  # in place where no slot was appended: this part's own
        self._signatures()[n_idx, slot] = sig[n_idx, q_idx]
        self.rows_changed()
        return extra

    def _present(self, rows: Tensor, t: Tensor, sig: Tensor) -> Tensor:
        """``(N, q)``: whether unit row ``q`` (rhs ``t``, signature ``sig (N, q)``) equals, to 1e-12 entrywise, a cut
        its problem has.

        Rows that close have signatures ``<row, w>`` within ``1e-12 ||w||_1`` (plus the rounding of the two
        products): comparing the ``(N, q, C)`` signatures finds the candidate pairs without reading the cuts, and
        only those are compared entrywise (the filter never drops a pair the entrywise test accepts)."""
        tol = self._signature_vector(rows.dtype, rows.device)[1]
        close = ((sig.unsqueeze(2) - self._signatures().unsqueeze(1)).abs() <= tol) \
            & ((t.unsqueeze(2) - self.cut_t.unsqueeze(1)).abs() < 1e-12)
        present = torch.zeros(t.shape, dtype=torch.bool, device=t.device)
        if bool(close.any()):
            n, i, j = close.nonzero(as_tuple=True)
            same = (rows[n, i] - self.cuts[n, j]).abs().amax(-1) < 1e-12
            present[n[same], i[same]] = True
        return present
