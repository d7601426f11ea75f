"""Exact LP backend (scipy ``linprog`` with HiGHS, sparse matrices): the reference for m and M.

The demonstration constraint ``J*(r; p_D) - <d^E, r> <= t`` is convex but not linear; with
value variables ``V_h(s)`` for ``h = 0..H-1`` (``V_H = 0``) it becomes the linear system

    V_h(s) >= r_h(s, a) + sum_s' p_h(s'|s, a) V_{h+1}(s')   for all (h, s, a)
    <mu_D, V_0> - <d^E, r> <= t,

exact because the smallest ``V`` satisfying the first family is the optimal value ``V*``.  A bad
demonstration (sign ``-1``, ``<d^E, r> - min_pi J^pi(r) <= t``) is the same system on ``-r``:
its Bellman rows use ``sign * r`` and its row ``-sign <d^E, r>``.
Variables: ``theta (k)`` in its box, then ``V`` per demonstration (free).  scipy is imported
lazily: only this backend needs it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from ..errors import InfeasibleFeedbackError, InputDataError, RobrelError
from ..model.feasible_set import FeasibleSet
from ..model.unsatisfiable import raise_if_unsatisfiable, unsatisfiable_rows
from ..model.scalar_input import check_choice, check_real
from ..model.tensor_input import is_real
from .result import BoundResult, ProgressCallback, SolverProgress, Status
from .shared import check_objective, check_senses

__all__ = ["LPConfig", "lp_bounds", "lp_bound", "slater_slack", "SlackResult", "minimum_total_violation", "lp_size", "lp_nonzeros",
           "LP_SOLVERS"]


@dataclass(frozen=True)
class _LPData:
    A: object  # scipy.sparse.csr_matrix, rows = [Bellman rows..., constraint rows...]
    b: np.ndarray
    n_bellman: int
    k: int
    n_vars: int


def _theta_rows(fs: FeasibleSet) -> tuple[object, np.ndarray]:
    """Constraint rows in theta-space: linear parts of every constraint ``(n, k)`` and the rhs ``(n,)``.

    For demonstrations the row holds only ``-Phi^T d^E``; the ``V`` part is added separately.
    Rows in constraint order: demonstrations, trajectory and policy comparisons (built in reward
    space, then pulled back through the features), linear feedback (already in theta-space).
    """
    import scipy.sparse as sp

    H, S, A = fs.space.shape
    X = H * S * A
    mD, mT = fs.n_demonstrations, fs.n_trajectory_comparisons
    blocks = []
    if mD:
        blocks.append(sp.csr_matrix(-(fs.demo_expert.reshape(mD, X) * fs.demo_sign.reshape(mD, 1)).cpu().numpy()))
    if mT:
        pref = fs.tc_preferred.cpu().numpy()
        rej = fs.tc_rejected.cpu().numpy()
        rows = np.repeat(np.arange(mT), H)
        data = np.concatenate([np.ones(mT * H), -np.ones(mT * H)])
        blocks.append(sp.coo_matrix((data, (np.concatenate([rows, rows]), np.concatenate([rej.ravel(), pref.ravel()]))),
                                    shape=(mT, X)).tocsr())
    if fs.n_policy_comparisons:
        blocks.append(sp.csr_matrix(fs.pc_coef.reshape(-1, X).cpu().numpy()))
    R = sp.vstack(blocks).tocsr() if blocks else sp.csr_matrix((0, X))
    if fs.space.features is not None:
        R = sp.csr_matrix(R @ fs.space.features.reshape(X, -1).cpu().numpy())
    if fs.n_linear_feedback:
        R = sp.vstack([R, sp.csr_matrix(fs.lf_coef.cpu().numpy())]).tocsr()
    return R, fs.tensors.thresholds().cpu().numpy()


def _build(fs: FeasibleSet) -> _LPData:
    import scipy.sparse as sp

    if fs.batch_shape != ():
        raise InputDataError("the LP backend takes a single feasible set (solve batches element by element)")
    fs.space.require_box("the LP backend")
    H, S, A = fs.space.shape
    k = fs.space.dim
    mD = fs.n_demonstrations
    nV = mD * H * S
    n_vars = k + nV
    R, rhs = _theta_rows(fs)
    n = R.shape[0]
    # --- Bellman rows: r_h(s,a) - V_h(s) + sum_s' p V_{h+1}(s') <= 0
    bell_rows, bell_cols, bell_data = [], [], []
    if mD:
        P = fs.demo_transitions.cpu().numpy()  # (mD, H, S, A, S)
        row_id = np.arange(mD * H * S * A).reshape(mD, H, S, A)
        vcol = k + np.arange(nV).reshape(mD, H, S)
        # reward part: sign * r (a bad demonstration's values are those of -r)
        sign = fs.demo_sign.cpu().numpy()
        if fs.space.features is None:
            th = np.broadcast_to(np.arange(H * S * A).reshape(1, H, S, A), (mD, H, S, A))
            bell_rows.append(row_id.ravel()); bell_cols.append(th.ravel())
            bell_data.append(np.repeat(sign, H * S * A))
        else:
            phi = fs.space.features.cpu().numpy()  # (H, S, A, k)
            hh, ss, aa, jj = np.nonzero(phi)
            for i in range(mD):
                bell_rows.append(row_id[i, hh, ss, aa]); bell_cols.append(jj)
                bell_data.append(sign[i] * phi[hh, ss, aa, jj])
        # -V_h(s)
        bell_rows.append(row_id.ravel())
        bell_cols.append(np.broadcast_to(vcol[:, :, :, None], (mD, H, S, A)).ravel())
        bell_data.append(-np.ones(row_id.size))
        # + p_h(s'|s,a) V_{h+1}(s') for h < H-1
        if H > 1:
            ii, hh, ss, aa, tt = np.nonzero(P[:, : H - 1])
            bell_rows.append(row_id[ii, hh, ss, aa]); bell_cols.append(vcol[ii, hh + 1, tt])
            bell_data.append(P[ii, hh, ss, aa, tt])
    n_bell = mD * H * S * A
    Bm = sp.coo_matrix(
        (np.concatenate(bell_data) if bell_data else np.zeros(0),
         (np.concatenate(bell_rows) if bell_rows else np.zeros(0, int),
          np.concatenate(bell_cols) if bell_cols else np.zeros(0, int))),
        shape=(n_bell, n_vars),
    )
    # --- feedback rows: theta part, plus <mu, V_0> for demonstrations
    Rfull = sp.hstack([R, sp.csr_matrix((n, nV))]).tocsr() if nV else R.tocsr()
    if mD:
        mu = fs.demo_initial.cpu().numpy()
        vcol = k + np.arange(nV).reshape(mD, H, S)
        ii, ss = np.nonzero(mu)
        Vpart = sp.coo_matrix((mu[ii, ss], (ii, vcol[ii, 0, ss])), shape=(n, n_vars))
        Rfull = (Rfull + Vpart).tocsr()
    A_ub = sp.vstack([Bm.tocsr(), Rfull]).tocsr()
    b_ub = np.concatenate([np.zeros(n_bell), rhs])
    return _LPData(A=A_ub, b=b_ub, n_bellman=n_bell, k=k, n_vars=n_vars)


def _bounds(fs: FeasibleSet, n_vars: int) -> list[tuple[float | None, float | None]]:
    lo = fs.space.lower.cpu().numpy()
    hi = fs.space.upper.cpu().numpy()
    return [(float(a), float(b)) for a, b in zip(lo, hi)] + [(None, None)] * (n_vars - fs.space.dim)


def _infeasible_message(fs: FeasibleSet) -> str:
    linear = f", {fs.n_linear_feedback} linear feedback rows" if fs.n_linear_feedback else ""
    return (f"the feasible set is empty: no reward in the box satisfies all {fs.n_constraints} constraints "
            f"({fs.n_demonstrations} demonstrations, {fs.n_trajectory_comparisons} trajectory comparisons, "
            f"{fs.n_policy_comparisons} policy comparisons{linear})")


#: HiGHS algorithms :class:`LPConfig` accepts: ``"auto"`` or scipy's ``linprog`` method names.
LP_SOLVERS = ("auto", "highs", "highs-ipm", "highs-ds")
#: ``solver="auto"`` runs interior point (with crossover) above this many LP variables, HiGHS' own choice
#: (dual simplex) below: both bounds at (50, 4, 10), 3,000 variables, 3.1 s vs 7.8 s; at (12, 3, 5) equal.
LP_IPM_VARIABLES = 2_000
#: HiGHS' primal and dual feasibility tolerances (its own defaults are 1e-7), for every LP of this module. On a set
#: with an empty interior a default-tolerance solution can violate a constraint by 1e-9 and gain far more than that
#: in the objective: on ``random_problem(5, 3, 3, seed=23305, demonstrations=3, trajectory_comparisons=6,
#: slack=0.0)`` HiGHS gave ``m = -0.770762`` from a reward violating a demonstration by 1.8e-9, against
#: ``-0.766043`` at 1e-10, whose reward violates nothing (4e-16), and PDSM's weak-duality bound ``-0.768761`` lies
#: between them. At 1e-10 the families' LPs at (50, 4, 10) and (100, 5, 20) solve in the same time to the same
#: values, and 300 random small LPs (most with empty interiors) move by 4e-14 at most.
LP_FEASIBILITY_TOLERANCE = 1e-10


@dataclass(frozen=True)
class LPConfig:
    """Settings of :func:`lp_bounds`.

    Attributes:
        solver: ``"auto"`` (interior point above :data:`LP_IPM_VARIABLES` variables, else HiGHS'
            choice), ``"highs"`` (HiGHS picks the algorithm), ``"highs-ipm"`` (interior point with
            crossover: an exact vertex, faster on the large value-variable LPs) or ``"highs-ds"``
            (dual simplex).
        time_limit: HiGHS time limit in seconds per bound, or ``None``.
        feasibility_tolerance: HiGHS' primal and dual feasibility tolerances
            (:data:`LP_FEASIBILITY_TOLERANCE`).
    """

    solver: str = "auto"
    time_limit: float | None = None
    feasibility_tolerance: float = LP_FEASIBILITY_TOLERANCE

    def __post_init__(self) -> None:
        check_choice(self.solver, "solver", LP_SOLVERS)
        object.__setattr__(self, "time_limit", check_real(self.time_limit, "time_limit", optional=True))
        tol = self.feasibility_tolerance
        if not (is_real(tol) and math.isfinite(tol) and 0 < tol < 1):
            raise InputDataError(f"feasibility_tolerance must be a number in (0, 1), got {tol!r}")
        object.__setattr__(self, "feasibility_tolerance", float(tol))


def _tolerances(tol: float = LP_FEASIBILITY_TOLERANCE) -> dict[str, float]:
    """HiGHS options for ``tol`` as both the primal and the dual feasibility tolerance."""
    return {"primal_feasibility_tolerance": float(tol), "dual_feasibility_tolerance": float(tol)}


#: ``scipy.optimize.linprog``'s status for HiGHS' numerical difficulties.
NUMERICAL_DIFFICULTIES = 4


def _highs(obj: np.ndarray, A, b: np.ndarray, bounds, solver: str, options: dict):
    """``linprog`` by HiGHS; where it reports numerical difficulties (status 4), the other algorithm (interior point
    for simplex, dual simplex for interior point), then both at ten times the feasibility tolerances.

    At the tolerances of :data:`LP_FEASIBILITY_TOLERANCE` HiGHS' simplex can stop with status 4 ("Not Set") on a
    nearly degenerate LP: one of the 2 x 16 coordinate bounds of ``random_problem(12, 3, 8, seed=2, features=16,
    slack=0.02, ...)`` did, with the data built under one torch thread, and ``deploy_reward(method="lp")`` failed;
    interior point with crossover solves it to the same vertex (violation 1e-15).  Every answer is still an
    optimal vertex, and its violation is measured exactly afterwards.
    """
    from scipy.optimize import linprog

    other = "highs-ds" if solver == "highs-ipm" else "highs-ipm"
    tol = options.get("primal_feasibility_tolerance", LP_FEASIBILITY_TOLERANCE)
    for method, scale in ((solver, 1.0), (other, 1.0), (solver, 10.0), (other, 10.0)):
        res = linprog(obj, A_ub=A, b_ub=b, bounds=bounds, method=method,
                      options={**options, **_tolerances(tol * scale)})
        if res.status != NUMERICAL_DIFFICULTIES:
            return res
    return res


def lp_bounds(fs: FeasibleSet, c: Tensor, config: LPConfig | None = None, *,
              senses: Sequence[str] = ("min", "max"),
              callback: ProgressCallback | None = None) -> tuple[BoundResult, ...]:
    """Exact ``senses`` bounds of ``<c, r>`` over ``fs`` (single or a batch, solved one problem at a time).

    Args:
        fs: a feasible set (a batch is solved element by element, in this process).
        c: ``(*batch, H, S, A)`` or ``(H, S, A)`` objective in reward space (``d^pi1 - d^pi2``).
        config: :class:`LPConfig`.
        senses: the bounds, ``"min"`` and/or ``"max"``.
        callback: a :class:`SolverProgress` after each solved problem (``iteration`` counts them).

    Raises:
        InfeasibleFeedbackError: a feasible set is empty.
        RobrelError: HiGHS stopped without an optimal solution (time limit, numerical trouble).
    """
    cfg = config or LPConfig()
    senses = check_senses(senses)
    c = check_objective(fs, c)
    t0 = time.perf_counter()
    if fs.batch_shape == ():
        built = _timed_build(fs)  # one LP matrix serves every sense
        results = [[_solve_one(fs, c, s, cfg, built, i == 0)] for i, s in enumerate(senses)]
    else:
        results = [[] for _ in senses]
        B = fs.batch_shape[0]
        for b in range(B):
            fs_b = fs[b]
            built = _timed_build(fs_b)
            for i, s in enumerate(senses):
                results[i].append(_solve_one(fs_b, c[b], s, cfg, built, i == 0))
            if callback is not None:
                callback(_progress(senses, results, b + 1, B, t0))
        results = [[_stack(r)] for r in results]
    out = tuple(r[0] for r in results)
    if callback is not None and fs.batch_shape == ():
        callback(_progress(senses, [[r] for r in out], 1, 1, t0))
    return out


def lp_bound(fs: FeasibleSet, c: Tensor, sense: str = "min", config: LPConfig | None = None) -> BoundResult:
    """One exact bound (``"min"`` or ``"max"``): :func:`lp_bounds` with one sense."""
    return lp_bounds(fs, c, config, senses=(sense,))[0]


def _progress(senses, results, done: int, total: int, t0: float) -> SolverProgress:
    last = [r[-1] for r in results]
    return SolverProgress(method="lp", senses=tuple(senses), iteration=done, max_iterations=total,
                          value=torch.stack([r.value for r in last]), dual_bound=torch.stack([r.dual_bound for r in last]),
                          violation=torch.stack([r.max_violation for r in last]),
                          theta=torch.stack([r.theta for r in last]), seconds=time.perf_counter() - t0)


def _stack(results: Sequence[BoundResult]) -> BoundResult:
    """One batched result from per-problem LP results (multipliers padded to the longest)."""
    first = results[0]
    return BoundResult(
        sense=first.sense,
        value=torch.stack([r.value for r in results]),
        theta=torch.stack([r.theta for r in results]),
        reward=torch.stack([r.reward for r in results]),
        multipliers=torch.nn.utils.rnn.pad_sequence([r.multipliers for r in results], batch_first=True),
        max_violation=torch.stack([r.max_violation for r in results]),
        status=Status.OPTIMAL,
        method="lp",
        iterations=None,
        seconds=sum(r.seconds for r in results),
        dual_bound=torch.stack([r.dual_bound for r in results]),
    )


def _timed_build(fs: FeasibleSet) -> tuple[_LPData, float]:
    """:func:`_build` and the seconds it took, after the test for constraints no reward satisfies
    (:func:`~robrel_torch.model.unsatisfiable.unsatisfiable_error`: the set is empty, and a threshold beyond HiGHS'
    range, ``|t| >= 1e20``, would fail as a model error)."""
    t0 = time.perf_counter()
    raise_if_unsatisfiable(fs)
    return _build(fs), time.perf_counter() - t0


def _solve_one(fs: FeasibleSet, c: Tensor, sense: str, cfg: LPConfig, built: tuple[_LPData, float],
               first: bool) -> BoundResult:
    """Exact ``min`` / ``max`` of ``<c, r>`` over a single feasible set, ``c (H, S, A)``, from its LP ``built``
    once for every sense (:func:`_timed_build`: the data and the seconds it took, counted in the
    ``first`` sense's ``seconds``)."""
    data, build_seconds = built
    t0 = time.perf_counter() - (build_seconds if first else 0.0)
    ctheta = fs.space.pullback(c.to(fs.space.device, fs.space.dtype)).cpu().numpy()
    sign = 1.0 if sense == "min" else -1.0
    obj = np.zeros(data.n_vars)
    obj[: data.k] = sign * ctheta
    options = {"presolve": True, **_tolerances(cfg.feasibility_tolerance)}
    if cfg.time_limit is not None:
        options["time_limit"] = float(cfg.time_limit)
    solver = cfg.solver
    if solver == "auto":
        solver = "highs-ipm" if data.n_vars > LP_IPM_VARIABLES else "highs"
    res = _highs(obj, data.A, data.b, _bounds(fs, data.n_vars), solver, options)
    if res.status == 2:
        raise InfeasibleFeedbackError(_infeasible_message(fs))
    if res.status != 0:
        raise RobrelError(f"LP solver stopped without an optimal solution (HiGHS status {res.status}: {res.message})")
    theta = torch.as_tensor(res.x[: data.k], dtype=fs.space.dtype, device=fs.space.device)
    marg = np.asarray(res.ineqlin.marginals)[data.n_bellman:]
    lam = torch.as_tensor(-marg, dtype=fs.space.dtype, device=fs.space.device).clamp_min(0)
    value = torch.as_tensor(sign * res.fun, dtype=fs.space.dtype, device=fs.space.device)
    return BoundResult(
        sense=sense,
        value=value,
        theta=theta,
        reward=fs.space.reward(theta),
        multipliers=lam,
        max_violation=fs.violation(theta),
        status=Status.OPTIMAL,
        method="lp",
        iterations=None,
        seconds=time.perf_counter() - t0,
        dual_bound=value,
    )


@dataclass(frozen=True, eq=False)
class SlackResult:
    """Slater slack of a feasible set.

    Attributes:
        xi: largest ``xi`` (capped at ``cap``) such that some reward in the box has
            ``g_i <= -xi`` for every constraint; negative when the feasible set is empty.
        theta: ``(k,)`` a reward attaining it (the most strictly feasible reward).
        multipliers: ``(n,)`` float64 optimal dual multipliers ``>= 0`` of the constraints (stacking order;
            they sum to 1 below the cap), from the exact LP; ``None`` from other backends.  When the set is
            empty the constraints with a positive multiplier are an infeasible subset (LP duality).
    """

    xi: float
    theta: Tensor
    multipliers: Tensor | None = None


def slater_slack(fs: FeasibleSet, *, cap: float | None = None) -> SlackResult:
    """Largest margin ``xi`` with which some reward in the box satisfies every constraint (an LP).

    ``xi > 0``: Slater's condition holds (strictly feasible reward); ``xi < 0``: the feasible
    set is empty; ``xi ~ 0``: feasible but without a strictly feasible point.  With no
    constraints the slack is ``cap`` (default ``H``, the scale of every constraint).
    """
    import scipy.sparse as sp

    H = fs.space.shape[0]
    cap = float(H if cap is None else cap)
    data = _build(fs)
    n = data.A.shape[0] - data.n_bellman
    col = sp.vstack([sp.csr_matrix((data.n_bellman, 1)), sp.csr_matrix(np.ones((n, 1)))])
    A = sp.hstack([data.A, col]).tocsr()
    obj = np.zeros(data.n_vars + 1)
    obj[-1] = -1.0
    shift, b = _slack_shift(data)
    bounds = _bounds(fs, data.n_vars) + [(None, cap - shift)]
    res = _highs(obj, A, b, bounds, "highs", _tolerances())
    if res.status != 0:
        raise RobrelError(f"slack LP failed (HiGHS status {res.status}: {res.message})")
    theta = torch.as_tensor(res.x[: data.k], dtype=fs.space.dtype, device=fs.space.device)
    marginals = getattr(getattr(res, "ineqlin", None), "marginals", None)
    lam = None if marginals is None else torch.as_tensor(-np.asarray(marginals)[data.n_bellman:], dtype=torch.float64)
    return SlackResult(xi=shift + float(res.x[-1]), theta=theta, multipliers=lam)


#: The slack LP measures its slack from the least threshold when one lies below ``-SHIFT_FROM`` (see
#: :func:`_slack_shift`); every other set keeps its LP as it is.
SHIFT_FROM = 1e12


def _slack_shift(data: _LPData) -> tuple[float, np.ndarray]:
    """``(shift, rhs)``: the slack LP in the variable ``xi' = xi - shift``, ``shift`` the least feedback threshold
    when it lies below ``-SHIFT_FROM`` (else 0).  The change of variable is exact, and it keeps a threshold
    beyond HiGHS' range (``t <= -1e20``, which it reads as ``-inf`` and refuses) in it: the feedback rows'
    right-hand sides become ``t_i - shift >= 0``, the cap ``cap - shift``."""
    rhs = data.b[data.n_bellman:]
    least = float(rhs.min()) if rhs.size else 0.0
    if least >= -SHIFT_FROM:
        return 0.0, data.b
    b = data.b.copy()
    b[data.n_bellman:] -= least
    return least, b


def lp_size(fs: FeasibleSet) -> int:
    """Number of LP variables (theta plus value variables): a proxy for the exact backends' cost."""
    H, S, _ = fs.space.shape
    return fs.space.dim + fs.n_demonstrations * H * S


def lp_nonzeros(fs: FeasibleSet) -> int:
    """Non-zeros of the LP's constraint matrix, counted without building it (per element of a batch).

    Bellman rows: the reward part (1 entry tabular, the features' non-zeros otherwise), ``-V_h(s)``
    and the successors of ``(h, s, a)``; feedback rows: ``2 H`` a trajectory comparison, the
    occupancy's support (times the features' width) for expert and policy terms, the non-zero
    coefficients of a linear-feedback row.
    """
    H, S, A = fs.space.shape
    k = fs.space.dim
    mD = fs.n_demonstrations
    feats = fs.space.features
    per_entry = 1 if feats is None else max(1, int((feats != 0).sum(-1).max()))

    def theta_row(support: Tensor) -> int:  # non-zeros of theta-space rows with this many reward entries each
        return int(torch.clamp(support * per_entry, max=k).sum())

    nnz = 0
    if mD:
        nnz += mD * H * S * A * (per_entry + 1)
        nnz += int((fs.demo_transitions[:, : H - 1] > 0).sum()) if H > 1 else 0
        nnz += int((fs.demo_initial > 0).sum()) + theta_row((fs.demo_expert != 0).reshape(mD, -1).sum(-1))
    nnz += fs.n_trajectory_comparisons * min(2 * H * per_entry, k)
    B = fs.batch_shape[0] if fs.batch_shape else 1
    if fs.n_policy_comparisons:
        nnz += theta_row((fs.pc_coef != 0).reshape(B, fs.n_policy_comparisons, -1).sum(-1)) // B
    if fs.n_linear_feedback:
        nnz += int((fs.lf_coef != 0).sum()) // B
    return nnz


def minimum_total_violation(fs: FeasibleSet) -> tuple[float, Tensor]:
    """Per-constraint relaxation ``s (n,) >= 0`` of least total ``sum_i s_i`` making the set non-empty.

    Solves ``min sum_i s_i`` s.t. ``g_i(theta) <= s_i``, ``s >= 0``, theta in the box (an LP).
    Returns ``(sum_i s_i, s)``; ``t_i + s_i`` is then the smallest relaxation in total.
    """
    import scipy.sparse as sp

    data = _build(fs)
    n = data.A.shape[0] - data.n_bellman
    col = sp.vstack([sp.csr_matrix((data.n_bellman, n)), -sp.identity(n, format="csr")])
    A = sp.hstack([data.A, col]).tocsr()
    obj = np.concatenate([np.zeros(data.n_vars), np.ones(n)])
    bounds = _bounds(fs, data.n_vars) + [(0.0, None)] * n
    base, b = _forced_relaxation(fs, data)
    res = _highs(obj, A, b, bounds, "highs", _tolerances())
    if res.status != 0:
        raise RobrelError(f"relaxation LP failed (HiGHS status {res.status}: {res.message})")
    s = torch.as_tensor(base + res.x[data.n_vars:], dtype=fs.space.dtype, device=fs.space.device).clamp_min(0)
    return float(res.fun + base.sum()), s


def _forced_relaxation(fs: FeasibleSet, data: _LPData) -> tuple[np.ndarray, np.ndarray]:
    """``(base (n,), rhs)``: the relaxation every reward needs, ``least_i - t_i`` for a constraint whose threshold
    lies below its least value (:func:`~robrel_torch.model.unsatisfiable.unsatisfiable_rows`, else 0), and the
    relaxation LP's right-hand side with those thresholds raised to ``least_i``.  The LP then solves for
    ``s_i - base_i >= 0``: exact, since ``s_i >= g_i(theta) - t_i >= base_i`` anyway, and a threshold beyond
    HiGHS' range (``t <= -1e20``) stays out of the LP."""
    least = fs.least_values()
    unsatisfiable = unsatisfiable_rows(fs, least=least)
    base = torch.where(unsatisfiable, least - fs.tensors.thresholds(), 0.0).cpu().numpy()
    b = data.b.copy()
    b[data.n_bellman:] += base
    return base, b
