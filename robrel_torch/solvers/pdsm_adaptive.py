"""The adaptive PDSM schedule: the paper's Lagrangian with cuts, scaled extrapolated steps, restarts, a stopping rule.

A driver (:func:`adaptive_schedule`) over named steps:

- :func:`_setup` — objective and constraints scaled by their gradient norms, the linear part
  (:class:`~robrel_torch.solvers.linear_part.LinearPart`: comparisons and subgradient cuts);
- :func:`_cold_start` / :func:`_warm_start` — the first iterate (``theta_0 = 0`` projected onto the
  box, ``lambda_0 = 0``; or a :class:`PDSMState` of an earlier solve);
- :func:`_steps` — the steps between two checks: :func:`_step`, one Chambolle-Pock step on the cut Lagrangian
  (extrapolated constraint value), for every problem; large rows on the CPU go in blocks of problems
  (:meth:`~robrel_torch.solvers.linear_part.StepRows.blocks`), each block through all the steps in turn;
- :func:`_check` — every ``check_every`` iterations: the exact violation (backward induction) and
  the weak-duality bound of the current and averaged iterates, the best candidate (:class:`_Best`);
- :func:`_prune_cuts`, :func:`_add_cuts` — drop idle cuts (their values at the candidate and the best point from
  the check's own product), add the cuts the candidates violate;
- :func:`_restart` — restart from the candidate and re-balance the primal weight (as PDLP does).

See :mod:`robrel_torch.solvers.pdsm` for the method itself.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Callable

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet
from ..model.mdp import optimal_return
from .pdsm_members import Outcome
from .pdsm_state import PDSMState
from .linear_part import LinearPart, StepRows
from .result import HistoryRecorder, Status
from .shared import tile_leading, update_primal_weight

__all__ = ["PDSMState", "adaptive_schedule", "PRUNE_CHECKS", "PRUNE_MARGIN", "REFRESH_ITERATIONS"]

#: Power iterations that re-estimate ``||J||`` after a check changed a problem's cuts, warm started from
#: its previous singular vector (the first estimate takes 40 from a fixed vector).
REFRESH_ITERATIONS = 10

#: A cut whose multiplier is zero and whose slack exceeds this many box diameters for :data:`PRUNE_CHECKS`
#: checks is dropped.
PRUNE_MARGIN = 1e-3

#: Checks a cut stays idle (zero multiplier, slack beyond :data:`PRUNE_MARGIN`) before it is dropped.
PRUNE_CHECKS = 3


def project_dual(lam: Tensor, radius: float) -> Tensor:
    """Projection onto ``D+ = {lambda >= 0, ||lambda||_2 <= radius}`` (last axis)."""
    return project_dual_(lam.clone(), radius)


def project_dual_(lam: Tensor, radius: float) -> Tensor:
    """:func:`project_dual` in place (``lam`` is overwritten and returned), for the step's loop.

    ``radius = inf``: the clamp alone (the steps pass it where the ball provably cannot bind:
    :func:`_segment_radius`).  On the CPU the ball's scaling is skipped when every norm is within the radius (one
    host check): it would multiply by ``radius / radius``, exactly 1.  On an accelerator it always runs (no wait
    for the host)."""
    lam = lam.clamp_min_(0)
    if radius == math.inf:
        return lam
    norm = torch.linalg.vector_norm(lam, dim=-1)
    if lam.device.type == "cpu" and float(norm.max()) <= radius:  # NaN fails the test: scaled, as always
        return lam
    return lam.mul_(radius / norm.unsqueeze(-1).clamp_min_(radius))


def violation(fs: FeasibleSet, theta: Tensor) -> Tensor:
    """``(*lead,)`` exact maximum constraint violation of ``theta (*lead, k)`` (0 without constraints)."""
    with torch.no_grad():
        if fs.n_constraints == 0:
            return theta.new_zeros(theta.shape[:-1])
        return fs.violation(theta)


# ---------------------------------------------------------------------------------------- the scaled problem
@dataclass(eq=False)
class _Problem:
    """The ``N = P * B`` scaled problems ``min <obj_s, theta>`` over the cut Lagrangian.

    ``objf (N, k)`` the objective (``sign * c_theta``), ``cscale (N, 1)`` its norm (``obj_s = objf / cscale``);
    ``lin`` the comparisons (the feasible set without demonstrations), ``part`` the linear part.
    """

    fs: FeasibleSet
    lin: FeasibleSet
    part: LinearPart
    lead: tuple[int, ...]
    objf: Tensor
    obj_s: Tensor
    cscale: Tensor
    lscale: Tensor
    diam: Tensor
    center: Tensor

    #: ``obj_s`` and the box in a step dtype other than the solve's (:meth:`step_objective`, :meth:`project`)
    _cast: dict = field(default_factory=dict, init=False, repr=False)

    @property
    def N(self) -> int:
        return int(self.objf.shape[0])

    def step_objective(self, dtype: torch.dtype) -> Tensor:
        """``obj_s (N, k)`` in the steps' ``dtype`` (cast once)."""
        if dtype == self.obj_s.dtype:
            return self.obj_s
        if ("obj", dtype) not in self._cast:
            self._cast[("obj", dtype)] = self.obj_s.to(dtype)
        return self._cast[("obj", dtype)]

    def project(self, theta: Tensor) -> Tensor:
        """The reward space's projection of ``theta (N, k)``, in ``theta``'s dtype (a float32 step's box is
        cast once)."""
        space = self.fs.space
        if space.radius is not None or theta.dtype == space.dtype:
            return space.project(theta)
        key = ("box", theta.dtype)
        if key not in self._cast:
            self._cast[key] = (space.lower.to(theta.dtype), space.upper.to(theta.dtype))
        lo, hi = self._cast[key]
        return torch.clamp(theta, lo, hi)

    @property
    def k(self) -> int:
        return int(self.objf.shape[1])

    def theta_norm_bound(self) -> float:
        """The largest ``||theta||_2`` in the reward space: the ball's radius, or the norm of the box's farthest
        corner ``max(|lower|, |upper|)``."""
        space = self.fs.space
        if space.radius is not None:
            return float(space.radius)
        return float(torch.linalg.vector_norm(torch.maximum(space.lower.abs(), space.upper.abs())))

    @property
    def mD(self) -> int:
        return self.fs.n_demonstrations

    def _stacked_lead(self, n: int) -> tuple[int, ...]:
        """The lead of ``n`` points, ``n`` a multiple of ``N`` (points of every problem stacked ``n / N`` deep)."""
        return (n // self.N * self.lead[0], *self.lead[1:])

    def demo_cuts(self, theta: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Cut rows ``(n, mD, k)``, rhs ``(n, mD)``, demo ids and the exact demo values at ``theta (n, k)``;
        ``n`` is ``N`` or a multiple (several points of each problem stacked: one backward induction for all)."""
        fs, space, n, mD = self.fs, self.fs.space, int(theta.shape[0]), self.mD
        H, S, A = space.shape
        lead = self._stacked_lead(n)
        with torch.no_grad():
            r = space.reward(theta.reshape(*lead, self.k))
            r = r.reshape(n, 1, H, S, A) if not fs.batch_shape else r.reshape(*lead, 1, H, S, A)
            sign = fs.demo_sign.view(mD, 1, 1, 1)  # bad demonstrations: the cut of J*(-r) - <d^E, -r>
            _, occ = optimal_return(r * sign, fs.demo_dynamics, fs.demo_initial)
            rows = space.pullback((occ.reshape(n, mD, H, S, A) - fs.demo_expert.unsqueeze(0)) * sign)  # (n, mD, k)
            rhs = fs.demo_t.expand(n, mD)
            val = torch.einsum("ndk,nk->nd", rows, theta) - rhs
        ids = torch.arange(mD, device=theta.device).expand(n, mD)
        return rows, rhs, ids, val

    def add_cuts(self, cuts: list[tuple[Tensor, Tensor, Tensor, Tensor]], only_violated: bool) -> tuple[int, Tensor]:
        """Add the cuts (``demo_cuts`` outputs); with ``only_violated`` only those with a positive value.
        Returns the number of new slots and which problems gained a cut ``(N,)``."""
        added, gained = 0, torch.zeros(self.N, dtype=torch.bool, device=self.objf.device)
        for rows, rhs, ids, val in cuts:
            keep = val > 0 if only_violated else torch.ones_like(val, dtype=torch.bool)
            n, got = self.part.add_cuts(rows, rhs, ids, keep)
            added, gained = added + n, gained | got
        return added, gained

    def add_cuts_at(self, points: list[Tensor], only_violated: bool) -> int:
        if not self.mD:
            return 0
        return self.add_cuts([self.demo_cuts(th) for th in points], only_violated)[0]

    def assess(self, th: Tensor, lm: Tensor, cut_points: Tensor | None = None
               ) -> tuple[Tensor, Tensor, Tensor, tuple | None, Tensor | None]:
        """Objective, exact max violation and weak-duality bound, all ``(n,)``, at ``(th (n, k), lm (n, C + nL))``,
        the demonstrations' cuts at ``th``, and given ``cut_points (N, e, k)`` the cut values at each problem's
        ``n / N`` points and then those (``(N, n / N + e, C)``, on materialised rows only: from the same product; else
        ``None``); ``n`` is ``N`` or a multiple (points of each problem stacked).

        The cut Lagrangian is linear: its gradient ``obj_s + J^T lm`` comes from the linear part's own
        transpose product (no autograd graph on materialised rows): on materialised rows one product each way for
        all the point sets (:meth:`LinearPart.stacked_products`), elsewhere one point set of ``N`` at a time; one
        backward induction serves every point's violation and cuts."""
        space, N, n = self.fs.space, self.N, int(th.shape[0])
        th = th.detach()
        extra = None
        if self.part.materialised:  # every point set in one product each way
            g, jt, extra = self.part.stacked_products(th, lm, cut_points)
            obj = tile_leading(self.obj_s, n)
            grad, lag = jt + obj, (obj * th).sum(-1) + (lm * g).sum(-1)
        else:
            lag, grad = [], []
            for j in range(0, n, N):
                g, ctx = self.part.forward(th[j:j + N], self.lead)
                grad.append(self.part.transpose(ctx, lm[j:j + N]) + self.obj_s)
                lag.append((self.obj_s * th[j:j + N]).sum(-1) + (lm[j:j + N] * g).sum(-1))
            lag, grad = torch.cat(lag), torch.cat(grad)
        lb = (lag + space.min_linear(grad) - (grad * th).sum(-1)) * tile_leading(self.cscale, n).squeeze(-1)
        vio = torch.zeros(n, dtype=th.dtype, device=th.device)
        cuts = None
        if self.mD:
            cuts = self.demo_cuts(th)
            vio = cuts[3].max(-1).values.clamp_min(0)
        if self.lin.n_constraints:
            lin_vio = violation(self.lin, th.reshape(*self._stacked_lead(n), self.k)).reshape(n)
            vio = torch.maximum(vio, lin_vio)
        return (tile_leading(self.objf, n) * th).sum(-1), vio, lb.detach(), cuts, extra

    def select(self, local: Tensor) -> "_Problem":
        """The problems ``local (n,)`` (int64 indices into the ``N`` current ones) alone, as a batch ``(1, n)``
        of feasible sets (a batched set: its elements taken, repeats allowed) or ``(n,)`` problems of one set.

        Every per-problem tensor (objective, scalings, cuts, comparison rows) is the same row as before: the
        remaining problems' arithmetic does not change."""
        fs, lin, k = self.fs, self.lin, self.k
        if fs.batch_shape:
            b = local % self.lead[-1]  # problem n = p * B + b of the lead (P, B)
            fs, lin, lead = fs.take(b), lin.take(b), (1, int(local.shape[0]))
        else:
            lead = (int(local.shape[0]),)
        center = fs.space.center().expand(*fs.batch_shape, k).contiguous()
        return _Problem(fs=fs, lin=lin, part=self.part.select(local, lin), lead=lead, objf=self.objf[local],
                        obj_s=self.obj_s[local], cscale=self.cscale[local], lscale=self.lscale[local],
                        diam=self.diam, center=center)


def _setup(fs: FeasibleSet, lin: FeasibleSet, obj: Tensor) -> _Problem:
    """Scale the objective ``obj (P, *batch, k)`` and the comparisons ``lin`` by their gradient norms."""
    space = fs.space
    dt, dev = space.dtype, space.device
    batch = fs.batch_shape
    P, k = obj.shape[0], obj.shape[-1]
    lead = (P, *batch)
    N = math.prod(lead)
    objf = obj.reshape(N, k)
    cnorm = torch.linalg.vector_norm(objf, dim=-1, keepdim=True)
    cscale = torch.where(cnorm > 0, cnorm, torch.ones_like(cnorm))  # (N, 1)
    center = space.center().expand(*batch, k).contiguous()
    if lin.n_constraints:
        ln = lin.gradient_norms(center)  # (*batch, nL)
        lscale = torch.where(ln > 1e-12, ln, torch.ones_like(ln)).unsqueeze(0).expand(P, *ln.shape).reshape(N, -1)
    else:
        lscale = torch.ones(N, 0, dtype=dt, device=dev)
    part = LinearPart(lin, lscale, N, k, dt, dev, P)
    diam = space.diameter().clamp_min(1e-12)
    return _Problem(fs=fs, lin=lin, part=part, lead=lead, objf=objf, obj_s=objf / cscale, cscale=cscale,
                    lscale=lscale, diam=diam, center=center)


# ---------------------------------------------------------------------------------------- iterates
@dataclass(eq=False)
class _Iterate:
    """The primal-dual iterate and what the steps and restarts need.

    ``theta (N, k)``, ``lam (N, C + nL)`` (cuts first), ``omega (N, 1)`` the primal weight, ``op (N, 1)``
    the scaled Jacobian's norm and ``op_vector (N, k)`` its right singular vector (the warm start of the next
    estimate), ``idle (N, C)`` checks each problem's cut has been idle, running sums and count of
    the average since the last restart, the anchor (last restart point), the previous constraint value.
    """

    theta: Tensor
    lam: Tensor
    omega: Tensor
    op: Tensor
    op_vector: Tensor
    idle: Tensor
    sum_theta: Tensor
    sum_lam: Tensor
    count: int
    anchor_theta: Tensor
    anchor_lam: Tensor
    g_prev: Tensor | None = None
    _steps: tuple | None = None

    def step_sizes(self, eta: float) -> tuple[Tensor, Tensor]:
        """The dual and primal steps ``sigma = eta omega / ||J||`` and ``tau = eta / (omega ||J||)``, both
        ``(N, 1)`` in the iterate's dtype; computed again only when ``omega`` or ``op`` is a new tensor (a
        restart, a new estimate, a compaction) or the iterate's dtype changed."""
        s, dt = self._steps, self.theta.dtype
        if s is None or s[0] is not self.omega or s[1] is not self.op or s[2] != eta or s[3].dtype != dt:
            sigma, tau = eta * self.omega / self.op, eta / (self.omega * self.op)
            self._steps = s = (self.omega, self.op, eta, sigma.to(dt), tau.to(dt))
        return s[3], s[4]

    def to_dtype(self, dtype: torch.dtype) -> None:
        """The iterate (``theta``, ``lam``, the previous constraint value) in ``dtype``: the steps' precision
        between two checks (:meth:`LinearPart.step_dtype`), the solve's own for the checks.  The running sums
        stay in the solve's dtype (float32 sums were tried: no measurable gain, and a batch's members then
        drifted from their solves alone by up to 6e-3 with 0.7% more iterations, against 3e-7 and none)."""
        if self.theta.dtype == dtype:
            return
        self.theta, self.lam = self.theta.to(dtype), self.lam.to(dtype)
        if self.g_prev is not None:
            self.g_prev = self.g_prev.to(dtype)

    @classmethod
    def start(cls, pb: _Problem, theta: Tensor, lam: Tensor, omega: Tensor) -> "_Iterate":
        if lam.shape[-1]:
            op, op_vector = pb.part.operator_norm(theta, pb.lead)
        else:
            op, op_vector = torch.ones_like(omega), torch.zeros_like(theta)
        idle = torch.zeros(pb.N, pb.part.C, dtype=torch.int64, device=theta.device)
        return cls(theta=theta, lam=lam, omega=omega, op=op, op_vector=op_vector, idle=idle,
                   sum_theta=theta.clone(), sum_lam=lam.clone(), count=1, anchor_theta=theta.clone(),
                   anchor_lam=lam.clone())

    def select(self, local: Tensor) -> "_Iterate":
        """The rows ``local (n,)`` of every per-problem tensor (``count`` is common: every problem restarts
        at every check)."""
        return _rows(self, local)

    def block(self, rows: slice) -> "_Iterate":
        """The problems ``rows`` (contiguous) as an iterate of their own for :func:`_step`: views of every
        per-problem tensor, so the running sums, updated in place, are the whole iterate's."""
        return _rows(self, rows)


@dataclass(eq=False)
class _Best:
    """The best candidate so far per problem: ``theta (N, k)``, ``lam``, its ``score (N,)`` (max of exact
    violation and gap) and exact ``violation (N,)``, and the best weak-duality bound ``dual (N,)``
    (original units)."""

    theta: Tensor
    lam: Tensor
    score: Tensor
    dual: Tensor
    violation: Tensor

    def select(self, local: Tensor) -> "_Best":
        return _rows(self, local)


def _rows(obj, local: Tensor | slice):
    """A dataclass of per-problem tensors (leading axis ``N``) cut to the rows ``local`` (``(n,)`` indices: copies;
    a slice: views); other fields kept."""
    return dataclasses.replace(obj, **{f.name: getattr(obj, f.name)[local] for f in fields(obj)
                                       if torch.is_tensor(getattr(obj, f.name))})


def _cold_start(pb: _Problem) -> tuple[_Iterate, _Best]:
    """``theta_0 = 0`` projected onto the box, ``lambda_0 = 0``, cuts at ``theta_0`` and the box centre."""
    space, N, k = pb.fs.space, pb.N, pb.k
    dt, dev = space.dtype, space.device
    theta = space.project(torch.zeros(N, k, dtype=dt, device=dev))  # r_0 = 0 (projected onto the box)
    center = pb.center.reshape(1, *pb.fs.batch_shape, k).expand(*pb.lead, k).reshape(N, k)
    pb.add_cuts_at([theta, center], only_violated=False)
    lam = torch.zeros(N, pb.part.C + pb.part.nL, dtype=dt, device=dev)
    omega = torch.ones(N, 1, dtype=dt, device=dev) / pb.diam
    return _Iterate.start(pb, theta, lam, omega), _initial_best(theta, lam)


def _initial_best(theta: Tensor, lam: Tensor) -> _Best:
    N = theta.shape[0]
    inf = torch.full((N,), math.inf, dtype=theta.dtype, device=theta.device)
    return _Best(theta=theta.clone(), lam=lam.clone(), score=inf, dual=-inf, violation=inf.clone())


def _fits(pb: _Problem, state: PDSMState | None) -> bool:
    fs = pb.fs
    return (state is not None and tuple(state.theta.shape) == (pb.N, pb.k)
            and state.n_tc <= fs.n_trajectory_comparisons and state.n_pc <= fs.n_policy_comparisons)


def _warm_start(pb: _Problem, state: PDSMState) -> tuple[_Iterate, _Best]:
    """Start from ``state``: its iterate, cuts and primal weight; new comparisons start at multiplier 0."""
    space, N = pb.fs.space, pb.N
    dt, dev = space.dtype, space.device
    nT, nP = pb.fs.n_trajectory_comparisons, pb.fs.n_policy_comparisons
    part = pb.part
    theta = state.theta.to(dev, dt).clone()
    part.set_cuts(state.cuts.clone(), state.cut_t.clone(), state.cut_demo.clone(), state.cut_norm.clone())
    C0, old = part.C, state.lam

    def zeros(q: int) -> Tensor:
        return torch.zeros(N, q, dtype=dt, device=dev)

    lam = torch.cat([old[:, :C0], old[:, C0:C0 + state.n_tc], zeros(nT - state.n_tc),
                     old[:, C0 + state.n_tc:], zeros(nP - state.n_pc)], -1)
    added = pb.add_cuts_at([theta], only_violated=False)
    if added:
        lam = torch.cat([lam[:, :C0], zeros(added), lam[:, C0:]], -1)
    best = _initial_best(theta, lam)
    if torch.equal(state.objective.to(dev, dt), pb.objf):
        best.dual = state.dual_best.to(dev, dt).clone()  # bounds of a relaxation of the new, smaller set
    return _Iterate.start(pb, theta, lam, state.omega.clone()), best


# ---------------------------------------------------------------------------------------- steps and checks
def _step(pb: "_Problem | _Block", st: _Iterate, eta: float, radius: float) -> None:
    """One step: dual ascent on the extrapolated constraint value ``2 g_k - g_{k-1}``, then the primal step.

    Fused and in place where the old value is not kept (a batch of small audits is bound by the number of
    kernels, not their size); the dual and primal step sizes are :meth:`_Iterate.step_sizes`."""
    st.to_dtype(pb.part.step_dtype())  # float32 on a large batch's rows, until the next check
    g, ctx = pb.part.step_forward(st.theta, pb.lead)
    sigma, tau = st.step_sizes(eta)
    if st.g_prev is None:
        lam = st.lam.addcmul(sigma, g)
    else:  # lam + sigma (2 g - g_prev), as two fused updates
        lam = st.lam.addcmul(sigma, g, value=2.0).addcmul_(sigma, st.g_prev, value=-1.0)
    st.g_prev = g
    st.lam = project_dual_(lam, radius)
    grad = pb.part.step_gradient(ctx, st.lam, pb.step_objective(st.theta.dtype))
    st.theta = pb.project(st.theta.addcmul(tau, grad, value=-1.0))
    st.sum_theta += st.theta  # the sums in the solve's dtype
    st.sum_lam += st.lam
    st.count += 1


@dataclass(eq=False)
class _Block:
    """What :func:`_step` reads of a problem, for a contiguous block of a :class:`_Problem`'s problems: the
    block's step rows (``part``, views), its objective rows in the step dtype and the shared box."""

    parent: _Problem
    part: StepRows
    objective: Tensor
    lead: tuple[int, ...]

    def step_objective(self, dtype: torch.dtype) -> Tensor:
        return self.objective  # made in the step dtype (:func:`_steps`)

    def project(self, theta: Tensor) -> Tensor:
        return self.parent.project(theta)


#: Margin on :func:`_segment_bound`, for the rounding of float32 steps (relative errors of 1e-4 at most).
SEGMENT_MARGIN = 1.01


def _segment_bound(pb: _Problem, st: _Iterate, eta: float, n: int) -> Tensor | None:
    """``(N, 1)``: a bound on ``||lambda||`` over the next ``n`` steps of each problem, or ``None`` (rows not
    materialised).

    A step adds ``sigma (2 g_k - g_{k-1})`` to ``lambda`` and the clamp only shortens it; over the reward space
    ``||g|| = ||J theta - t|| <= ||J||_F max ||theta|| + ||t||`` (:meth:`StepRows.value_bound`).  So
    ``||lambda_0|| + 3 n sigma (||J||_F max ||theta|| + ||t||)``, times :data:`SEGMENT_MARGIN`."""
    rows = pb.part.step_rows()
    if rows is None:
        return None
    sigma, _ = st.step_sizes(eta)
    g_max = rows.value_bound(pb.theta_norm_bound()).to(sigma.dtype)
    lam_norm = torch.linalg.vector_norm(st.lam, dim=-1, keepdim=True).to(sigma.dtype)
    return (lam_norm + 3 * n * sigma * g_max) * SEGMENT_MARGIN


def _segment_radius(pb: _Problem, st: _Iterate, eta: float, radius: float, n: int) -> float:
    """``inf`` when the dual ball ``||lambda|| <= radius`` cannot bind in the next ``n`` steps of any problem
    (:func:`_segment_bound`; then each step's projection is the clamp alone: no norm, no wait for the host),
    else ``radius`` (each step tests the norms itself)."""
    bound = None if radius == math.inf else _segment_bound(pb, st, eta, n)
    if bound is None:
        return radius
    return math.inf if float(bound.max()) <= radius else radius  # NaN fails the test: the per-step projection


def _steps(pb: _Problem, st: _Iterate, eta: float, radius: float, n: int, record: list[int]) -> list[Tensor]:
    """``n`` steps (:func:`_step`) of every problem; ``theta (N, k)`` after each step number in ``record``
    (1 to ``n``), in the steps' dtype.

    Problems do not interact between two checks, so on large materialised rows on the CPU
    (:meth:`StepRows.blocks`) each block of problems goes through the ``n`` steps before the next: its rows
    stay in cache for both products of every step.  The arithmetic is that of one pass, bit for bit."""
    rows = pb.part.step_rows()
    blocks = None if rows is None else rows.blocks()
    if blocks is None:
        return _steps_of(pb, st, eta, radius, n, record)
    dtype = rows.step_dtype()
    st.to_dtype(dtype)
    objective = pb.step_objective(dtype)
    parts, shots = [], []
    for sl in blocks:
        sub = st.block(sl)
        shots.append(_steps_of(_Block(pb, rows.block(sl), objective[sl], (sl.stop - sl.start,)), sub, eta, radius,
                               n, record))
        parts.append(sub)
    st.theta, st.lam = torch.cat([b.theta for b in parts]), torch.cat([b.lam for b in parts])
    st.g_prev = torch.cat([b.g_prev for b in parts])  # type: ignore[misc]
    st.count += n
    return [torch.cat(shot) for shot in zip(*shots)]


def _steps_of(pb: "_Problem | _Block", st: _Iterate, eta: float, radius: float, n: int,
              record: list[int]) -> list[Tensor]:
    """:func:`_steps` on one pass over the problems of ``pb``."""
    shots, wanted = [], set(record)
    for j in range(1, n + 1):
        _step(pb, st, eta, radius)
        if j in wanted:
            shots.append(st.theta)
    return shots


@dataclass(eq=False)
class _Candidate:
    """The better of the current and averaged iterate at a check, with the cuts met at both, and the values of
    the cuts at the candidate and the best point, ``slack (N, 2, C)`` (``None``: not computed; :func:`_prune_cuts`
    then computes them)."""

    theta: Tensor
    lam: Tensor
    violation: Tensor
    current_violation: Tensor
    cuts: list
    slack: Tensor | None = None

    def select(self, local: Tensor) -> "_Candidate":
        out = _rows(self, local)
        out.cuts = [None if c is None else tuple(x[local] for x in c) for c in self.cuts]
        return out


def _check(pb: _Problem, st: _Iterate, best: _Best, it: int) -> _Candidate:
    """Assess the current and averaged iterates; keep the best candidate and the best dual bound."""
    if not (torch.isfinite(st.theta).all() and torch.isfinite(st.lam).all()):
        raise InputDataError(f"PDSM: non-finite iterate at iteration {it} (check the inputs for inf/NaN)")
    avg_theta, avg_lam = st.sum_theta / st.count, st.sum_lam / st.count
    o, v, lb, cuts, values = pb.assess(torch.cat([avg_theta, st.theta]), torch.cat([avg_lam, st.lam]),
                                       best.theta.unsqueeze(1) if pb.part.C else None)
    (o_a, o_c), (v_a, v_c), (lb_a, lb_c) = o.chunk(2), v.chunk(2), lb.chunk(2)
    cuts_a, cuts_c = (None, None) if cuts is None else (tuple(x[:pb.N] for x in cuts), tuple(x[pb.N:] for x in cuts))
    best.dual = torch.maximum(best.dual, torch.maximum(lb_a, lb_c))
    score_a = torch.maximum(v_a, o_a - best.dual)
    score_c = torch.maximum(v_c, o_c - best.dual)
    use_avg = (score_a <= score_c).unsqueeze(-1)
    cand = _Candidate(theta=torch.where(use_avg, avg_theta, st.theta), lam=torch.where(use_avg, avg_lam, st.lam),
                      violation=torch.where(use_avg.squeeze(-1), v_a, v_c), current_violation=v_c,
                      cuts=[cuts_c, cuts_a])
    cand_score = torch.minimum(score_a, score_c)
    better = (cand_score < best.score).unsqueeze(-1)
    if values is not None:  # (N, 3, C) at the average, the current and the old best: at the candidate and new best
        at_cand = torch.where(use_avg, values[:, 0], values[:, 1])
        cand.slack = torch.stack([at_cand, torch.where(better, at_cand, values[:, 2])], 1)
    best.theta = torch.where(better, cand.theta, best.theta)
    best.lam = torch.where(better, cand.lam, best.lam)
    best.violation = torch.where(better.squeeze(-1), cand.violation, best.violation)
    best.score = torch.minimum(best.score, cand_score)
    return cand


def _select_duals(st: _Iterate, best: _Best, cand: _Candidate, fn: Callable[[Tensor], Tensor]) -> None:
    """Apply a column map ``fn`` to every multiplier-shaped tensor (cuts were dropped or added)."""
    st.lam, st.sum_lam, st.anchor_lam = fn(st.lam), fn(st.sum_lam), fn(st.anchor_lam)
    best.lam, cand.lam = fn(best.lam), fn(cand.lam)
    if st.g_prev is not None:  # without restarts the extrapolation needs the previous value of every row
        st.g_prev = fn(st.g_prev)


def _prune_cuts(pb: _Problem, st: _Iterate, best: _Best, cand: _Candidate) -> Tensor:
    """Drop each problem's cuts idle for :data:`PRUNE_CHECKS` checks (zero multiplier and slack by a margin), per
    problem: a dropped cut becomes a zero row of its problem (its multiplier stays 0), and slots no problem uses go.
    Returns which problems lost a cut ``(N,)``."""
    part = pb.part
    none = torch.zeros(pb.N, dtype=torch.bool, device=st.theta.device)
    if not part.C:
        return none
    Cn = part.C
    zero = (st.lam[:, :Cn] == 0) & (cand.lam[:, :Cn] == 0) & (best.lam[:, :Cn] == 0)
    values = cand.slack if cand.slack is not None else part.cut_values(torch.stack([cand.theta, best.theta], 1))
    cand.slack = None  # the cuts change next
    slack = (values < -PRUNE_MARGIN * pb.diam).all(1)
    st.idle = torch.where(zero & slack & (part.cut_demo >= 0), st.idle + 1, torch.zeros_like(st.idle))
    drop = st.idle >= PRUNE_CHECKS
    if not bool(drop.any()):
        return none
    part.clear_cuts(drop)
    st.idle = st.idle.masked_fill(drop, 0)
    pad = torch.zeros(pb.N, part.nL, dtype=torch.bool, device=drop.device)
    _select_duals(st, best, cand, lambda x: x.masked_fill(torch.cat([drop, pad], 1), 0.0))
    _drop_unused_slots(pb, st, best, cand)
    return drop.any(1)


def _drop_unused_slots(pb: _Problem, st: _Iterate, best: _Best, cand: _Candidate | None) -> None:
    """Remove the cut slots that no problem uses (zero rows everywhere: storage only)."""
    part = pb.part
    keep = (part.cut_demo >= 0).any(0)
    if bool(keep.all()):
        return
    part.keep_cuts(keep)
    st.idle = st.idle[:, keep]
    sel = torch.cat([keep, torch.ones(part.nL, dtype=torch.bool, device=keep.device)])
    st.lam, st.sum_lam, st.anchor_lam = st.lam[:, sel], st.sum_lam[:, sel], st.anchor_lam[:, sel]
    best.lam = best.lam[:, sel]
    if cand is not None:
        cand.lam = cand.lam[:, sel]
        cand.slack = None if cand.slack is None else cand.slack[..., keep]
    if st.g_prev is not None:
        st.g_prev = st.g_prev[:, sel]


def _add_cuts(pb: _Problem, st: _Iterate, best: _Best, cand: _Candidate) -> Tensor:
    """Add the cuts the candidates violate (the old dual bounds stay valid: they bound a relaxation).
    Returns which problems gained a cut ``(N,)``."""
    if not pb.mD:
        return torch.zeros(pb.N, dtype=torch.bool, device=st.theta.device)
    added, gained = pb.add_cuts(cand.cuts, only_violated=True)
    if not added:
        return gained
    st.idle = torch.cat([st.idle, torch.zeros(pb.N, added, dtype=st.idle.dtype, device=st.idle.device)], 1)
    pad = torch.zeros(pb.N, added, dtype=st.lam.dtype, device=st.lam.device)
    C_old = pb.part.C - added
    _select_duals(st, best, cand, lambda x: torch.cat([x[:, :C_old], pad, x[:, C_old:]], -1))
    return gained


def _refresh_norms(pb: _Problem, st: _Iterate, changed: Tensor) -> None:
    """Re-estimate ``||J||`` of the problems whose rows changed (``changed (N,)``), after the check's prune and
    add: :data:`REFRESH_ITERATIONS` power iterations from each problem's previous singular vector (a few cuts
    move it little), so a problem's estimate is what it gets alone."""
    idx = changed.nonzero().reshape(-1)
    if not idx.numel():
        return
    if idx.numel() == pb.N:
        st.op, st.op_vector = pb.part.operator_norm(st.theta, pb.lead, REFRESH_ITERATIONS, st.op_vector)
        return
    sub = pb.select(idx)
    op, vector = sub.part.operator_norm(st.theta[idx], sub.lead, REFRESH_ITERATIONS, st.op_vector[idx])
    st.op, st.op_vector = st.op.index_copy(0, idx, op), st.op_vector.index_copy(0, idx, vector)


def _restart(st: _Iterate, cand: _Candidate) -> None:
    """Restart from the candidate; the primal weight moves to balance the primal and dual distances."""
    d_th = torch.linalg.vector_norm(cand.theta - st.anchor_theta, dim=-1, keepdim=True)
    d_lm = torch.linalg.vector_norm(cand.lam - st.anchor_lam, dim=-1, keepdim=True)
    st.omega = update_primal_weight(st.omega, d_th, d_lm)
    st.theta, st.lam = cand.theta.clone(), cand.lam.clone()
    st.anchor_theta, st.anchor_lam = st.theta.clone(), st.lam.clone()
    st.sum_theta, st.sum_lam, st.count = st.theta.clone(), st.lam.clone(), 1
    st.g_prev = None


# ---------------------------------------------------------------------------------------- results
def _multipliers(pb: _Problem, best: _Best) -> Tensor:
    """Multipliers in the original units ``(N, mD + nL)``: cuts summed per demonstration, comparisons unscaled."""
    part, N, mD = pb.part, pb.N, pb.mD
    lam_s = best.lam * pb.cscale
    C = part.C
    lam_demo = torch.zeros(N, mD, dtype=lam_s.dtype, device=lam_s.device)
    if C and mD:
        ids = part.cut_demo.clamp_min(0)  # each cut was divided by its norm (rhs too)
        contrib = torch.where(part.cut_demo >= 0, lam_s[:, :C] / part.cut_norm, torch.zeros_like(lam_s[:, :C]))
        lam_demo = lam_demo.scatter_add(1, ids, contrib)
    lam_lin = lam_s[:, C:] / pb.lscale if part.nL else lam_s[:, C:]
    return torch.cat([lam_demo, lam_lin], -1)


def _freeze(pb: _Problem, st: _Iterate, best: _Best, cand: _Candidate, out: Outcome, done: Tensor,
            it: int) -> tuple[_Problem, _Iterate, _Best, _Candidate]:
    """Freeze the problems where ``done (n,)`` (results written to ``out``) and compact the batch to the others:
    every per-problem tensor cut to their rows, the cut slots none of them uses removed."""
    out.write(pb, st, best, _multipliers(pb, best), done, it)
    local = out.members.keep(~done)
    pb, st, best, cand = pb.select(local), st.select(local), best.select(local), cand.select(local)
    _drop_unused_slots(pb, st, best, cand)
    return pb, st, best, cand


def adaptive_schedule(fs: FeasibleSet, lin: FeasibleSet, obj: Tensor, c_theta: Tensor, cfg, report,
                      trace: HistoryRecorder | None, state: PDSMState | None):
    """The adaptive schedule for ``obj (P, *batch, k)`` (``min <obj, theta>``); ``lin`` is ``fs`` without
    demonstrations, ``c_theta (*batch, k)`` the application (the trace records ``<c_theta, theta>``),
    ``report(it, theta, violation, dual)`` the progress reporter, ``trace`` the history (``None``: none kept).

    Each of the ``N = P * prod(batch)`` problems stops on its own: at the first check where it meets the
    stopping rule it is frozen and the batch compacted (:func:`_freeze`), so it ends exactly where it would
    have alone, and later iterations cost only the problems still running.

    Returns ``(theta (P, *batch, k), multipliers, dual bound (P, *batch), status, iterations, state,
    iterations per problem (P, *batch))``.
    """
    pb = _setup(fs, lin, obj)
    lead, objf = pb.lead, pb.objf
    warm = _fits(pb, state)
    st, best = _warm_start(pb, state) if warm else _cold_start(pb)
    out = Outcome(pb)
    eta = 0.9 if cfg.step_size is None else float(cfg.step_size)
    radius = 1e6 if cfg.radius is None else float(cfg.radius)
    tolerance = cfg.tol * fs.space.tolerance_unit()
    nan = torch.full(lead, math.nan, dtype=obj.dtype, device=obj.device)
    status, K, it = Status.MAX_ITERATIONS, cfg.iterations, 0
    while it < K:
        end = min((it // cfg.check_every + 1) * cfg.check_every, K)  # the next check
        record = [] if trace is None else \
            [j - it for j in range(it + 1, end + 1) if j % cfg.record_every == 0 or j == 1]
        seg_radius = _segment_radius(pb, st, eta, radius, end - it)
        for j, theta in zip(record, _steps(pb, st, eta, seg_radius, end - it, record)):
            th_now = out.members.scatter(out.theta.clone(), theta.to(objf.dtype)).reshape(*lead, pb.k)
            trace.record(it + j, (c_theta.unsqueeze(0) * th_now).sum(-1), nan, th_now, fresh=True)
        it = end
        st.to_dtype(objf.dtype)  # the checks in the solve's precision
        cand = _check(pb, st, best, it)
        if trace is not None:
            trace.set_violation(it, out.members.scatter(out.violation.clone(), cand.current_violation).reshape(lead))
        done = best.score <= tolerance
        shown_theta = torch.where(done.unsqueeze(-1), best.theta, cand.theta)  # a frozen problem shows its result
        th_all, vio_all, dual_all = out.progress(shown_theta, torch.where(done, best.violation, cand.violation),
                                                 best.dual)
        stop = report(it, th_all.reshape(*lead, pb.k), vio_all.reshape(lead), dual_all.reshape(lead))
        if bool(done.all()):
            status = Status.CONVERGED
            break
        if stop:
            status = Status.STOPPED
            break
        if bool(done.any()):
            pb, st, best, cand = _freeze(pb, st, best, cand, out, done, it)
        dropped = _prune_cuts(pb, st, best, cand)
        _refresh_norms(pb, st, dropped | _add_cuts(pb, st, best, cand))
        if cfg.restarts:
            _restart(st, cand)
    iterations = it
    st.to_dtype(objf.dtype)
    out.write(pb, st, best, _multipliers(pb, best), torch.ones(pb.N, dtype=torch.bool, device=objf.device),
              iterations)
    new_state = out.state(objf, fs.n_trajectory_comparisons, fs.n_policy_comparisons, iterations,
                          state if warm else None)
    return (out.theta.reshape(*lead, pb.k), out.multipliers.reshape(*lead, -1), out.dual.reshape(lead), status,
            iterations, new_state, out.iterations.reshape(lead))

