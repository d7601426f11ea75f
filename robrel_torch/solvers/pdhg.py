"""Primal-dual hybrid gradient (PDLP-style) on the value-variable LP of the feasible set.

The LP is the one of :mod:`robrel_torch.solvers.lp`, applied matrix-free by
:class:`~robrel_torch.solvers.lp_operator.LPOperator` (``K x`` a backward-induction-like pass,
``K^T y`` an occupancy-like pass); the values are boxed stage-wise
(:func:`~robrel_torch.solvers.lp_operator.value_box`), so every variable is bounded and each dual
iterate gives a weak-duality bound in closed form.

Algorithm (Applegate et al. 2021, "PDLP"; Lu & Yang 2023, "cuPDLP"), as a driver over named steps:

1. :func:`_build` — objective, right-hand side and boxes of the ``(n_senses, B)`` problems, and
   diagonal preconditioning (:func:`_precondition`: ``ruiz_iterations`` of l2 Ruiz equilibration,
   then Pock-Chambolle with alpha = 1, from matrix-free passes of ``|K|`` / ``K∘K``);
2. :func:`_step_size` — ``0.95 / ||K~||_2`` by power iteration; :func:`_initial_primal_weight` —
   ``||c~|| / ||u~ - l~||`` (``"box"``: objective over the extent of the scaled box; every variable of
   this LP is bounded and ``omega`` estimates ``||y*|| / ||x*||``) or PDLP's ``||c~|| / ||q~||``
   (``"rhs"``, far too large here, where the right-hand side is mostly the zeros of the Bellman rows);
3. a scheme: :func:`_average_scheme` (restarted averaged PDHG with PDLP's adaptive step,
   ``eta <= ||dz||_omega^2 / (2 |dy^T K dx|)``, or a constant step; restarts to the better of the
   current and step-weighted averaged iterate on the KKT error, cuPDLP's criteria) or
   :func:`_halpern_scheme` (reflected restarted Halpern PDHG, r2HPDHG / cuPDLPx);
4. every ``check_every`` iterations :class:`_Candidates` keeps, per problem, the best dual bound and
   the primal candidate of best score (weak-duality gap and *exact* violation by backward induction),
   and freezes problems that met the stopping rule; an audit whose every sense has is removed from the
   batch (:meth:`_Run.compact`: per-audit stopping, the others' arithmetic unchanged).  Two steps feed
   it better candidates:

   - the **dual repair** (:meth:`_ScaledLP.flow_repair`, ``dual_repair=True``): each dual candidate's
     Bellman multipliers are replaced by ``yD`` times the occupancy of the policy they imply, which
     conserves flow, so the bound pays nothing for the width of the value box (the dual bound was
     what lagged on near-optimal experts: 3,904 -> 1,984 iterations at (50, 4, 10));
   - **feasibility polishing** (:class:`_Polisher`, ``polish=True``, after PDLP's): where the gap is
     already small but the primal candidate infeasible, PDHG on the zero-objective LP from the
     averaged iterate (feature rewards: 1,024 -> 128 iterations at (50, 4, 10), 3,392 -> 1,344 at
     (100, 5, 20)).

The precision (:mod:`~robrel_torch.solvers.pdhg_precision`): large float64 problems iterate in float32
by default, and their answer and certificate are re-evaluated and checked in float64 (a miss is solved
again in float64).

Everything is batched along ``(n_senses, B)`` and device-agnostic; on an accelerator it synchronises with the
host only at checks (on the CPU also once a step, to skip the masked updates when every step was accepted).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from ..errors import ConvergenceWarning, InputDataError
from ..model.feasible_set import FeasibleSet
from ..model.mdp import backward_induction, occupancy
from ..model.sparse_dynamics import SPARSE_MIN_STATES, SparseTransitions
from .compaction import select_blocks
from .lp_operator import LPOperator, value_box
from .pdhg_members import Outcome, columns
from .pdhg_precision import iteration_dtype, missing_members
from ..model.scalar_input import check_choice, check_flag, check_int, check_real
from ..model.tensor_input import is_real
from .result import BoundResult, ProgressCallback, SolverProgress, Status
from .shared import (box_min, check_objective, check_senses, generic_start, power_iteration, restart_due,
                     tile_leading, update_primal_weight)

__all__ = ["PDHGConfig", "pdhg_bounds", "LPOperator"]


@dataclass(frozen=True)
class PDHGConfig:
    """Settings of :func:`pdhg_bounds`.

    Attributes:
        iterations: maximum number of iterations.
        tol: a problem of the batch stops when its returned reward's weak-duality
            gap ``|value - dual_bound|`` is below ``tol * H`` ...
        feasibility_tol: ... and its exact maximum constraint violation below ``feasibility_tol * H``.  ``H``
            here and below is ``fs.space.tolerance_unit()``: ``H * min(1, spread)``, ``H`` for rewards in ``[0, 1]``.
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
        primal_weight_smoothing: ``s`` of the primal-weight update at a restart,
            ``log omega <- s log(dy / dx) + (1 - s) log omega`` (PDLP's is 0.5; 0.85 took 24% fewer
            iterations over the 28 instances of the seven families at (50, 4, 10) and (100, 5, 20),
            seeds 0 and 1: 36,224 vs 47,488; 1.0 took 35,968 with a larger worst error).
        primal_weight_max_change: a restart moves the primal weight by at most this factor either way
            (``None``: unbounded, PDLP's).  Unbounded, two restarts took one problem's weight from 10 to
            6.8e5 after its primal iterate had stopped at a box corner: the primal step ``eta / omega``
            then moved nothing, so no later restart could correct the weight (a primal move below
            ``1e-10`` keeps it) and the run went to its iteration cap.  The largest move measured on
            the seven families of ``benchmarks/bench_families.py`` (42 instances, all four sizes) was
            95x, the first update from the ``"box"`` weight; on 4,000 random small problems a bound of
            100 took 1.5% fewer iterations than none, 30 0.3% fewer, 10 2.5% more.
        dual_repair: at every check also offer, for each dual candidate, its flow-conserving repair
            (:meth:`_ScaledLP.flow_repair`: the Bellman multipliers replaced by ``yD`` times the occupancy
            of the policy they imply), whose bound pays nothing for the width of the value box; its
            bound is a valid weak-duality bound like any other dual point's.
        operator: how ``K~`` is applied: ``"explicit"`` (the scaled constraint matrix built once as a
            CSR matrix: one sparse product each way, no per-pass vector arithmetic; 3-7x faster a
            product at (50, 4, 10) and (100, 5, 20)), ``"matrix_free"`` (backward-induction and
            occupancy passes over the transitions, :class:`LPOperator`: no matrix beyond the
            transitions), or ``"auto"`` (:func:`_use_explicit`: explicit unless the transitions are
            dense with 64 states or more, up to :data:`EXPLICIT_NONZEROS` non-zeros).
        polish: feasibility polishing (:class:`_Polisher`; adaptive step of the ``"average"`` scheme):
            where a candidate's gap is below ``0.2 tol H`` but the primal candidate is infeasible, run
            PDHG on the zero-objective LP from the averaged iterate (at most ``1/8`` of the iterations
            so far, once per doubling); its iterates are offered as primal candidates and counted in
            ``iterations``.
        time_limit: stop at the first check after this many seconds (``status="time_limit"``); ``None``: no limit.
        dtype: the iterations' dtype; ``None`` (default): float32 for a float64 set with at least
            :data:`~robrel_torch.solvers.pdhg_precision.FLOAT32_FROM` Bellman rows, the set's dtype
            below (:func:`~robrel_torch.solvers.pdhg_precision.iteration_dtype`).  A lower precision
            than the set's still reports in the set's dtype: ``value`` from the returned ``theta``,
            ``max_violation`` exact, and ``dual_bound`` re-evaluated from the best dual point in that
            dtype (one ``K^T y`` product), so the certificate keeps the set's precision; with
            ``dtype=None`` a converged run whose re-evaluated figures miss a tolerance is solved again in
            the set's dtype (its iterations and seconds then count both runs, and ``callback`` sees both).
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
    primal_weight_smoothing: float = 0.85
    primal_weight_max_change: float | None = 100.0
    dual_repair: bool = True
    polish: bool = True
    operator: str = "auto"
    time_limit: float | None = None
    dtype: torch.dtype | None = None
    warn: bool = True

    def __post_init__(self) -> None:
        for name, low in (("iterations", 1), ("check_every", 1), ("ruiz_iterations", 0)):
            object.__setattr__(self, name, check_int(getattr(self, name), name, low=low))
        for name in ("tol", "feasibility_tol"):
            object.__setattr__(self, name, check_real(getattr(self, name), name))
        check_choice(self.scheme, "scheme", ("halpern", "average"))
        object.__setattr__(self, "time_limit", check_real(self.time_limit, "time_limit", optional=True))
        check_choice(self.step, "step", ("adaptive", "constant"))
        for name in ("dual_repair", "polish", "warn"):
            check_flag(getattr(self, name), name)
        check_flag(self.sparse, "sparse", optional=True)
        if self.dtype is not None and not (isinstance(self.dtype, torch.dtype) and self.dtype in (torch.float32, torch.float64)):
            raise InputDataError(f"dtype must be torch.float32, torch.float64 or None, got {self.dtype!r}")
        pw = self.primal_weight
        if isinstance(pw, str):
            if pw not in ("box", "rhs"):
                raise InputDataError(f"primal_weight must be 'box', 'rhs' or a positive number, got {pw!r}")
        elif not (is_real(pw) and math.isfinite(pw) and pw > 0):
            raise InputDataError(f"primal_weight must be 'box', 'rhs' or a positive number, got {pw!r}")
        else:
            object.__setattr__(self, "primal_weight", float(pw))
        check_choice(self.operator, "operator", ("auto", "explicit", "matrix_free"))
        object.__setattr__(self, "primal_weight_smoothing",
                           check_real(self.primal_weight_smoothing, "primal_weight_smoothing", high=1.0))
        object.__setattr__(self, "primal_weight_max_change", check_real(
            self.primal_weight_max_change, "primal_weight_max_change", low=1.0, low_open=False, optional=True))
        object.__setattr__(self, "reflection", check_real(self.reflection, "reflection", low_open=False, high=1.0))


# ---------------------------------------------------------------------------------------- the scaled problem
@dataclass(eq=False)
class _ScaledLP:
    """The ``(n, B)`` preconditioned LPs: ``min <c~, x~>`` s.t. ``K~ x~ <= q~``, ``lo~ <= x~ <= hi~``.

    ``K~ = D1 K D2`` with row scaling ``D1 (1, B, ny)`` and column scaling ``D2 (1, B, nx)``;
    ``x~ = x / D2``, ``y~ = y / D1``.  ``cvec (n, B, nx)`` is the unscaled objective ``sign * [c_theta, 0]``.
    """

    fs: FeasibleSet
    op: LPOperator
    dyn: object
    D1: Tensor
    D2: Tensor
    cvec: Tensor
    cs: Tensor
    qs: Tensor
    lo_s: Tensor
    hi_s: Tensor
    comp_t: Tensor
    mat: tuple[Tensor, Tensor] | None = None
    #: the policy comparisons' rows of ``K~`` ``(B, mP, k)``, dense, taken out of ``mat`` (:func:`_dense_comparisons`)
    pc: Tensor | None = None
    #: ``mat`` repeated once per leading index ``n`` (:func:`_repeat_blocks`), built on first use
    _repeated: dict = field(default_factory=dict, init=False, repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.cvec.shape[0]), int(self.cvec.shape[1])

    def Kt(self, xs: Tensor) -> Tensor:
        """Scaled ``K~ x~``: ``(n, B, nx) -> (n, B, ny)`` (one CSR product where ``mat`` holds ``K~``)."""
        if self.mat is None:
            return self.D1 * self.op.forward(self.D2 * xs)
        out = _csr_apply(self._operator(0, xs.shape[0]), xs, self.op.ny)
        if self.pc is not None:  # the dense rows: one (mP, k) x (k, n) product per audit
            out[..., self.op.ny - self.op.mP:] += torch.einsum("bpk,nbk->nbp", self.pc, xs[..., : self.op.k])
        return out

    def KTt(self, ys: Tensor) -> Tensor:
        """Scaled ``K~^T y~``: ``(n, B, ny) -> (n, B, nx)``."""
        if self.mat is None:
            return self.D2 * self.op.transpose(self.D1 * ys)
        out = _csr_apply(self._operator(1, ys.shape[0]), ys, self.op.nx)
        if self.pc is not None:
            # into the output's columns in place: no product temporary (0.29 against 0.41 ms at (500, 4, 30))
            out[..., : self.op.k].transpose(0, 1).baddbmm_(ys[..., self.op.ny - self.op.mP:].transpose(0, 1), self.pc)
        return out

    def _operator(self, which: int, n: int) -> Tensor:
        """``K~`` (``which = 0``) or its transpose (1), block-diagonal over ``(n, B)``: ``n`` copies of ``mat``."""
        if n == 1:
            return self.mat[which]
        key = (which, n)
        if key not in self._repeated:
            self._repeated[key] = _repeat_blocks(self.mat[which], n)
        return self._repeated[key]

    def proj(self, xs: Tensor) -> Tensor:
        return torch.clamp(xs, min=self.lo_s, max=self.hi_s)

    def select(self, local: Tensor) -> "_ScaledLP":
        """The audits ``local (b,)`` (int64 indices into the batch) alone: every per-audit tensor (scalings,
        objective, boxes, the explicit operator's blocks) is the same as before, so their iterations are too."""
        fs = self.fs.take(local)
        op = LPOperator(fs, self.dyn, "signed", self.op.dtype)
        mat = None if self.mat is None else (select_blocks(self.mat[0], local, self.op.ny, self.op.nx),
                                             select_blocks(self.mat[1], local, self.op.nx, self.op.ny))
        return dataclasses.replace(self, fs=fs, op=op, D1=self.D1[:, local], D2=self.D2[:, local],
                                   cvec=self.cvec[:, local], cs=self.cs[:, local], qs=self.qs[:, local],
                                   lo_s=self.lo_s[:, local], hi_s=self.hi_s[:, local], comp_t=self.comp_t[local],
                                   mat=mat, pc=None if self.pc is None else self.pc[local])

    def theta(self, xs: Tensor) -> Tensor:
        """Reward parameters ``(n, B, k)`` (original space) of a scaled primal point."""
        k = self.op.k
        return xs[..., :k] * self.D2[..., :k]

    def value(self, theta: Tensor) -> Tensor:
        """``(n', B)`` objective of the minimisation, ``<sign * c_theta, theta>``, at ``theta (n', B, k)``."""
        return (tile_leading(self.cvec[..., : self.op.k], theta.shape[0]) * theta).sum(-1)

    def exact_violation(self, theta: Tensor) -> Tensor:
        """``(n', B)`` exact maximum violation of ``theta (n', B, k)`` (backward induction for demonstrations);
        ``n'`` may be a multiple of ``n`` (several points of each problem stacked)."""
        op, fs = self.op, self.fs
        n, B = theta.shape[:2]
        H, S, A = fs.space.shape
        r = op.reward(theta)
        viol = theta.new_zeros(theta.shape[:-1])
        if op.mD:
            dt = theta.dtype
            rd = r.reshape(n, B, 1, H, S, A) if op.rsign is None else r.reshape(n, B, 1, H, S, A) * op.rsign
            jstar = backward_induction(self.dyn, fs.demo_initial.to(dt), rd).value
            g_d = jstar + r @ op.expert.T - fs.demo_t.to(dt)
            viol = torch.maximum(viol, g_d.max(-1).values)
        if op.mT or op.mP:
            g_c = op.comparisons(r) - self.comp_t
            viol = torch.maximum(viol, g_c.max(-1).values)
        return viol.clamp_min(0)

    def dual_bound(self, ys: Tensor, KTy: Tensor) -> Tensor:
        """``(n', B)`` weak-duality bound of a scaled dual point ``ys (n', B, ny)`` (its value equals the original
        one)."""
        m = ys.shape[0]
        return (-(tile_leading(self.qs, m) * ys).sum(-1)
                + box_min(tile_leading(self.cs, m) + KTy, tile_leading(self.lo_s, m), tile_leading(self.hi_s, m)))

    def flow_repair(self, ys: Tensor) -> Tensor:
        """A dual point ``(n, B, ny)`` whose Bellman multipliers conserve flow: ``yD_d`` times the occupancy,
        in demonstration ``d``'s MDP, of the policy ``pi_h(a|s) ~ yB_h(s, a)`` (uniform where ``yB_h(s, .) = 0``).

        Its ``V`` reduced costs are zero, so its dual bound pays nothing for the width of the value box.
        ``ys`` may stack several points of each problem (``(n', B, ny)``, ``n'`` a multiple of ``n``).
        """
        op = self.op
        if not op.mD:
            return ys
        n, B = ys.shape[:2]
        H, S, A = op.H, op.S, op.A
        y = ys * self.D1
        yB = y[..., : op.nB].reshape(n, B, op.mD, H, S, A)
        yD = y[..., op.nB: op.nB + op.mD]
        mass = yB.sum(-1, keepdim=True)
        pi = torch.where(mass > 0, yB / mass.clamp_min(1e-300), torch.full_like(yB, 1.0 / A))
        occ = occupancy(self.dyn, yD.unsqueeze(-1) * self.fs.demo_initial.to(y.dtype), pi)
        out = y.clone()
        out[..., : op.nB] = occ.reshape(n, B, op.nB)
        return out / self.D1

    def kkt(self, xs: Tensor, Kxs: Tensor, ys: Tensor, KTy: Tensor, omega: Tensor):
        """KKT error, dual bound, primal residual norm and gap, each ``(n, B)``."""
        pres = torch.linalg.vector_norm((Kxs - self.qs).clamp_min(0), dim=-1)
        db = self.dual_bound(ys, KTy)
        gap = ((self.cs * xs).sum(-1) - db).abs()
        return _kkt_error(pres, gap, omega), db, pres, gap

    def step(self, x: Tensor, Kx: Tensor, y: Tensor, tau: Tensor,
             sigma: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """One PDHG step: ``x+ = proj(x - tau (c + K^T y))``, ``y+ = max(0, y + sigma (2 K x+ - K x - q))``.

        Returns ``(x+, K x+, y+, K x+ - K x)``.  Fused to few operations, each one pass over a vector (on a
        small problem every operation costs its dispatch more than its arithmetic).  The objective is zero on
        the value variables and ``q`` on the Bellman rows: on long vectors (:data:`LONG_ROWS`) each is
        applied to its non-zero part alone (the same values; on short ones the whole vector, one operation).
        """
        g = self.KTt(y)
        if int(g.shape[-1]) >= LONG_ROWS:
            g[..., : self.op.k] += self.cs[..., : self.op.k]
        else:
            g.add_(self.cs)
        x_new = torch.addcmul(x, g, tau, value=-1.0).clamp_(min=self.lo_s, max=self.hi_s)
        Kx_new = self.Kt(x_new)
        dK = Kx_new - Kx
        e = torch.add(Kx_new, dK)
        if int(e.shape[-1]) >= LONG_ROWS:
            e[..., self.op.nB:] -= self.qs[..., self.op.nB:]
        else:
            e.sub_(self.qs)
        return x_new, Kx_new, torch.addcmul(y, e, sigma).clamp_(min=0), dK


def _csr_apply(mat: Tensor, v: Tensor, rows: int) -> Tensor:
    """A block-diagonal ``(n B rows, n B cols)`` CSR matrix applied to ``v (n, B, cols)`` -> ``(n, B, rows)``.

    One sparse matrix-vector product over the flattened ``v``: on the CPU it is about 1.7x faster than
    a sparse-dense product with ``n`` columns, and its output needs no transpose.
    """
    n, B = v.shape[:2]
    return torch.mv(mat, v.reshape(-1)).reshape(n, B, rows)


def _repeat_blocks(mat: Tensor, n: int) -> Tensor:
    """The block-diagonal CSR matrix of ``n`` copies of ``mat`` (index dtype kept)."""
    crow, col, val = mat.crow_indices(), mat.col_indices(), mat.values()
    nnz, (r, c) = int(val.shape[0]), mat.shape
    shifts = torch.arange(n, device=crow.device, dtype=crow.dtype)
    new_crow = torch.cat([(crow[:-1].unsqueeze(0) + shifts.unsqueeze(1) * nnz).reshape(-1),
                          crow.new_tensor([n * nnz])])
    new_col = (col.unsqueeze(0) + shifts.unsqueeze(1).to(col.dtype) * c).reshape(-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "sparse CSR support is in beta"
        return torch.sparse_csr_tensor(new_crow, new_col, val.repeat(n), (n * r, n * c), device=val.device,
                                       check_invariants=False)


def _explicit_operator(fs: FeasibleSet, D1: Tensor, D2: Tensor,
                       dense_pc: bool = False) -> tuple[tuple[Tensor, Tensor], Tensor | None]:
    """``K~ = D1 K D2`` and its transpose as block-diagonal CSR matrices over the batch (int32 indices), and,
    with ``dense_pc``, the policy comparisons' rows ``(B, mP, k)`` apart (dense, their entries left out of
    the CSR matrices: :func:`_dense_comparisons`).

    ``K`` is the exact LP's constraint matrix (built by :mod:`robrel_torch.solvers.lp`, with the same
    rows and columns as :class:`LPOperator`), once, on the CPU: for a single set directly; for a batch
    the rows its audits share (Bellman and demonstration rows) from the first audit's and the comparison
    rows of all of them at once (:func:`_batch_operator`).
    """
    import scipy.sparse as sps

    B = D1.shape[1]
    if B > 1 and B * fs.n_constraints * fs.space.dim <= BATCH_BUILD_ENTRIES:
        K = _batch_operator(fs, D1, D2)
    else:
        blocks = [_scaled_block(fs, b, D1, D2) for b in range(B)]
        K = sps.block_diag(blocks, format="csr") if B > 1 else blocks[0]
    pc = None
    if dense_pc:
        K, pc = _split_comparisons(K, B, D1.shape[-1], D2.shape[-1], fs.n_policy_comparisons, fs.space.dim)
        pc = torch.from_numpy(pc).to(D1.device, D1.dtype)

    def to_torch(m) -> Tensor:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "sparse CSR support is in beta"
            return torch.sparse_csr_tensor(torch.from_numpy(m.indptr.astype(np.int32)),
                                           torch.from_numpy(m.indices.astype(np.int32)),
                                           torch.from_numpy(m.data).to(D1.dtype), m.shape,
                                           device=D1.device, check_invariants=False)
    return (to_torch(K), to_torch(K.T.tocsr())), pc


#: A batch's explicit operator is built at once (:func:`_batch_operator`) while its dense comparison rows
#: (audits x constraints x reward parameters) stay below this many entries; above, audit by audit.
BATCH_BUILD_ENTRIES = 1 << 22


def _batch_operator(fs: FeasibleSet, D1: Tensor, D2: Tensor):
    """The scaled block-diagonal ``K~`` of a batch (scipy CSR).  The audits of a batch share their
    demonstrations, so the Bellman and demonstration rows are the first audit's LP rows (scaled per audit);
    the comparison rows of every audit come from :meth:`FeasibleSet.comparison_rows` in the batch's padded
    layout (a padding row is zero)."""
    import scipy.sparse as sps

    from .lp import _build as lp_matrix

    B, ny, nx = D1.shape[1], D1.shape[-1], D2.shape[-1]
    d1, d2 = D1[0].cpu().double().numpy(), D2[0].cpu().double().numpy()  # (B, ny), (B, nx)
    shared = ny - fs.n_trajectory_comparisons - fs.n_policy_comparisons  # Bellman and demonstration rows
    A = lp_matrix(fs[0]).A.tocoo()
    keep = A.row < shared
    r0, c0, v0 = A.row[keep], A.col[keep], A.data[keep]
    rows = fs.comparison_rows()[0].cpu().double().numpy()  # (B, nL, k)
    b1, j, col = np.nonzero(rows)
    b0 = np.repeat(np.arange(B), r0.size)
    r_all = np.concatenate([np.tile(r0, B), shared + j])
    c_all = np.concatenate([np.tile(c0, B), col])
    b_all = np.concatenate([b0, b1])
    v_all = np.concatenate([np.tile(v0, B), rows[b1, j, col]]) * d1[b_all, r_all] * d2[b_all, c_all]
    return sps.csr_matrix((v_all, (b_all * ny + r_all, b_all * nx + c_all)), shape=(B * ny, B * nx))


def _split_comparisons(K, B: int, ny: int, nx: int, mP: int, k: int):
    """``K`` (scipy CSR, ``B`` blocks of ``ny x nx``) without the entries of each block's last ``mP`` rows (the
    policy comparisons, over the ``k`` reward columns), and those rows as a dense ``(B, mP, k)`` array."""
    import scipy.sparse as sps

    coo = K.tocoo()
    local = coo.row % ny
    out = local >= ny - mP
    b = coo.row[out] // ny
    pc = np.zeros((B, mP, k))
    pc[b, local[out] - (ny - mP), coo.col[out] - b * nx] = coo.data[out]
    rest = sps.csr_matrix((coo.data[~out], (coo.row[~out], coo.col[~out])), shape=K.shape)
    return rest, pc


def _scaled_block(fs: FeasibleSet, b: int, D1: Tensor, D2: Tensor):
    """Audit ``b``'s scaled LP matrix ``D1 K D2`` ``(ny, nx)`` (scipy CSR) in the batch's row layout."""
    import scipy.sparse as sps

    from .lp import _build as lp_matrix

    ny, nx = D1.shape[-1], D2.shape[-1]
    d1, d2 = D1[0, b].cpu().double().numpy(), D2[0, b].cpu().double().numpy()
    one = fs if fs.batch_shape == () else fs[b]
    A = lp_matrix(one).A.tocoo()
    # an element of a batch has no padding rows: its policy comparisons move past the padded trajectory ones
    first_pc = ny - one.n_policy_comparisons - (fs.n_policy_comparisons - one.n_policy_comparisons)
    row = np.where(A.row >= A.shape[0] - one.n_policy_comparisons,
                   A.row - (A.shape[0] - one.n_policy_comparisons) + first_pc, A.row)
    return sps.csr_matrix((A.data * d1[row] * d2[A.col], (row, A.col)), shape=(ny, nx))


#: Rows (primal or dual vectors of one problem) from this many entries are long: they leave the core's cache,
#: so every pass over them is memory traffic and :meth:`_ScaledLP.step`, :func:`_square_norm` and :func:`_row_dot`
#: trade an extra operation for a shorter pass (5-11% of the sparse (500, 4, 30) iteration); on short rows the
#: operation's dispatch costs more than the pass (done on every row, the slices cost 12% of the (30, 4, 8) iteration).
LONG_ROWS = 1 << 15

#: The policy comparisons' rows leave the explicit operator for a dense block (:func:`_explicit_operator`) from
#: this many entries (audits x comparisons x reward parameters): their rows are dense (occupancy differences),
#: read as 8-byte entries by a dense product instead of CSR's 12 (value and column index).
DENSE_COMPARISONS_FROM = 1 << 19


def _dense_comparisons(fs: FeasibleSet) -> bool:
    B = fs.batch_shape[0] if fs.batch_shape else 1
    return fs.n_policy_comparisons > 0 and B * fs.n_policy_comparisons * fs.space.dim >= DENSE_COMPARISONS_FROM


def _kkt_error(pres: Tensor, gap: Tensor, omega: Tensor) -> Tensor:
    """KKT error in the primal weight ``omega (n, B, 1)``: ``sqrt(omega ||res||^2 + gap^2)``."""
    return torch.sqrt(omega.squeeze(-1) * pres ** 2 + gap ** 2)


def _safe_inv_sqrt(v: Tensor) -> Tensor:
    return torch.where(v > 0, v.clamp_min(1e-300).rsqrt(), torch.ones_like(v))


def _precondition(fs: FeasibleSet, dyn, dt: torch.dtype, ruiz_iterations: int) -> tuple[Tensor, Tensor]:
    """Row and column scalings ``D1 (1, B, ny)``, ``D2 (1, B, nx)``: Ruiz (l2) passes, then Pock-Chambolle."""
    op_abs = LPOperator(fs, dyn, "abs", dt)
    op_sq = LPOperator(fs, dyn, "sq", dt) if ruiz_iterations else None
    B, dev = op_abs.B, op_abs.device
    D1 = torch.ones(1, B, op_abs.ny, dtype=dt, device=dev)
    D2 = torch.ones(1, B, op_abs.nx, dtype=dt, device=dev)
    for _ in range(ruiz_iterations):
        rows = D1 ** 2 * op_sq.forward(D2 ** 2)  # squared row norms of D1 K D2
        D1 = D1 * _safe_inv_sqrt(rows.sqrt())
        cols = D2 ** 2 * op_sq.transpose(D1 ** 2)
        D2 = D2 * _safe_inv_sqrt(cols.sqrt())
    rows = D1 * op_abs.forward(D2)
    D1 = D1 * _safe_inv_sqrt(rows)
    cols = D2 * op_abs.transpose(D1)
    return D1, D2 * _safe_inv_sqrt(cols)


def _unscaled(fs: FeasibleSet, c: Tensor, senses: tuple[str, ...], dyn, dt: torch.dtype):
    """The LP before scaling: operator, objective ``(n, B, nx)``, right-hand side ``(1, B, ny)``, box ``(nx,)`` x2."""
    sp = fs.space
    dev = sp.device
    H, S, A = sp.shape
    B = fs.batch_shape[0] if fs.batch_shape else 1
    n = len(senses)
    c = check_objective(fs, c, dt).expand(B, H, S, A)
    op = LPOperator(fs, dyn, "signed", dt)
    mD = op.mD
    sign = torch.tensor([1.0 if s == "min" else -1.0 for s in senses], dtype=dt, device=dev).view(n, 1, 1)
    c_th = sp.to(dtype=dt).pullback(c)  # (B, k)
    cvec = torch.cat([c_th, c_th.new_zeros(B, op.nV)], -1).unsqueeze(0) * sign  # (n, B, nx)
    q_parts = [torch.zeros(B, op.nB, dtype=dt, device=dev), fs.demo_t.to(dt).expand(B, mD)]
    q_parts += [fs.tc_t.to(dt).reshape(B, -1), fs.pc_t.to(dt).reshape(B, -1)]
    q = torch.cat(q_parts, -1).unsqueeze(0)  # (1, B, ny)
    vlo, vhi = value_box(fs, dt)
    vlo, vhi = vlo.view(1, H, 1).expand(mD, H, S), vhi.view(1, H, 1).expand(mD, H, S)
    if op.rsign is not None:  # a bad demonstration's values are those of -r: the box negated
        bad = (op.rsign.view(mD, 1, 1) < 0).expand(mD, H, S)
        vlo, vhi = torch.where(bad, -vhi, vlo), torch.where(bad, -vlo, vhi)
    xlo = torch.cat([sp.lower.to(dt), vlo.reshape(-1)])  # (nx,)
    xhi = torch.cat([sp.upper.to(dt), vhi.reshape(-1)])
    return op, cvec, q, xlo, xhi


def _build(fs: FeasibleSet, c: Tensor, senses: tuple[str, ...], cfg: PDHGConfig) -> _ScaledLP:
    """Operators, objective ``(n, B, nx)``, right-hand side ``(1, B, ny)``, boxes and their scaling."""
    dt = cfg.dtype or fs.space.dtype
    B = fs.batch_shape[0] if fs.batch_shape else 1
    dyn = (fs if cfg.sparse is None else fs.with_dynamics(cfg.sparse)).demo_dynamics.to(dtype=dt)
    op, cvec, q, xlo, xhi = _unscaled(fs, c, senses, dyn, dt)
    D1, D2 = _precondition(fs, dyn, dt, cfg.ruiz_iterations)
    comp_t = torch.cat([fs.tc_t.to(dt).reshape(B, -1), fs.pc_t.to(dt).reshape(B, -1)], -1)
    mat, pc = _explicit_operator(fs, D1, D2, _dense_comparisons(fs)) if _use_explicit(fs, dyn, cfg.operator) \
        else (None, None)
    return _ScaledLP(fs=fs, op=op, dyn=dyn, D1=D1, D2=D2, cvec=cvec, cs=cvec * D2, qs=q * D1,
                     lo_s=xlo / D2, hi_s=xhi / D2, comp_t=comp_t, mat=mat, pc=pc)


#: ``operator="auto"``: the explicit scaled CSR ``K~`` up to this many non-zeros over the batch (two
#: matrices of 12 bytes a non-zero: about 100 MB), the matrix-free passes above.
EXPLICIT_NONZEROS = 4_000_000


def _use_explicit(fs: FeasibleSet, dyn, operator: str) -> bool:
    """``operator="auto"``: explicit unless the transitions are dense and wide (stored dense with at least
    :data:`~robrel_torch.model.sparse_dynamics.SPARSE_MIN_STATES` states: there the batched dense products
    read 8 bytes an entry against CSR's 12, measured 1.4x faster at (100, 5, 20) dense) or too many non-zeros.
    Per iteration, explicit vs matrix-free: 2.2x faster at (50, 4, 10) with 5 successors, 1.4x with dense
    transitions, 1.4x at (100, 5, 20) and 1.3x at (200, 5, 20) sparse."""
    if operator != "auto":
        return operator == "explicit"
    wide_dense = (fs.n_demonstrations > 0 and not isinstance(dyn, SparseTransitions)
                  and fs.space.shape[1] >= SPARSE_MIN_STATES)
    return not wide_dense and _nonzeros(fs) <= EXPLICIT_NONZEROS


def _nonzeros(fs: FeasibleSet) -> int:
    """Non-zeros of the LP matrices of every problem of the batch (:func:`~robrel_torch.solvers.lp.lp_nonzeros`)."""
    from .lp import lp_nonzeros

    if fs.batch_shape == ():
        return lp_nonzeros(fs)
    return sum(lp_nonzeros(fs[b]) for b in range(fs.batch_shape[0]))


def _certificate(fs: FeasibleSet, c: Tensor, senses: tuple[str, ...], y: Tensor) -> Tensor:
    """``(n, B)`` weak-duality bounds of the original dual points ``y (n, B, ny)`` in the feasible set's
    dtype: a run in a lower precision keeps a certificate in the set's (float64 by default)."""
    dt = fs.space.dtype
    op, cvec, q, xlo, xhi = _unscaled(fs, c, senses, fs.demo_dynamics, dt)
    y = y.to(dt)
    return -(q * y).sum(-1) + box_min(cvec + op.transpose(y), xlo, xhi)


#: Power iterations of :func:`_step_size`.
STEP_NORM_ITERATIONS = 30


def _step_size(lp: _ScaledLP) -> Tensor:
    """``0.95 / ||K~||_2`` per problem ``(1, B, 1)``: :data:`STEP_NORM_ITERATIONS` power iterations on ``K~^T K~`` from
    the all-ones vector, checked against ``||K~ g||`` for the unit :func:`~robrel_torch.solvers.shared.generic_start`
    ``g`` (a lower bound on ``||K~||``: one more product).

    A problem whose estimate falls below that bound started (nearly) in the null space of ``K~``: a tabular set with
    trajectory comparisons alone has every row summing to zero (``H`` entries ``+1``, ``H`` entries ``-1``), so after
    a symmetric scaling ``K~ 1 = 0``, the estimate was 0 and the step ``9.5e11``. Such a problem gets the power
    iteration from ``g`` instead; every other keeps the ones-start estimate, and so its iterations."""
    _, B = lp.shape
    nx = lp.op.nx
    ones = torch.ones(1, B, nx, dtype=lp.cs.dtype, device=lp.cs.device)
    if not lp.op.ny:
        return 0.95 * ones[..., :1]

    def normal(u: Tensor) -> Tensor:
        return lp.KTt(lp.Kt(u))

    norm = power_iteration(normal, ones, STEP_NORM_ITERATIONS)
    g = generic_start(nx, lp.cs.dtype, lp.cs.device).expand(1, B, nx).contiguous()
    fooled = norm < torch.linalg.vector_norm(lp.Kt(g), dim=-1, keepdim=True)
    if bool(fooled.any()):
        norm = torch.where(fooled, power_iteration(normal, g, STEP_NORM_ITERATIONS), norm)
    return 0.95 / norm.clamp_min(1e-12)


def _initial_primal_weight(lp: _ScaledLP, choice: str | float) -> Tensor:
    """``omega (n, B, 1)``: ``"box"`` ``||c~|| / ||hi~ - lo~||``, ``"rhs"`` ``||c~|| / ||q~||``, or a number."""
    cn = torch.linalg.vector_norm(lp.cs, dim=-1, keepdim=True)
    if choice == "rhs":
        qn = torch.linalg.vector_norm(lp.qs, dim=-1, keepdim=True).expand_as(cn)
        return torch.where((cn > 1e-10) & (qn > 1e-10), cn / qn.clamp_min(1e-300), torch.ones_like(cn))
    if choice == "box":
        bn = torch.linalg.vector_norm(lp.hi_s - lp.lo_s, dim=-1, keepdim=True).expand_as(cn)
        return torch.where((cn > 1e-10) & (bn > 1e-10), cn / bn.clamp_min(1e-300), torch.ones_like(cn))
    return torch.full_like(cn, float(choice))


# ---------------------------------------------------------------------------------------- candidates
class _Candidates:
    """Per problem ``(n, B)``: the best dual bound (and its dual point) and the primal candidate of best score.

    A candidate's score is ``max(|value - best dual bound| / (tol H), violation / (feasibility_tol H))``;
    a problem whose best score is ``<= 1`` has met the stopping rule and is frozen (``done``).
    """

    def __init__(self, lp: _ScaledLP, x0: Tensor, cfg: PDHGConfig) -> None:
        n, B = lp.shape
        dt, dev = x0.dtype, x0.device
        unit = lp.fs.space.tolerance_unit()
        self.lp = lp
        self.db = torch.full((n, B), -float("inf"), dtype=dt, device=dev)
        self.y = torch.zeros(n, B, lp.op.ny, dtype=dt, device=dev)
        self.theta = lp.theta(x0).clone()
        self.score = torch.full((n, B), float("inf"), dtype=dt, device=dev)
        self.viol = torch.full((n, B), float("inf"), dtype=dt, device=dev)
        self.done = torch.zeros(n, B, dtype=torch.bool, device=dev)
        self.done_at = torch.zeros(n, B, dtype=torch.int64, device=dev)
        self.tol_gap, self.tol_feas = cfg.tol * unit, cfg.feasibility_tol * unit
        self.dual_repair = cfg.dual_repair and lp.op.mD > 0

    def select(self, local: Tensor, lp: _ScaledLP) -> "_Candidates":
        """The audits ``local (b,)`` only (``lp``: their scaled LP)."""
        out = columns(self, local, ("db", "y", "theta", "score", "viol", "done", "done_at"))
        out.lp = lp
        return out

    def offer_dual(self, db: Tensor, ys: Tensor) -> None:
        """Keep the scaled dual point ``ys`` where its bound ``db`` is the best so far."""
        better = (db > self.db) & ~self.done
        self.db = torch.where(better, db, self.db)
        self.y = torch.where(better.unsqueeze(-1), ys, self.y)

    def offer_repaired(self, *ys: Tensor) -> None:
        """Offer the flow-conserving repair of each scaled dual point ``ys (n, B, ny)`` in turn
        (:meth:`_ScaledLP.flow_repair`, a valid dual point too); the repairs are computed together."""
        yr = self.lp.flow_repair(torch.cat(ys))
        db = self.lp.dual_bound(yr, self.lp.KTt(yr))
        for d, y in zip(db.chunk(len(ys)), yr.chunk(len(ys))):
            self.offer_dual(d, y)

    def offer_primal(self, *xs: Tensor, mask: Tensor | None = None) -> None:
        """Offer each scaled primal iterate ``xs (n, B, nx)`` in turn: keep it where its score (gap and exact
        violation) is the best so far (and ``mask``).  The violations are computed together (one backward
        induction for all)."""
        theta = self.lp.theta(torch.cat(xs))
        viol = self.lp.exact_violation(theta)
        score = torch.maximum((self.lp.value(theta) - self.db.repeat(len(xs), 1)).abs() / self.tol_gap,
                              viol / self.tol_feas)
        for th, v, sc in zip(theta.chunk(len(xs)), viol.chunk(len(xs)), score.chunk(len(xs))):
            take = (sc < self.score) & ~self.done
            if mask is not None:
                take = take & mask
            self.score = torch.where(take, sc, self.score)
            self.theta = torch.where(take.unsqueeze(-1), th, self.theta)
            self.viol = torch.where(take, v, self.viol)

    def freeze_converged(self, done_at: Tensor) -> bool:
        """Freeze the problems that met the stopping rule (``done_at (n, B)``: the iterations each has run,
        its own polishing included); ``True`` when all have."""
        new = (self.score <= 1.0) & ~self.done
        self.done_at = torch.where(new, done_at, self.done_at)
        self.done = self.done | new
        return bool(self.done.all())


@dataclass(eq=False)
class _Run:
    """What a scheme iterates on, replaced as audits are frozen (:meth:`compact`): the scaled LP of the
    active audits, their candidates, the scheme's state (``(n, b, ...)``), the Halpern step ``eta``, the
    polisher, and the full batch's :class:`~robrel_torch.solvers.pdhg_members.Outcome`."""

    lp: _ScaledLP
    best: _Candidates
    st: object
    out: Outcome
    eta: Tensor | None = None
    polish: "_Polisher | None" = None

    def spent(self) -> Tensor:
        """Each active problem's polishing iterations ``(n, b)`` (int64)."""
        if self.polish is None:
            return torch.zeros_like(self.best.done_at)
        return self.polish.spent

    def compact(self, it: int) -> None:
        """Freeze the audits whose every sense met the stopping rule; keep the others, their arithmetic unchanged."""
        finished = self.best.done.all(0)
        if not bool(finished.any()) or bool(finished.all()):
            return
        self.out.write(self.lp, self.best, finished, it + self.spent())
        local = self.out.members.keep(~finished)
        self.lp = self.lp.select(local)
        self.best = self.best.select(local, self.lp)
        self.st = columns(self.st, local, tuple(f.name for f in dataclasses.fields(self.st)))
        if self.eta is not None:
            self.eta = self.eta[:, local]
        if self.polish is not None:
            self.polish = columns(self.polish, local, ("last", "spent"))

    def finish(self, it: int) -> None:
        """Write the results of the audits still active after ``it`` iterations."""
        self.out.write(self.lp, self.best, torch.ones(self.lp.shape[1], dtype=torch.bool, device=self.lp.cs.device),
                       it + self.spent())


class _Checks:
    """What happens at every check: freeze converged problems, report progress, apply the time limit."""

    def __init__(self, run: _Run, senses: tuple[str, ...], cfg: PDHGConfig, callback: ProgressCallback | None,
                 t0: float) -> None:
        self.run, self.senses, self.cfg, self.callback, self.t0 = run, senses, cfg, callback, t0
        self.batch_shape = tuple(run.lp.fs.batch_shape)

    def __call__(self, it: int, total: int) -> Status | None:
        """The stopping status after ``it`` iterations (``total`` with polishing), or ``None`` to go on."""
        all_done = self.run.best.freeze_converged(it + self.run.spent())
        stop = bool(self.callback(self._progress(total))) if self.callback is not None else False
        if all_done:
            return Status.CONVERGED
        if stop:
            return Status.STOPPED
        if self.cfg.time_limit is not None and time.perf_counter() - self.t0 > self.cfg.time_limit:
            return Status.TIME_LIMIT
        return None

    def _progress(self, it: int) -> SolverProgress:
        """The full batch's progress: the active audits' candidates, the frozen ones' results."""
        lp, best, out = self.run.lp, self.run.best, self.run.out
        n, _ = lp.shape
        lead = (n,) + self.batch_shape
        sign = torch.tensor([1.0 if s == "min" else -1.0 for s in self.senses],
                            dtype=best.db.dtype, device=best.db.device).view(n, 1)
        theta = out.fill(out.theta, best.theta)
        return SolverProgress(method="pdhg", senses=self.senses, iteration=it, max_iterations=self.cfg.iterations,
                              value=(sign * out.fill(out.value, lp.value(best.theta))).reshape(lead),
                              dual_bound=(sign * out.fill(out.db, best.db)).reshape(lead),
                              violation=out.fill(out.viol, best.viol).reshape(lead),
                              theta=theta.reshape(*lead, lp.op.k),
                              seconds=time.perf_counter() - self.t0)


# ---------------------------------------------------------------------------------------- averaged scheme
@dataclass(eq=False)
class _AverageState:
    """Iterates of the restarted averaged scheme, each ``(n, B, ...)``.

    ``x_sum``, ``y_sum``: (step-weighted) sums of the iterates since the last restart, ``cnt`` their
    total weight; ``x_last``, ``y_last``: the last restart point; ``kkt_last``, ``kkt_prev``: the KKT
    errors at the last restart and the previous check; ``since``: iterations since the restart;
    ``omega (n, B, 1)`` the primal weight; ``eta`` the step (``(n, B, 1)`` adaptive, ``(1, B, 1)`` constant).
    """

    x: Tensor
    Kx: Tensor
    y: Tensor
    x_sum: Tensor
    y_sum: Tensor
    cnt: Tensor
    x_last: Tensor
    y_last: Tensor
    kkt_last: Tensor
    kkt_prev: Tensor
    since: Tensor
    omega: Tensor
    eta: Tensor

    @classmethod
    def start(cls, x: Tensor, Kx: Tensor, y: Tensor, omega: Tensor, eta: Tensor) -> "_AverageState":
        n, B = x.shape[:2]
        inf = torch.full((n, B), float("inf"), dtype=x.dtype, device=x.device)
        return cls(x=x, Kx=Kx, y=y, x_sum=torch.zeros_like(x), y_sum=torch.zeros_like(y),
                   cnt=torch.zeros(n, B, 1, dtype=x.dtype, device=x.device), x_last=x.clone(), y_last=y.clone(),
                   kkt_last=inf, kkt_prev=inf.clone(), since=torch.zeros(n, B, dtype=x.dtype, device=x.device),
                   omega=omega, eta=eta)


def _adaptive_steps(lp: _ScaledLP, st: _AverageState, steps: int, it: int) -> None:
    """PDLP's adaptive step: a step is accepted where ``eta <= ||dz||^2_omega / (2 |dy^T K dx|)``, per problem.

    On the CPU a step accepted by every problem skips the masked updates (one host check per step;
    on an accelerator the masks always run, so the iteration never waits for the host).
    """
    on_host = st.x.device.type == "cpu"
    half_w, half_inv_w = 0.5 * st.omega.squeeze(-1), 0.5 / st.omega.squeeze(-1)  # omega moves only at restarts
    for j in range(steps):
        x_new, Kx_new, y_new, dK = lp.step(st.x, st.Kx, st.y, st.eta / st.omega, st.eta * st.omega)
        dx, dy = x_new - st.x, y_new - st.y
        limit = _step_limit(dx, dy, dK, half_w, half_inv_w)
        kth = it + j + 1
        acc = st.eta <= limit
        if on_host and bool(acc.all()):
            st.x, st.Kx, st.y = x_new, Kx_new, y_new
            w = st.eta
        else:
            w = st.eta * acc  # the step weighs the average (0 for a rejected step)
            st.x = torch.where(acc, x_new, st.x)
            st.Kx = torch.where(acc, Kx_new, st.Kx)
            st.y = torch.where(acc, y_new, st.y)
        st.x_sum.addcmul_(w, st.x)
        st.y_sum.addcmul_(w, st.y)
        st.cnt += w
        st.eta = torch.minimum((1 - (kth + 1) ** -0.3) * limit, (1 + (kth + 1) ** -0.6) * st.eta)


def _step_limit(dx: Tensor, dy: Tensor, dK: Tensor, half_w: Tensor, half_inv_w: Tensor) -> Tensor:
    """``(n, B, 1)``: the largest accepted step ``||dz||^2_omega / (2 |dy^T K dx|)``, ``inf`` where ``dy^T K dx = 0``,
    from ``half_w = omega / 2`` and ``half_inv_w = 1 / (2 omega)``, each ``(n, B)`` (``0 / 0`` too: the step
    moved nothing, and any step is accepted)."""
    num = torch.addcmul(half_w * _square_norm(dx), half_inv_w, _square_norm(dy))
    limit = num.div_(_row_dot(dK, dy).abs_())
    return limit.nan_to_num_(nan=math.inf, posinf=math.inf).unsqueeze(-1)


#: At most this many rows for :func:`_row_dot`'s one BLAS ``dot`` a row (a batch of many problems keeps one
#: ``vecdot``).
ROW_DOT_ROWS = 8


def _square_norm(v: Tensor) -> Tensor:
    """``(*L,)`` squared 2-norms of the rows of ``v (*L, N)``: on long rows (:data:`LONG_ROWS`) one reduction
    with no temporary (``vecdot`` writes the products and reads them back: 0.06 against 0.23 ms on two rows of
    1.4e5 float64 entries, the sparse (500, 4, 30) dual vectors), on short ones ``vecdot`` (one operation)."""
    if int(v.shape[-1]) < LONG_ROWS:
        return torch.linalg.vecdot(v, v)
    return torch.linalg.vector_norm(v, dim=-1).square()


def _row_dot(a: Tensor, b: Tensor) -> Tensor:
    """``(*L,)`` dot products of the rows of ``a`` and ``b``, each ``(*L, N)``: on long rows of a few problems on
    the CPU one BLAS ``dot`` a row, each vector read once (0.19 against 0.35 ms for ``vecdot`` there)."""
    lead, N = a.shape[:-1], int(a.shape[-1])
    if N < LONG_ROWS or math.prod(lead) > ROW_DOT_ROWS or a.device.type != "cpu":
        return torch.linalg.vecdot(a, b)
    rows = zip(a.reshape(-1, N), b.reshape(-1, N))
    return torch.stack([torch.dot(x, y) for x, y in rows]).reshape(lead)


def _constant_steps(lp: _ScaledLP, st: _AverageState, steps: int) -> None:
    tau, sigma = st.eta / st.omega, st.eta * st.omega
    for _ in range(steps):
        st.x, st.Kx, st.y, _ = lp.step(st.x, st.Kx, st.y, tau, sigma)
        st.x_sum += st.x
        st.y_sum += st.y
    st.cnt += steps


@dataclass(eq=False)
class _AverageCandidates:
    """The check's two restart candidates: the averaged point and the KKT errors of both, ``(n, B)``."""

    x_avg: Tensor
    y_avg: Tensor
    kkt_c: Tensor
    kkt_a: Tensor
    pres_c: Tensor
    pres_a: Tensor
    gap_c: Tensor
    gap_a: Tensor


def _average_check(lp: _ScaledLP, st: _AverageState, best: _Candidates) -> _AverageCandidates:
    """Offer the current and the averaged iterate (dual bounds, primal candidates); their KKT errors."""
    KTy = lp.KTt(st.y)
    has = st.cnt > 0  # no accepted step since the restart: the average is the current iterate
    x_avg = torch.where(has, st.x_sum / st.cnt.clamp_min(1e-300), st.x)
    y_avg = torch.where(has, st.y_sum / st.cnt.clamp_min(1e-300), st.y)
    kkt_c, db_c, pres_c, gap_c = lp.kkt(st.x, st.Kx, st.y, KTy, st.omega)
    kkt_a, db_a, pres_a, gap_a = lp.kkt(x_avg, lp.Kt(x_avg), y_avg, lp.KTt(y_avg), st.omega)
    best.offer_dual(db_c, st.y)
    best.offer_dual(db_a, y_avg)
    if best.dual_repair:
        best.offer_repaired(st.y, y_avg)
    best.offer_primal(st.x, x_avg)
    return _AverageCandidates(x_avg, y_avg, kkt_c, kkt_a, pres_c, pres_a, gap_c, gap_a)


def _average_restart(lp: _ScaledLP, st: _AverageState, cand: _AverageCandidates, it: int,
                     smoothing: float, max_change: float | None = None) -> None:
    """cuPDLP's restarts, masked per problem, to the better candidate; the primal weight is updated there."""
    use_avg = cand.kkt_a < cand.kkt_c
    kkt_cand = torch.where(use_avg, cand.kkt_a, cand.kkt_c)
    restart = restart_due(kkt_cand, st.kkt_last, st.kkt_prev, st.since, it)
    st.kkt_prev = kkt_cand
    if not bool(restart.any()):
        return
    pres_cand = torch.where(use_avg, cand.pres_a, cand.pres_c)
    gap_cand = torch.where(use_avg, cand.gap_a, cand.gap_c)
    ua, rs = use_avg.unsqueeze(-1), restart.unsqueeze(-1)
    xc = torch.where(ua, cand.x_avg, st.x)
    yc = torch.where(ua, cand.y_avg, st.y)
    dx = torch.linalg.vector_norm(xc - st.x_last, dim=-1, keepdim=True)
    dy = torch.linalg.vector_norm(yc - st.y_last, dim=-1, keepdim=True)
    st.omega = update_primal_weight(st.omega, dx, dy, rs, smoothing, max_change)
    # the KKT error weighs the residual by omega: re-measure the restart point (and the previous
    # candidate) in the new weight, or a growing omega blocks every later restart
    st.kkt_prev = _kkt_error(pres_cand, gap_cand, st.omega)
    st.x = torch.where(rs, xc, st.x)
    st.y = torch.where(rs, yc, st.y)
    st.x_last = torch.where(rs, xc, st.x_last)
    st.y_last = torch.where(rs, yc, st.y_last)
    st.kkt_last = torch.where(restart, st.kkt_prev, st.kkt_last)
    st.since = torch.where(restart, torch.zeros_like(st.since), st.since)
    st.Kx = lp.Kt(st.x)
    st.x_sum = torch.where(rs, torch.zeros_like(st.x_sum), st.x_sum)
    st.y_sum = torch.where(rs, torch.zeros_like(st.y_sum), st.y_sum)
    st.cnt = torch.where(rs, torch.zeros_like(st.cnt), st.cnt)


#: Feasibility polishing starts when a candidate's gap is below this fraction of ``tol * H`` ...
POLISH_GAP = 0.2
#: ... with a budget of this fraction of the iterations so far (at least one check's worth), at most
#: once each time the iteration count doubles.
POLISH_SHARE = 1 / 8


@dataclass(eq=False)
class _Polisher:
    """Feasibility polishing (after PDLP's), per problem: where the gap is small but the primal candidate is not
    yet feasible, run PDHG on the zero-objective LP from the averaged iterate, offering its iterates as
    primal candidates to those problems until each one's candidate is feasible.

    ``last (n, B)``: the iteration of each problem's last polish; ``spent (n, B)``: its polishing iterations
    (int64); ``total``: the polishing iterations run (the batch's).
    """

    last: Tensor
    spent: Tensor
    total: int = 0

    @classmethod
    def start(cls, n: int, B: int, device: torch.device | str) -> "_Polisher":
        zeros = torch.zeros(n, B, dtype=torch.int64, device=device)
        return cls(last=zeros, spent=zeros.clone())

    def __call__(self, lp: _ScaledLP, st: _AverageState, cand: _AverageCandidates, best: _Candidates,
                 it: int, check_every: int) -> None:
        small_gap = torch.minimum(cand.gap_c, cand.gap_a) <= POLISH_GAP * best.tol_gap
        active = (it >= 2 * self.last) & small_gap & (best.viol > best.tol_feas) & ~best.done
        if not bool(active.any()):
            return
        self.last = torch.where(active, it, self.last)
        cols = active.any(0).nonzero().reshape(-1)  # polish only the audits that need it
        whole = int(cols.numel()) == active.shape[1]
        lp_c = lp if whole else lp.select(cols)
        best_c = best if whole else best.select(cols, lp_c)
        x0 = cand.x_avg[:, cols]
        lp0 = dataclasses.replace(lp_c, cs=torch.zeros_like(lp_c.cs))
        ps = _AverageState.start(x0, lp_c.Kt(x0), torch.zeros_like(st.y[:, cols]), st.omega[:, cols],
                                 st.eta[:, cols].clone())
        self._run(lp0, ps, best_c, active[:, cols], cols, it, check_every)
        if not whole:
            best.score = best.score.index_copy(1, cols, best_c.score)
            best.theta = best.theta.index_copy(1, cols, best_c.theta)
            best.viol = best.viol.index_copy(1, cols, best_c.viol)

    def _run(self, lp0: _ScaledLP, ps: _AverageState, best: _Candidates, active: Tensor, cols: Tensor, it: int,
             check_every: int) -> None:
        """The polishing iterations on the audits ``cols`` (``best``, ``active``: theirs)."""
        for k in range(max(1, int(it * POLISH_SHARE) // check_every)):
            _adaptive_steps(lp0, ps, check_every, k * check_every)
            self.total += check_every
            self.spent[:, cols] += check_every * active
            best.offer_primal(ps.x, ps.x_sum / ps.cnt.clamp_min(1e-300), mask=active)
            active = active & (best.viol > best.tol_feas) & ~best.done
            if not bool(active.any()):
                return


def _average_scheme(run: _Run, cfg: PDHGConfig, check: _Checks) -> tuple[Status, int]:
    """Restarted averaged PDHG (PDLP / cuPDLP); returns the stopping status and the iterations run
    (feasibility polishing's included).  Audits that converged leave the batch at the check (:meth:`_Run.compact`)."""
    it = 0
    if cfg.polish and cfg.step == "adaptive":
        run.polish = _Polisher.start(*run.lp.shape, run.lp.cs.device)
    while it < cfg.iterations:
        lp, st, best = run.lp, run.st, run.best
        steps = min(cfg.check_every, cfg.iterations - it)
        if cfg.step == "adaptive":
            _adaptive_steps(lp, st, steps, it)
        else:
            _constant_steps(lp, st, steps)
        it += steps
        st.since += steps
        cand = _average_check(lp, st, best)
        if run.polish is not None:
            run.polish(lp, st, cand, best, it, cfg.check_every)
        total = it + (run.polish.total if run.polish is not None else 0)
        stop = check(it, total)  # the progress counts polishing too
        if stop is not None:
            run.finish(it)
            return stop, total
        _average_restart(lp, st, cand, it, cfg.primal_weight_smoothing, cfg.primal_weight_max_change)
        run.compact(it)
    run.finish(it)
    return Status.MAX_ITERATIONS, it + (run.polish.total if run.polish is not None else 0)


# ---------------------------------------------------------------------------------------- Halpern scheme
@dataclass(eq=False)
class _HalpernState:
    """Iterates of the reflected Halpern scheme: ``z = (x, y)``, the anchor ``z0`` of the last restart,
    ``j (n, B, 1)`` iterations since it, the fixed-point residuals at the last restart and the previous check."""

    x: Tensor
    Kx: Tensor
    y: Tensor
    x0: Tensor
    Kx0: Tensor
    y0: Tensor
    j: Tensor
    res_last: Tensor
    res_prev: Tensor
    x_last: Tensor
    y_last: Tensor
    omega: Tensor

    @classmethod
    def start(cls, x: Tensor, Kx: Tensor, y: Tensor, omega: Tensor) -> "_HalpernState":
        n, B = x.shape[:2]
        inf = torch.full((n, B), float("inf"), dtype=x.dtype, device=x.device)
        return cls(x=x, Kx=Kx, y=y, x0=x.clone(), Kx0=Kx.clone(), y0=y.clone(),
                   j=torch.zeros(n, B, 1, dtype=x.dtype, device=x.device), res_last=inf, res_prev=inf.clone(),
                   x_last=x.clone(), y_last=y.clone(), omega=omega)


def _halpern_steps(lp: _ScaledLP, st: _HalpernState, steps: int, eta: Tensor, rho: float):
    """``z <- w ((1 + rho) T(z) - rho z) + (1 - w) z0``, ``w = (j + 1) / (j + 2)``; returns the last ``T(z)``
    ``(xh, K xh, yh)`` and the point it was applied to ``(xp, yp)``."""
    tau, sigma = eta / st.omega, eta * st.omega
    for _ in range(steps):
        xh, Kxh, yh, _ = lp.step(st.x, st.Kx, st.y, tau, sigma)
        w = (st.j + 1) / (st.j + 2)
        xp, yp = st.x, st.y
        st.x = w * ((1 + rho) * xh - rho * st.x) + (1 - w) * st.x0
        st.y = w * ((1 + rho) * yh - rho * st.y) + (1 - w) * st.y0
        st.Kx = w * ((1 + rho) * Kxh - rho * st.Kx) + (1 - w) * st.Kx0
        st.j += 1
    return xh, Kxh, yh, xp, yp


def _halpern_restart(st: _HalpernState, xh: Tensor, Kxh: Tensor, yh: Tensor, xp: Tensor, yp: Tensor,
                     it: int, smoothing: float, max_change: float | None = None) -> None:
    """Restarts on the fixed-point residual ``||z - T(z)||`` in the primal-weighted norm, to ``T(z)``."""
    om = st.omega.squeeze(-1)
    res = torch.sqrt(om * torch.linalg.vector_norm(xh - xp, dim=-1) ** 2
                     + torch.linalg.vector_norm(yh - yp, dim=-1) ** 2 / om)
    restart = restart_due(res, st.res_last, st.res_prev, st.j.squeeze(-1), it)
    st.res_prev = res
    if not bool(restart.any()):
        return
    rs = restart.unsqueeze(-1)
    dx = torch.linalg.vector_norm(xh - st.x_last, dim=-1, keepdim=True)
    dy = torch.linalg.vector_norm(yh - st.y_last, dim=-1, keepdim=True)
    st.omega = update_primal_weight(st.omega, dx, dy, rs, smoothing, max_change)
    st.x, st.y, st.Kx = torch.where(rs, xh, st.x), torch.where(rs, yh, st.y), torch.where(rs, Kxh, st.Kx)
    st.x0, st.y0, st.Kx0 = torch.where(rs, xh, st.x0), torch.where(rs, yh, st.y0), torch.where(rs, Kxh, st.Kx0)
    st.x_last, st.y_last = torch.where(rs, xh, st.x_last), torch.where(rs, yh, st.y_last)
    st.j = torch.where(rs, torch.zeros_like(st.j), st.j)
    st.res_last = torch.where(restart, res, st.res_last)
    st.res_prev = torch.where(restart, torch.full_like(res, float("inf")), st.res_prev)


def _halpern_scheme(run: _Run, cfg: PDHGConfig, check: _Checks) -> tuple[Status, int]:
    """Reflected restarted Halpern PDHG (Lu & Yang 2024, r2HPDHG; cuPDLPx), constant step ``run.eta``."""
    it = 0
    while it < cfg.iterations:
        lp, st, best = run.lp, run.st, run.best
        steps = min(cfg.check_every, cfg.iterations - it)
        xh, Kxh, yh, xp, yp = _halpern_steps(lp, st, steps, run.eta, cfg.reflection)
        it += steps
        _, db, _, _ = lp.kkt(xh, Kxh, yh, lp.KTt(yh), st.omega)  # the check's candidate is T(z)
        best.offer_dual(db, yh)
        if best.dual_repair:
            best.offer_repaired(yh)
        best.offer_primal(xh)
        stop = check(it, it)
        if stop is not None:
            run.finish(it)
            return stop, it
        _halpern_restart(st, xh, Kxh, yh, xp, yp, it, cfg.primal_weight_smoothing,
                         cfg.primal_weight_max_change)
        run.compact(it)
    run.finish(it)
    return Status.MAX_ITERATIONS, it


# ---------------------------------------------------------------------------------------- driver
def pdhg_bounds(fs: FeasibleSet, c: Tensor, config: PDHGConfig | None = None, *,
                senses: Sequence[str] = ("min", "max"),
                callback: ProgressCallback | None = None) -> tuple[BoundResult, ...]:
    """``min`` / ``max`` of ``<c, r>`` over ``fs`` (single or a batch ``(B,)``) by PDHG.

    Args:
        fs: a feasible set; a batch from :meth:`FeasibleSet.stack` is solved as one batch.
        c: ``(*batch, H, S, A)`` or ``(H, S, A)`` objective in reward space.
        config: :class:`PDHGConfig`.
        senses: the bounds to compute, solved together as one batch.
        callback: a :class:`~robrel_torch.solvers.result.SolverProgress` at every check, with the
            best candidate so far, its objective, the certified dual bound and its exact violation.

    Returns one :class:`BoundResult` per sense (``method="pdhg"``); ``dual_bound`` is a
    weak-duality bound (a lower bound on ``m`` for ``min``, an upper bound on ``M`` for ``max``)
    valid whatever the convergence; ``max_violation`` is exact (:meth:`FeasibleSet.violation`).
    """
    fs.space.require_box("pdhg_bounds")
    if fs.n_linear_feedback:
        raise InputDataError(f"pdhg_bounds: PDHG does not take linear feedback yet ({fs.n_linear_feedback} rows); "
                             "use method='lp' or 'pdsm'")
    cfg = config or PDHGConfig()
    senses = check_senses(senses)
    dt = iteration_dtype(fs, cfg.dtype)
    results = _solve(fs, c, senses, dataclasses.replace(cfg, dtype=dt), callback)
    own = fs.space.dtype
    checked = cfg.dtype is None and dt != own  # the default's float32: its float64 figures must meet the rule
    if not checked:
        return results
    miss = missing_members(results, fs.space.tolerance_unit(), cfg.tol, cfg.feasibility_tol)
    if not bool(miss.any()):
        return results
    # float32's answer missed a tolerance in float64's figures: solve those members again in float64
    if fs.batch_shape == () or bool(miss.all()):
        again = _solve(fs, c, senses, _remaining(cfg, results[0], own), callback)
        return tuple(_after(r, f) for r, f in zip(again, results))
    idx = miss.nonzero().reshape(-1)
    sub_c = c if c.dim() == 3 else c[idx]
    again = _solve(fs.take(idx), sub_c, senses, _remaining(cfg, results[0], own), callback)
    return tuple(_spliced(f, r, idx) for f, r in zip(results, again))


def _remaining(cfg: PDHGConfig, first: BoundResult, dtype: torch.dtype) -> PDHGConfig:
    """``cfg`` in ``dtype`` with the iteration budget and time limit that the run ``first`` left."""
    limit = None if cfg.time_limit is None else max(cfg.time_limit - first.seconds, 1e-3)
    return dataclasses.replace(cfg, dtype=dtype, iterations=max(cfg.iterations - first.iterations, 1),
                               time_limit=limit)


def _after(res: BoundResult, first: BoundResult) -> BoundResult:
    """``res`` with the iterations and seconds of the run ``first`` that came before it added."""
    members = None if res.member_iterations is None else res.member_iterations + first.member_iterations
    return dataclasses.replace(res, iterations=res.iterations + first.iterations,
                               seconds=res.seconds + first.seconds, member_iterations=members)


def _spliced(first: BoundResult, again: BoundResult, idx: Tensor) -> BoundResult:
    """``first`` (a batch) with its members ``idx (b,)`` replaced by ``again`` (their float64 re-solve, a batch of
    ``b``): values, rewards, multipliers and certificates from ``again``; their iterations count both runs."""
    def put(a: Tensor, b: Tensor) -> Tensor:
        return a.index_copy(0, idx.to(a.device), b.to(a.dtype))

    members = None
    if first.member_iterations is not None and again.member_iterations is not None:
        members = first.member_iterations.index_add(0, idx.to(first.member_iterations.device),
                                                    again.member_iterations)
    status = first.status if again.status == Status.CONVERGED else again.status
    return dataclasses.replace(first, value=put(first.value, again.value), theta=put(first.theta, again.theta),
                               reward=put(first.reward, again.reward),
                               multipliers=put(first.multipliers, again.multipliers),
                               max_violation=put(first.max_violation, again.max_violation),
                               dual_bound=put(first.dual_bound, again.dual_bound), status=status,
                               iterations=first.iterations + again.iterations,
                               seconds=first.seconds + again.seconds, member_iterations=members)


def _solve(fs: FeasibleSet, c: Tensor, senses: tuple[str, ...], cfg: PDHGConfig,
           callback: ProgressCallback | None) -> tuple[BoundResult, ...]:
    """:func:`pdhg_bounds` in the precision ``cfg.dtype`` (the set's where ``None``)."""
    t0 = time.perf_counter()
    lp = _build(fs, c, senses, cfg)
    eta = _step_size(lp)
    omega = _initial_primal_weight(lp, cfg.primal_weight)
    n, B = lp.shape
    x = lp.proj(torch.zeros(n, B, lp.op.nx, dtype=lp.cs.dtype, device=lp.cs.device))
    y = torch.zeros(n, B, lp.op.ny, dtype=lp.cs.dtype, device=lp.cs.device)
    best = _Candidates(lp, x, cfg)
    out = Outcome(n, B, lp.op.k, lp.op.ny, lp.cs.dtype, lp.cs.device)
    if cfg.scheme == "halpern":
        run = _Run(lp, best, _HalpernState.start(x, lp.Kt(x), y, omega), out, eta=eta)
        status, it = _halpern_scheme(run, cfg, _Checks(run, senses, cfg, callback, t0))
    else:
        step = eta.expand(n, B, 1).clone() if cfg.step == "adaptive" else eta
        run = _Run(lp, best, _AverageState.start(x, lp.Kt(x), y, omega, step), out)
        status, it = _average_scheme(run, cfg, _Checks(run, senses, cfg, callback, t0))
    if status != Status.CONVERGED and cfg.warn:
        warnings.warn(f"PDHG stopped ({status}) after {it} iterations without meeting the tolerances "
                      f"(worst score {float(out.score.max()):.3g} > 1)", ConvergenceWarning, stacklevel=2)
    return _results(lp, out, senses, c, status, it, time.perf_counter() - t0)


def _results(lp: _ScaledLP, out: Outcome, senses: tuple[str, ...], c: Tensor, status: Status, it: int,
             seconds: float) -> tuple[BoundResult, ...]:
    """One :class:`BoundResult` per sense from the full batch's results (original units, the set's batch shape)."""
    fs = lp.fs
    y = out.y  # (n, B, ny) original dual points of min sign*c
    mult = y[..., lp.op.nB:]  # original multipliers of the constraints
    db_all, theta = out.db, out.theta
    if torch.finfo(lp.cs.dtype).eps > torch.finfo(fs.space.dtype).eps:  # value and certificate in the set's dtype
        db_all, theta, mult = _certificate(fs, c, senses, y), theta.to(fs.space.dtype), mult.to(fs.space.dtype)
    dt = theta.dtype
    sp_dt = fs.space.to(dtype=dt)
    c_full = check_objective(fs, c, dt)
    results = []
    for i, s in enumerate(senses):
        th, db, mu, its = theta[i], db_all[i], mult[i], out.done_at[i]
        if fs.batch_shape == ():
            th, db, mu, its = th[0], db[0], mu[0], its[0]
        results.append(BoundResult(
            sense=s,
            value=(sp_dt.pullback(c_full) * th).sum(-1),
            theta=th,
            reward=sp_dt.reward(th),
            multipliers=mu,
            max_violation=fs.violation(th.to(fs.space.dtype)).to(dt),
            status=status,
            method="pdhg",
            iterations=it,
            seconds=seconds,
            dual_bound=db if s == "min" else -db,
            member_iterations=its,
        ))
    return tuple(results)
