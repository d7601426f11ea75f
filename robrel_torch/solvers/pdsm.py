"""Primal-dual subgradient method (PDSM, Algorithm 2 and PDSM-MAX of the paper) on autograd.

For the bound ``m = min <c, r>`` over the feasible set the Lagrangian is

    L(theta, lambda) = <c, r(theta)> + sum_i lambda_i g_i(theta),      lambda >= 0,

and PDSM alternates a projected subgradient step in ``theta`` (onto the reward box) and one
in ``lambda`` (onto ``D+ = {lambda >= 0, ||lambda||_2 <= s}``), starting from
``theta_0 = 0`` (projected onto the box) and ``lambda_0 = 0``.  ``M`` is ``-min <-c, r>``,
which is PDSM-MAX with ``lambda <= 0`` mirrored.  Both bounds, and any batch of feasible
sets, run as one batch ``(P, *batch)`` with ``P = 2``.

Gradients come from autograd.  The max-over-policies term of a demonstration constraint,
``J*(r)``, is :func:`~robrel_torch.model.mdp.optimal_return`, whose manual backward is the optimal
policy's occupancy ``d^{pi*}`` (appendix F.2).

Two schedules:

``"paper"``
    Algorithm 2 / PDSM-MAX literally: a fixed step ``alpha`` for both variables, radius
    ``s`` (:func:`theorem_parameters` gives the theorem's values), the plain average of
    all iterates, ``K`` iterations.  On random problems it is far from converged after
    thousands of iterations (the constraint kinks make the iterates chatter).

``"adaptive"`` (default)
    The same Lagrangian, with three changes that make it accurate:

    1. *Subgradient cuts.*  Each subgradient ``d^{pi*}`` met by the method is kept as
       the linear cut ``<d^{pi*} - d^E, r> <= t``, valid on the whole feasible set since
       ``J* >= <d^pi, r>`` for every policy.  The primal-dual iteration runs on the
       Lagrangian with ``J*`` replaced by the max over the collected cuts; every
       ``check_every`` iterations the exact ``J*`` (backward induction) at the current
       and averaged iterates adds the cuts they violate.  With finitely many
       deterministic policies this converges to the exact bounds.
    2. *Scaled steps with extrapolation and restarts.*  Objective and constraints are
       divided by their gradient norms; steps ``tau = eta / (omega ||J||)`` and
       ``sigma = eta omega / ||J||`` (``||J||`` by power iteration, ``omega`` a primal
       weight started at ``1 / diameter(box)``); the dual step uses the extrapolated
       constraint value ``2 g_k - g_{k-1}`` (Chambolle-Pock); at every check the
       method restarts from the better of the current and averaged iterates and
       re-balances ``omega`` (as PDLP does).
    3. *A stopping rule*: stop when the returned reward's exact constraint violation and
       its weak-duality gap are both below ``tol * H`` (see :class:`PDSMConfig`).

Weak duality gives a certified bound whatever the convergence: for ``lambda >= 0``,
``min_theta L(theta, lambda) <= m``; for the cut Lagrangian (a relaxation of the feasible
set) this minimum is a closed form over the box.  It is reported as ``dual_bound``
(a lower bound on ``m`` for ``min``, an upper bound on ``M`` for ``max``).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, fields
from typing import Callable, Sequence

import torch
from torch import Tensor

from ..errors import ConvergenceWarning, InputDataError
from ..model.feasible_set import FeasibleSet
from ..model.mdp import optimal_return
from .result import BoundResult, ProgressCallback, SolverHistory, SolverProgress, Status
from .shared import check_objective, check_senses, sense_signs

__all__ = ["PDSMConfig", "PDSMState", "pdsm_bounds", "pdsm_bound", "pdsm_solve", "theorem_parameters",
           "TheoremParameters"]

SCHEDULES = ("adaptive", "paper")


@dataclass(frozen=True)
class PDSMConfig:
    """Settings of :func:`pdsm_bounds` (unknown keys are rejected by :meth:`from_dict`).

    Attributes:
        iterations: maximum number of iterations ``K`` (the paper's ``K`` with ``"paper"``).
        schedule: ``"adaptive"`` (default) or ``"paper"``.
        step_size: ``"paper"``: the fixed step ``alpha`` (default 0.01, the paper's
            experiment).  ``"adaptive"``: the initial step ``eta`` in box diameters (default 0.5).
        radius: ``s``, the bound on ``||lambda||_2``.  ``"paper"``: default ``1e3``.
            ``"adaptive"``: on the rescaled multipliers, default ``1e3``.
        tol: stopping tolerance, in units of ``H`` (adaptive only): stop when the returned
            reward's exact violation and its weak-duality gap are both below ``tol * H``.
        check_every: iterations between two checks (stopping rule, new cuts, restarts).
        record_every: iterations between two history records.
        restarts: adaptive only: restart from the better of current and average at every check.
        warn: emit :class:`ConvergenceWarning` when the tolerances are not met.
    """

    iterations: int = 50000
    schedule: str = "adaptive"
    step_size: float | None = None
    radius: float | None = None
    tol: float = 2e-3
    check_every: int = 100
    record_every: int = 10
    restarts: bool = True
    warn: bool = True

    def __post_init__(self) -> None:
        if self.schedule not in SCHEDULES:
            raise InputDataError(f"schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise InputDataError(f"iterations must be a positive integer, got {self.iterations!r}")
        for name in ("step_size", "radius"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputDataError(f"{name} must be a positive finite number, got {v!r}")
        if not (self.tol > 0 and math.isfinite(self.tol)):
            raise InputDataError(f"tol must be positive, got {self.tol!r}")
        if self.check_every < 1 or self.record_every < 1:
            raise InputDataError("check_every and record_every must be >= 1")

    @classmethod
    def from_dict(cls, options: dict) -> "PDSMConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise InputDataError(f"unknown PDSM option(s) {unknown}; known: {sorted(known)}")
        return cls(**options)

    @classmethod
    def from_options(cls, iterations: int | None = None, step_size: float | None = None,
                     radius: float | None = None) -> "PDSMConfig":
        """Settings from a bundle's ``[solver]`` table or the command line.

        A given ``step_size`` (or ``radius``) is the paper's fixed step ``alpha`` (radius ``s``):
        it selects the ``"paper"`` schedule with ``K = iterations`` (default 1200, the paper's
        experiment).  Without them the adaptive schedule runs, ``iterations`` being its maximum.
        """
        if step_size is not None or radius is not None:
            return cls.paper(iterations=1200 if iterations is None else int(iterations),
                             step_size=0.01 if step_size is None else float(step_size), radius=radius)
        return cls() if iterations is None else cls(iterations=int(iterations))

    @classmethod
    def paper(cls, iterations: int = 1200, step_size: float = 0.01, radius: float | None = None) -> "PDSMConfig":
        """The paper's experiment: fixed step ``alpha``, ``K`` iterations, no stopping rule."""
        return cls(iterations=iterations, schedule="paper", step_size=step_size, radius=radius)


@dataclass(frozen=True)
class TheoremParameters:
    """Theorem 5.1 choices: radius ``s``, step ``alpha`` and the iteration bound (up to its O-constant)."""

    radius: float
    step_size: float
    iterations: float


def theorem_parameters(epsilon: float, xi: float, shape: tuple[int, int, int], n_constraints: int) -> TheoremParameters:
    """``s = 4H/xi + sqrt((4H/xi)^2 + SAH/4)``, ``alpha = eps / (16 H (1 + s sqrt(n))^2)``.

    ``iterations`` is the theorem's bound
    ``H^{5/2}/(xi eps^2) (sqrt(SA) + sqrt(H)/xi) (1 + sqrt(H n (H/xi^2 + SA)))^2`` without
    its unspecified O-constant (take it as an order of magnitude).
    """
    H, S, A = shape
    if not (0 < epsilon <= 2 * H):
        raise InputDataError(f"epsilon must be in (0, 2H] = (0, {2 * H}], got {epsilon}")
    if not xi > 0:
        raise InputDataError(f"xi (Slater slack) must be > 0, got {xi}")
    s = 4 * H / xi + math.sqrt((4 * H / xi) ** 2 + S * A * H / 4)
    alpha = epsilon / (16 * H * (1 + s * math.sqrt(n_constraints)) ** 2)
    K = (H ** 2.5 / (xi * epsilon ** 2) * (math.sqrt(S * A) + math.sqrt(H) / xi)
         * (1 + math.sqrt(H * n_constraints * (H / xi ** 2 + S * A))) ** 2)
    return TheoremParameters(radius=s, step_size=alpha, iterations=K)


def _project_dual(lam: Tensor, radius: float) -> Tensor:
    lam = lam.clamp_min(0)
    norm = torch.linalg.vector_norm(lam, dim=-1, keepdim=True)
    return lam * torch.clamp(radius / norm.clamp_min(1e-300), max=1.0)


def _box_min_linear(g: Tensor, theta: Tensor, lower: Tensor, upper: Tensor) -> Tensor:
    """``min_{l <= u <= h} <g, u - theta>`` in closed form, over the last axis."""
    return torch.minimum(g * (lower - theta), g * (upper - theta)).sum(-1)


#: Above this many entries per problem, comparisons are not materialised as rows (index gathers instead).
DENSE_LIMIT = 4_000_000
#: Rows with a smaller fraction of non-zeros are stored as a sparse CSR matrix.
SPARSE_BELOW = 0.1
#: A cut whose multiplier is zero and whose slack exceeds this many box diameters for 3 checks is dropped.
PRUNE_MARGIN = 1e-3


class _LinearPart:
    """The scaled linear constraints of the adaptive schedule: subgradient cuts and comparisons.

    ``cuts (N, C, k)`` unit-norm cut rows with right-hand sides ``cut_t (N, C)`` (one block per
    problem ``N = P * B``), ``cut_demo (N, C)`` the demonstration each cut belongs to (``-1``
    for padding).  Comparisons (a feasible set ``lin`` without demonstrations), scaled by
    ``lscale (N, nL)``, are either materialised as dense theta-space rows (small problems:
    one batched matrix product each way) or evaluated by index gathers with autograd
    (``O(m H)`` memory for many trajectory comparisons).
    """

    def __init__(self, lin: FeasibleSet, lscale: Tensor, N: int, k: int, dtype, device, P: int) -> None:
        self.lin = lin
        self.lscale = lscale
        self.nL = lin.n_constraints
        self.cuts = torch.zeros(N, 0, k, dtype=dtype, device=device)
        self.cut_t = torch.zeros(N, 0, dtype=dtype, device=device)
        self.cut_demo = torch.zeros(N, 0, dtype=torch.int64, device=device)
        self.cut_norm = torch.ones(N, 0, dtype=dtype, device=device)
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
        self._t: Tensor | None = None

    def _tabular_rows(self, lin: FeasibleSet, lscale: Tensor, N: int, k: int, P: int) -> None:
        """Comparison rows of a tabular space straight from their supports (never an ``(N, nL, k)`` tensor
        on the way): block-diagonal sparse CSR over the ``N`` problems, or dense rows when they are dense
        and small enough."""
        H = lin.space.shape[0]
        B = lin.batch_shape[0] if lin.batch_shape else 1
        mT, mP, nL = lin.n_trajectory_comparisons, lin.n_policy_comparisons, self.nL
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
        b, r, c, v = (torch.cat(x) for x in (bs, rs, cs, vs))
        n = (torch.arange(P, device=dev).view(P, 1) * B + b.view(1, -1)).reshape(-1)  # problem n = p * B + b
        r, c, v = r.repeat(P), c.repeat(P), v.repeat(P) / lscale[n, r.repeat(P)]
        rhs = torch.cat([lin.tc_t.reshape(B, mT), lin.pc_t.reshape(B, mP)], -1).to(dt)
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
    def C(self) -> int:
        return int(self.cuts.shape[1])

    def _fused(self) -> tuple[Tensor, Tensor]:
        if self._G is None or self._G.shape[1] != self.C + self.nL:
            if self.dense is not None:
                self._G = torch.cat([self.cuts, self.dense], 1)
                self._t = torch.cat([self.cut_t, self.dense_t], 1)  # type: ignore[list-item]
            else:
                self._G, self._t = self.cuts, self.cut_t
        return self._G, self._t  # type: ignore[return-value]

    def cut_values(self, theta: Tensor) -> Tensor:
        """Scaled cut values ``(N, C)`` at ``theta (N, k)``."""
        return torch.bmm(self.cuts, theta.unsqueeze(-1)).squeeze(-1) - self.cut_t

    def _sparse_values(self, theta: Tensor) -> Tensor:
        out = torch.sparse.mm(self.sparse, theta.reshape(-1, 1)).reshape(self.N, self.nL)  # type: ignore[arg-type]
        return out

    def forward(self, theta: Tensor, lead: tuple[int, ...]) -> tuple[Tensor, tuple]:
        """Scaled values ``g (N, C + nL)`` at ``theta (N, k)`` and what :meth:`transpose` needs."""
        if self.sparse is not None:
            return torch.cat([self.cut_values(theta), self._sparse_values(theta) - self.sparse_t], -1), ("sparse",)
        if self.dense is not None or not self.nL:
            G, t = self._fused()
            return torch.bmm(G, theta.unsqueeze(-1)).squeeze(-1) - t, ()
        th_req = theta.detach().requires_grad_(True)
        g_lin = self.lin.values(th_req.reshape(*lead, -1)).reshape(theta.shape[0], -1) / self.lscale
        return torch.cat([self.cut_values(theta), g_lin.detach()], -1), (th_req, g_lin)

    def transpose(self, ctx: tuple, lam: Tensor) -> Tensor:
        """``J^T lam (N, k)``: the gradient in theta of ``<lam, g(theta)>`` (autograd on the gather path)."""
        if not ctx:
            G, _ = self._fused()
            return torch.bmm(lam.unsqueeze(1), G).squeeze(1)
        if ctx[0] == "sparse":
            lin = torch.sparse.mm(self.sparse_T, lam[:, self.C:].reshape(-1, 1)).reshape(self.N, self.k)  # type: ignore[arg-type]
            return torch.bmm(lam[:, : self.C].unsqueeze(1), self.cuts).squeeze(1) + lin
        th_req, g_lin = ctx
        out = torch.bmm(lam[:, : self.C].unsqueeze(1), self.cuts).squeeze(1)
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
            return torch.cat([torch.bmm(self.cuts, v.unsqueeze(-1)).squeeze(-1), self._sparse_values(v)], -1)
        if self.dense is not None or not self.nL:
            G, _ = self._fused()
            return torch.bmm(G, v.unsqueeze(-1)).squeeze(-1)
        parts = [torch.bmm(self.cuts, v.unsqueeze(-1)).squeeze(-1)]
        parts.append(self.lin.jvp(theta.reshape(*lead, -1), v.reshape(*lead, -1)).reshape(v.shape[0], -1)
                     / self.lscale)
        return torch.cat(parts, -1)

    def operator_norm(self, theta: Tensor, lead: tuple[int, ...], iters: int = 40) -> Tensor:
        """Largest singular value ``(N, 1)`` of the scaled Jacobian (power iteration on ``J^T J``)."""
        gen = torch.Generator(device="cpu").manual_seed(0)
        v = (torch.rand(theta.shape, generator=gen, dtype=theta.dtype) + 0.5).to(theta.device)
        sigma = torch.ones(theta.shape[0], 1, dtype=theta.dtype, device=theta.device)
        for _ in range(iters):
            v = v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(1e-300)
            u = self.jvp(theta, v, lead)
            _, ctx = self.forward(theta, lead)
            w = self.transpose(ctx, u)
            sigma = torch.linalg.vector_norm(w, dim=-1, keepdim=True).sqrt()
            v = w
        return sigma.clamp_min(1e-12)

    def keep_cuts(self, keep: Tensor) -> None:
        """Keep only the cut slots where ``keep (C,)``."""
        self.cuts, self.cut_t = self.cuts[:, keep], self.cut_t[:, keep]
        self.cut_demo, self.cut_norm = self.cut_demo[:, keep], self.cut_norm[:, keep]
        self._G = None

    def add_cuts(self, rows: Tensor, t: Tensor, demo: Tensor, keep: Tensor) -> int:
        """Append cuts ``rows (N, q, k)`` (unscaled), ``t (N, q)``, for the entries where ``keep (N, q)``.

        Rows already present (to 1e-12) are dropped; slots padding every problem are not added.
        Returns the number of new slots.
        """
        norm = torch.linalg.vector_norm(rows, dim=-1)
        keep = keep & (norm > 1e-12)
        rows = rows / norm.clamp_min(1e-300).unsqueeze(-1)
        t = t / norm.clamp_min(1e-300)
        if self.C:
            same = ((rows.unsqueeze(2) - self.cuts.unsqueeze(1)).abs().amax(-1) < 1e-12) & \
                   ((t.unsqueeze(2) - self.cut_t.unsqueeze(1)).abs() < 1e-12)
            keep = keep & ~same.any(-1)
        cols = keep.any(0)
        if not bool(cols.any()):
            return 0
        rows, t, keep, demo, norm = rows[:, cols], t[:, cols], keep[:, cols], demo[:, cols], norm[:, cols]
        rows = torch.where(keep.unsqueeze(-1), rows, torch.zeros_like(rows))
        t = torch.where(keep, t, torch.zeros_like(t))
        demo = torch.where(keep, demo, torch.full_like(demo, -1))
        self.cuts = torch.cat([self.cuts, rows], 1)
        self.cut_t = torch.cat([self.cut_t, t], 1)
        self.cut_demo = torch.cat([self.cut_demo, demo], 1)
        self.cut_norm = torch.cat([self.cut_norm, torch.where(keep, norm, torch.ones_like(norm))], 1)
        self._G = None
        return int(cols.sum())


def _without_demonstrations(fs: FeasibleSet) -> FeasibleSet:
    if fs.n_linear_feedback and fs.space.features is None:  # _LinearPart._tabular_rows builds tc/pc rows only
        raise InputDataError("PDSM (adaptive): linear feedback on a tabular reward space is not supported yet; "
                             "use method='lp' or the paper schedule")
    return fs.without_demonstrations()


@dataclass
class _Trace:
    iteration: list
    objective: list
    violation: list
    theta: list

    def record(self, it: int, objective: Tensor, violation: Tensor, theta: Tensor) -> None:
        self.iteration.append(it)
        self.objective.append(objective.detach().clone())
        self.violation.append(violation.detach().clone())
        self.theta.append(theta.detach().clone())


def pdsm_bounds(
    fs: FeasibleSet,
    c: Tensor,
    config: PDSMConfig | None = None,
    *,
    senses: Sequence[str] = ("min", "max"),
    callback: ProgressCallback | None = None,
) -> tuple[BoundResult, ...]:
    """``m`` and ``M`` (or the ``senses`` asked for) of ``<c, r>`` over ``fs``; see :func:`pdsm_solve`."""
    return pdsm_solve(fs, c, config, senses=senses, callback=callback)[0]


def pdsm_solve(
    fs: FeasibleSet,
    c: Tensor,
    config: PDSMConfig | None = None,
    *,
    senses: Sequence[str] = ("min", "max"),
    callback: ProgressCallback | None = None,
    state: "PDSMState | None" = None,
) -> tuple[tuple[BoundResult, ...], "PDSMState | None"]:
    """``m`` and ``M`` (or the ``senses`` asked for) of ``<c, r>`` over ``fs``, as one batched PDSM.

    Args:
        fs: feasible set, single or batched ``(B,)``.
        c: ``(*batch, H, S, A)`` objective in reward space (``d^pi1 - d^pi2``).
        config: :class:`PDSMConfig` (defaults: adaptive schedule).
        senses: which bounds; solved together along a leading axis ``P = len(senses)``.
        callback: called with a :class:`~robrel_torch.solvers.result.SolverProgress` at every check.

        state: adaptive schedule only: a :class:`PDSMState` from an earlier solve to warm start
            from (same sizes; comparisons may have been appended since).  Ignored when it
            does not fit.

    Returns:
        ``(results, state)``: one :class:`BoundResult` per sense, each with ``value (*batch,)``,
        and the state to warm start the next solve (``None`` for the paper schedule).
    """
    cfg = config or PDSMConfig()
    t0 = time.perf_counter()
    space = fs.space
    dt, dev = space.dtype, space.device
    batch = fs.batch_shape
    senses = check_senses(senses)
    c = check_objective(fs, c)
    P = len(senses)
    sign = sense_signs(senses, dt, dev)
    report = _Reporter(callback, senses, sign, cfg.iterations, t0)
    c_theta = space.pullback(c)  # (*batch, k)
    obj = sign.view(P, *([1] * len(batch)), 1) * c_theta.unsqueeze(0)  # (P, *batch, k): min <obj, theta>
    report.obj = obj
    if cfg.schedule == "paper":
        theta, lam, dual, status, iterations, trace = _paper(fs, obj, c_theta, cfg, report)
        lam_out, new_state = lam, None
    else:
        theta, lam_out, dual, status, iterations, trace, new_state = _adaptive(
            fs, obj, c_theta, cfg, report, state)
    with torch.no_grad():
        n = fs.n_constraints
        vals = fs.values(theta) if n else theta.new_zeros(*theta.shape[:-1], 0)
        vio = vals.max(-1).values.clamp_min(0) if n else theta.new_zeros(theta.shape[:-1])
    value = (c_theta.unsqueeze(0) * theta).sum(-1)
    seconds = time.perf_counter() - t0
    if cfg.schedule == "adaptive" and status != "converged" and cfg.warn:
        warnings.warn(
            f"PDSM stopped after {iterations} iterations without meeting tol={cfg.tol}*H "
            f"(max violation {float(vio.max()):.3g}); the bounds may be inaccurate",
            ConvergenceWarning,
            stacklevel=2,
        )
    h_it = torch.tensor(trace.iteration)
    h_obj, h_vio, h_th = (torch.stack(trace.objective), torch.stack(trace.violation), torch.stack(trace.theta))
    results = []
    for p, sense in enumerate(senses):
        sgn = 1.0 if sense == "min" else -1.0
        results.append(BoundResult(
            sense=sense,
            value=value[p],
            theta=theta[p],
            reward=space.reward(theta[p]),
            multipliers=lam_out[p],
            max_violation=vio[p],
            status=status,
            method="pdsm",
            iterations=iterations,
            seconds=seconds,
            dual_bound=sgn * dual[p],
            history=SolverHistory(h_it, h_obj[:, p], h_vio[:, p], h_th[:, p]),
        ))
    return tuple(results), new_state


class _Reporter:
    """Sends a :class:`SolverProgress` to the callback (a no-op without one)."""

    def __init__(self, callback: ProgressCallback | None, senses: tuple[str, ...], sign: Tensor, total: int,
                 t0: float) -> None:
        self.callback, self.senses, self.sign, self.total, self.t0 = callback, senses, sign, total, t0

    def __call__(self, it: int, theta: Tensor, violation: Tensor, dual: Tensor | None) -> None:
        """``theta (P, *batch, k)``, ``violation (P, *batch)``, ``dual (P, *batch)`` of the minimisation or ``None``."""
        if self.callback is None:
            return
        sgn = self.sign.view(-1, *([1] * (theta.dim() - 2)))
        value = sgn * (self.obj * theta).sum(-1)
        if dual is None:
            dual = torch.full_like(value, -math.inf)
        self.callback(SolverProgress(method="pdsm", senses=self.senses, iteration=it, max_iterations=self.total,
                                     value=value.detach(), dual_bound=(sgn * dual).detach(),
                                     violation=violation.detach(), theta=theta.detach(),
                                     seconds=time.perf_counter() - self.t0))


def _violation(fs: FeasibleSet, theta: Tensor) -> Tensor:
    with torch.no_grad():
        if fs.n_constraints == 0:
            return theta.new_zeros(theta.shape[:-1])
        return fs.values(theta).max(-1).values.clamp_min(0)


def _paper(fs, obj, c_theta, cfg, report):
    """Algorithm 2 / PDSM-MAX: fixed step, plain average of ``r_0 .. r_K``."""
    space = fs.space
    n = fs.n_constraints
    alpha = 0.01 if cfg.step_size is None else float(cfg.step_size)
    radius = 1e3 if cfg.radius is None else float(cfg.radius)
    theta = space.project(torch.zeros_like(obj))
    lam = torch.zeros(*obj.shape[:-1], n, dtype=obj.dtype, device=obj.device)
    sum_theta = torch.zeros_like(theta)
    sum_lam = torch.zeros_like(lam)
    trace = _Trace([], [], [], [])
    K = cfg.iterations
    for it in range(K + 1):  # k = 0 .. K as in the paper; the average includes r_0 .. r_K
        sum_theta += theta
        sum_lam += lam
        if it == K:
            break
        th = theta.detach().requires_grad_(True)
        g = fs.values(th) if n else th.new_zeros(*th.shape[:-1], 0)
        lag = (obj * th).sum() + (lam * g).sum()
        (grad,) = torch.autograd.grad(lag, th)
        g = g.detach()
        if not (torch.isfinite(g).all() and torch.isfinite(grad).all()):
            raise InputDataError(f"PDSM: non-finite value at iteration {it} (check the inputs for inf/NaN)")
        theta = space.project(theta - alpha * grad)
        lam = _project_dual(lam + alpha * g, radius)
        if (it + 1) % cfg.record_every == 0 or it == 0:
            avg = sum_theta / (it + 1)
            trace.record(it + 1, (c_theta.unsqueeze(0) * avg).sum(-1), _violation(fs, avg), theta)
        if (it + 1) % cfg.check_every == 0:
            if report.callback is not None:
                avg = sum_theta / (it + 2)
                report(it + 1, avg, _violation(fs, avg), None)
    avg_theta = sum_theta / (K + 1)
    avg_lam = sum_lam / (K + 1)
    # weak-duality bound of the true Lagrangian at avg_lam, linearised at the averaged iterate
    th = avg_theta.detach().requires_grad_(True)
    g = fs.values(th) if n else th.new_zeros(*th.shape[:-1], 0)
    lag = (obj * th).sum(-1) + (avg_lam * g).sum(-1)
    (grad,) = torch.autograd.grad(lag.sum(), th)
    dual = lag.detach() + _box_min_linear(grad, avg_theta, space.lower, space.upper)
    if not trace.iteration:
        trace.record(0, (c_theta.unsqueeze(0) * avg_theta).sum(-1), _violation(fs, avg_theta), theta)
    return avg_theta, avg_lam, dual, Status.MAX_ITERATIONS, K, trace


@dataclass
class PDSMState:
    """Warm-start state of the adaptive schedule (mutable solver state, not a result).

    Attributes (``N = P * prod(batch)`` problems, ``k`` parameters, ``C`` cuts, ``nL`` comparisons):
        theta: ``(N, k)`` primal iterate to restart from.
        lam: ``(N, C + nL)`` scaled multipliers (cuts first, then comparisons).
        omega: ``(N, 1)`` primal weight.
        cuts, cut_t, cut_demo, cut_norm: the collected subgradient cuts (see ``_LinearPart``).
        n_tc, n_pc: comparison counts the multipliers refer to (new comparisons are appended).
        objective: ``(N, k)`` the objective the dual bounds refer to.
        dual_best: ``(N,)`` best weak-duality bound so far (valid while the objective is the same
            and constraints are only added).
        iterations: total iterations run from this state's cold start.
    """

    theta: Tensor
    lam: Tensor
    omega: Tensor
    cuts: Tensor
    cut_t: Tensor
    cut_demo: Tensor
    cut_norm: Tensor
    n_tc: int
    n_pc: int
    objective: Tensor
    dual_best: Tensor
    iterations: int = 0

    def to(self, device: torch.device | str) -> "PDSMState":
        moved = {f.name: (getattr(self, f.name).to(device) if torch.is_tensor(getattr(self, f.name))
                          else getattr(self, f.name)) for f in fields(self)}
        return PDSMState(**moved)


def _adaptive(fs, obj, c_theta, cfg, report, state: "PDSMState | None" = None):
    """Scaled, restarted, extrapolated primal-dual iteration on the cut Lagrangian (see the module docstring)."""
    space = fs.space
    dt, dev = space.dtype, space.device
    batch = fs.batch_shape
    P, k = obj.shape[0], obj.shape[-1]
    lead = (P, *batch)
    N = math.prod(lead)
    H = space.shape[0]
    mD = fs.n_demonstrations
    lower, upper = space.lower, space.upper
    eta = 0.9 if cfg.step_size is None else float(cfg.step_size)
    radius = 1e6 if cfg.radius is None else float(cfg.radius)
    tolerance = cfg.tol * H

    objf = obj.reshape(N, k)
    cnorm = torch.linalg.vector_norm(objf, dim=-1, keepdim=True)
    cscale = torch.where(cnorm > 0, cnorm, torch.ones_like(cnorm))  # (N, 1)
    obj_s = objf / cscale
    lin = _without_demonstrations(fs)
    center = space.center().expand(*batch, k).contiguous()
    if lin.n_constraints:
        ln = lin.gradient_norms(center)  # (*batch, nL)
        lscale = torch.where(ln > 1e-12, ln, torch.ones_like(ln)).unsqueeze(0).expand(P, *ln.shape).reshape(N, -1)
    else:
        lscale = torch.ones(N, 0, dtype=dt, device=dev)
    part = _LinearPart(lin, lscale, N, k, dt, dev, P)
    diam = torch.linalg.vector_norm(upper - lower).clamp_min(1e-12)

    def demo_cuts(theta: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Cut rows ``(N, mD, k)``, rhs ``(N, mD)``, demo ids and the exact demo values at ``theta (N, k)``."""
        with torch.no_grad():
            r = space.reward(theta.reshape(*lead, k))
            Hh, S, A = space.shape
            r = r.reshape(N, 1, Hh, S, A) if not batch else r.reshape(P, *batch, 1, Hh, S, A)
            jstar, occ = optimal_return(r, fs.demo_dynamics, fs.demo_initial)
            occ = occ.reshape(N, mD, Hh, S, A)
            rows = space.pullback(occ - fs.demo_expert.unsqueeze(0))  # (N, mD, k)
            rhs = fs.demo_t.expand(N, mD)
            val = torch.einsum("ndk,nk->nd", rows, theta) - rhs
        ids = torch.arange(mD, device=dev).expand(N, mD)
        return rows, rhs, ids, val

    def add_cuts(cuts: list[tuple[Tensor, Tensor, Tensor, Tensor]], only_violated: bool) -> int:
        added = 0
        for rows, rhs, ids, val in cuts:
            keep = val > 0 if only_violated else torch.ones_like(val, dtype=torch.bool)
            added += part.add_cuts(rows, rhs, ids, keep)
        return added

    def add_cuts_at(points: list[Tensor], only_violated: bool) -> int:
        if not mD:
            return 0
        return add_cuts([demo_cuts(th) for th in points], only_violated)

    nT, nP = fs.n_trajectory_comparisons, fs.n_policy_comparisons
    warm = (state is not None and tuple(state.theta.shape) == (N, k) and state.n_tc <= nT and state.n_pc <= nP)
    if warm:
        theta = state.theta.to(dev, dt).clone()
        part.cuts, part.cut_t = state.cuts.clone(), state.cut_t.clone()
        part.cut_demo, part.cut_norm = state.cut_demo.clone(), state.cut_norm.clone()
        C0 = part.C
        old = state.lam
        zeros = lambda q: torch.zeros(N, q, dtype=dt, device=dev)  # noqa: E731
        lam = torch.cat([old[:, :C0], old[:, C0:C0 + state.n_tc], zeros(nT - state.n_tc),
                         old[:, C0 + state.n_tc:], zeros(nP - state.n_pc)], -1)
        added = add_cuts_at([theta], only_violated=False)
        if added:
            lam = torch.cat([lam[:, :C0], zeros(added), lam[:, C0:]], -1)
        omega = state.omega.clone()
    else:
        theta = space.project(torch.zeros(N, k, dtype=dt, device=dev))  # r_0 = 0 (projected onto the box)
        add_cuts_at([theta, center.reshape(1, *batch, k).expand(*lead, k).reshape(N, k)], only_violated=False)
        lam = torch.zeros(N, part.C + part.nL, dtype=dt, device=dev)
        omega = (torch.ones(N, 1, dtype=dt, device=dev) / diam)
    op = part.operator_norm(theta, lead) if lam.shape[-1] else torch.ones(N, 1, dtype=dt, device=dev)
    idle = torch.zeros(part.C, dtype=torch.int64, device=dev)  # checks each cut has been idle
    sum_theta, sum_lam, count = theta.clone(), lam.clone(), 1
    anchor_theta, anchor_lam = theta.clone(), lam.clone()
    g_prev: Tensor | None = None
    best_theta, best_lam = theta.clone(), lam.clone()
    best_score = torch.full((N,), math.inf, dtype=dt, device=dev)
    dual_best = torch.full((N,), -math.inf, dtype=dt, device=dev)
    if warm and torch.equal(state.objective.to(dev, dt), objf):
        dual_best = state.dual_best.to(dev, dt).clone()  # bounds of a relaxation of the new, smaller set
    trace = _Trace([], [], [], [])
    status = Status.MAX_ITERATIONS
    K = cfg.iterations
    it = 0

    def assess(th: Tensor, lm: Tensor) -> tuple[Tensor, Tensor, Tensor, tuple | None]:
        """Objective, exact max violation and weak-duality bound, all ``(N,)``, at ``(th, lm)``, and the
        demonstrations' cuts at ``th`` (one backward induction serves the violation and the cuts)."""
        th_ = th.detach().requires_grad_(True)
        g = part.values(th_, lead)
        lag = (obj_s * th_).sum(-1) + (lm * g).sum(-1)
        (grad,) = torch.autograd.grad(lag.sum(), th_)
        lb = (lag.detach() + _box_min_linear(grad, th.detach(), lower, upper)) * cscale.squeeze(-1)
        th = th.detach()
        vio = torch.zeros(N, dtype=dt, device=dev)
        cuts = None
        if mD:
            cuts = demo_cuts(th)
            vio = cuts[3].max(-1).values.clamp_min(0)
        if lin.n_constraints:
            vio = torch.maximum(vio, _violation(lin, th.reshape(*lead, k)).reshape(N))
        return (objf * th).sum(-1), vio, lb, cuts

    for it in range(K):
        g, ctx = part.forward(theta, lead)
        ext = g if g_prev is None else 2 * g - g_prev
        g_prev = g
        lam = _project_dual(lam + (eta * omega / op) * ext, radius)
        jt = part.transpose(ctx, lam)
        theta = space.project(theta - (eta / (omega * op)) * (obj_s + jt))
        sum_theta += theta
        sum_lam += lam
        count += 1
        if (it + 1) % cfg.record_every == 0 or it == 0:
            th_now = theta.reshape(*lead, k)
            trace.record(it + 1, (c_theta.unsqueeze(0) * th_now).sum(-1),
                         torch.full(lead, math.nan, dtype=dt, device=dev), th_now)
        if (it + 1) % cfg.check_every == 0 or it + 1 == K:
            if not (torch.isfinite(theta).all() and torch.isfinite(lam).all()):
                raise InputDataError(f"PDSM: non-finite iterate at iteration {it + 1} (check the inputs for inf/NaN)")
            avg_theta, avg_lam = sum_theta / count, sum_lam / count
            o_a, v_a, lb_a, cuts_a = assess(avg_theta, avg_lam)
            o_c, v_c, lb_c, cuts_c = assess(theta, lam)
            dual_best = torch.maximum(dual_best, torch.maximum(lb_a, lb_c))
            score_a = torch.maximum(v_a, o_a - dual_best)
            score_c = torch.maximum(v_c, o_c - dual_best)
            use_avg = (score_a <= score_c).unsqueeze(-1)
            cand_theta = torch.where(use_avg, avg_theta, theta)
            cand_lam = torch.where(use_avg, avg_lam, lam)
            cand_score = torch.minimum(score_a, score_c)
            better = (cand_score < best_score).unsqueeze(-1)
            best_theta = torch.where(better, cand_theta, best_theta)
            best_lam = torch.where(better, cand_lam, best_lam)
            best_score = torch.minimum(best_score, cand_score)
            if trace.iteration[-1] == it + 1:
                trace.violation[-1] = v_c.reshape(lead)
            report(it + 1, cand_theta.reshape(*lead, k), torch.where(use_avg.squeeze(-1), v_a, v_c).reshape(lead),
                   dual_best.reshape(lead))
            if bool((best_score <= tolerance).all()):
                status = Status.CONVERGED
                break
            # drop cuts idle for 3 checks: zero multiplier everywhere and slack by a margin
            if part.C:
                Cn = part.C
                zero = ((lam[:, :Cn] == 0) & (cand_lam[:, :Cn] == 0) & (best_lam[:, :Cn] == 0)).all(0)
                slack = ((part.cut_values(cand_theta) < -PRUNE_MARGIN * diam)
                         & (part.cut_values(best_theta) < -PRUNE_MARGIN * diam)).all(0)
                idle = torch.where(zero & slack, idle[:Cn] + 1, torch.zeros_like(idle[:Cn]))
                keep = idle < 3
                if not bool(keep.all()):
                    part.keep_cuts(keep)
                    idle = idle[keep]
                    sel = torch.cat([keep, torch.ones(part.nL, dtype=torch.bool, device=dev)])
                    lam, cand_lam, best_lam, sum_lam, anchor_lam = (
                        x[:, sel] for x in (lam, cand_lam, best_lam, sum_lam, anchor_lam))
                    op = part.operator_norm(theta, lead)
            added = add_cuts([cuts_c, cuts_a], only_violated=True) if mD else 0
            if added:
                idle = torch.cat([idle, torch.zeros(added, dtype=idle.dtype, device=dev)])
                pad = torch.zeros(N, added, dtype=dt, device=dev)
                C_old = part.C - added

                def grow(x: Tensor) -> Tensor:
                    return torch.cat([x[:, :C_old], pad, x[:, C_old:]], -1)

                lam, cand_lam, best_lam, sum_lam, anchor_lam = (grow(x) for x in (lam, cand_lam, best_lam, sum_lam, anchor_lam))
                op = part.operator_norm(theta, lead)
                # the cut Lagrangian changed: the old dual bounds stay valid (they bound a relaxation)
            if cfg.restarts:
                d_th = torch.linalg.vector_norm(cand_theta - anchor_theta, dim=-1, keepdim=True)
                d_lm = torch.linalg.vector_norm(cand_lam - anchor_lam, dim=-1, keepdim=True)
                ok = (d_th > 1e-10) & (d_lm > 1e-10)
                new_w = torch.exp(0.5 * torch.log(d_lm.clamp_min(1e-300) / d_th.clamp_min(1e-300)) + 0.5 * torch.log(omega))
                omega = torch.where(ok, new_w, omega)
                theta, lam = cand_theta.clone(), cand_lam.clone()
                anchor_theta, anchor_lam = theta.clone(), lam.clone()
                sum_theta, sum_lam, count = theta.clone(), lam.clone(), 1
                g_prev = None
    iterations = it + 1
    # multipliers in the original units: cuts summed per demonstration, comparisons unscaled
    lam_s = best_lam * cscale
    C = part.C
    lam_demo = torch.zeros(N, mD, dtype=dt, device=dev)
    if C and mD:
        norms = part.cut_norm  # each cut was divided by its norm (rhs too)
        ids = part.cut_demo.clamp_min(0)
        contrib = torch.where(part.cut_demo >= 0, lam_s[:, :C] / norms, torch.zeros_like(lam_s[:, :C]))
        lam_demo = lam_demo.scatter_add(1, ids, contrib)
    lam_lin = lam_s[:, C:] / lscale if part.nL else lam_s[:, C:]
    lam_out = torch.cat([lam_demo, lam_lin], -1).reshape(*lead, -1)
    new_state = PDSMState(theta=best_theta.clone(), lam=best_lam.clone(), omega=omega.clone(), cuts=part.cuts,
                          cut_t=part.cut_t, cut_demo=part.cut_demo, cut_norm=part.cut_norm, n_tc=nT, n_pc=nP,
                          objective=objf.clone(), dual_best=dual_best.clone(),
                          iterations=(state.iterations if warm else 0) + iterations)
    return best_theta.reshape(*lead, k), lam_out, dual_best.reshape(lead), status, iterations, trace, new_state


def pdsm_bound(fs: FeasibleSet, c: Tensor, sense: str = "min", config: PDSMConfig | None = None) -> BoundResult:
    """One bound (``"min"`` or ``"max"``) by PDSM; see :func:`pdsm_bounds`."""
    return pdsm_bounds(fs, c, config, senses=(sense,))[0]
