"""Active query selection (the paper's appendix E.2): which comparison to ask next.

Given the current feedback ``F`` and an application ``c``, a candidate query ``(w1, w2)`` (two
trajectories, or two policies) will be answered ``w1 > w2`` or ``w2 > w1``, and we do not know
which.  Its worst-case information gain is

    IG(w1, w2) = I_F - max(I_{F + {w1 > w2}}, I_{F + {w2 > w1}}),

``I = (M - m) / 2`` the uninformativeness; the query to ask maximises it (:func:`rank_queries`).
An answer the current feedback rules out is not a possible answer and is left out of the max; an
answer ``F`` already implies leaves ``I_F`` unchanged (gain 0).  Both are read from the range of
the compared difference ``q = d^w1 - d^w2`` over ``F`` (answer ``w1 > w2`` with threshold ``t`` is
``<q, r> >= -t``, answer ``w2 > w1`` is ``<q, r> <= t``), so the steps are:

1. the current bounds ``m_F``, ``M_F`` (2 problems; or given);
2. the range of every candidate's ``<q_j, r>`` over ``F``: ``n`` copies of ``F`` stacked, 2 problems each;
3. the four bounds ``m``, ``M`` of ``F`` plus each answer that is possible and not implied: one
   stacked batch (``F`` with the one comparison appended, per answer);
4. the gains and the ranking.

Steps 2 and 3 are each one batched solve.  With the adaptive PDSM and ``warm_start=True``, step 3
starts from the current solve's state (its iterate, multipliers, subgradient cuts and dual bounds,
the latter still valid for the smaller sets since the objective is the same); step 2, whose
objectives differ, always starts cold (a warm start there costs iterations); the LP and PDHG start
cold.  The default is cold: measured in ``benchmarks/bench_applications.py``, the warm start saves
iterations but carries every cut of the current solve into each of the ``4 n`` problems, so each
iteration costs more, and the batch took longer (x0.9 on 8 features, x0.4 on 180 tabular parameters).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields, replace
from typing import Sequence

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.constraint_tensors import BLOCKS, ConstraintTensors
from ..model.feasible_set import FeasibleSet, require_feasible_set
from ..model.feedback import PolicyComparison, TrajectoryComparisons, check_occupancy
from ..model.rewards import RewardSpace
from ..model.tensor_input import is_integer
from ..model.trajectory_occupancy import trajectory_occupancy
from ..model.scalar_input import check_choice, check_flag, check_int, check_real
from ..solvers.pdsm import PDSMConfig, PDSMState, pdsm_solve
from ..solvers.result import BoundResult
from ..solvers.shared import check_objective
from ..solvers.table import METHODS, SolverConfig, check_config, choose_method, solve_bounds
from .feasibility import check_feasibility

__all__ = ["QueryPool", "QueryRanking", "rank_queries", "suggest_queries", "true_answers", "with_answer",
           "ANSWER_TOLERANCE"]

#: A pool of candidate queries: ``m`` trajectory pairs (``preferred_*`` is the first trajectory of each
#: pair, ``rejected_*`` the second, ``t`` the threshold of either answer), or a sequence of
#: :class:`~robrel_torch.model.feedback.PolicyComparison` (first policy ``preferred_occupancy``, second
#: ``rejected_occupancy``, threshold ``t``).
QueryPool = TrajectoryComparisons | Sequence[PolicyComparison]
#: An answer counts as possible when the range of ``<q, r>`` over ``F`` reaches its half-space to this
#: tolerance, and as implied when the whole range lies in it to this tolerance.
ANSWER_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class QueryRanking:
    """Result of :func:`rank_queries` for ``n`` candidates (float64 tensors).

    Attributes:
        gains: ``(n,)`` worst-case information gains (NaN when no answer is possible).
        best_gains: ``(n,)`` best-case gains ``I_F - min(...)`` over the possible answers (the tie-break).
        order: ``(n,)`` int64 candidate indices by decreasing worst-case gain; gains equal within the tolerance
            by decreasing best-case gain, then by index; NaN last.
        uninformativeness: ``()`` ``I_F`` of the current feedback.
        m, M: ``()`` the current bounds.
        answer_uninformativeness: ``(n, 2)`` ``I`` after answer ``first > second`` (column 0) and
            ``second > first`` (column 1); NaN for an impossible answer, ``I_F`` for an implied one.
        answer_possible: ``(n, 2)`` bool; answer_implied: ``(n, 2)`` bool (``F`` already implies it).
        query_range: ``(n, 2)`` min and max of ``<q_j, r>`` (``G(w1) - G(w2)`` or ``J^pi1 - J^pi2``) over ``F``.
        method: the solver that ran; seconds: wall-clock time of the whole ranking.
        solved: answers solved in step 3 (the others were decided from the ranges).
    """

    gains: Tensor
    best_gains: Tensor
    order: Tensor
    uninformativeness: Tensor
    m: Tensor
    M: Tensor
    answer_uninformativeness: Tensor
    answer_possible: Tensor
    answer_implied: Tensor
    query_range: Tensor
    method: str
    seconds: float
    solved: int

    def top(self, k: int) -> Tensor:
        """``(min(k, n),)`` the indices of the ``k`` best candidates."""
        return self.order[: check_int(k, "k")]


# ---------------------------------------------------------------------------------------- the pool
@dataclass(frozen=True, eq=False)
class _Pool:
    """The candidates in tensors: objectives ``q (n, H, S, A)``, thresholds ``t (n,)`` and what an answer appends
    (trajectories: flat reward indices ``first``, ``second`` ``(n, H)``; policies: occupancies ``(n, H, S, A)``)."""

    kind: str
    q: Tensor
    t: Tensor
    first: Tensor
    second: Tensor

    @property
    def n(self) -> int:
        return int(self.t.shape[0])


def _pool(space: RewardSpace, pool: QueryPool) -> _Pool:
    dt, dev = space.dtype, space.device
    if isinstance(pool, TrajectoryComparisons):
        if len(pool) == 0:
            raise InputDataError("pool: no candidate query")
        pool.check_indices(space.shape, [f"candidate {i}" for i in range(len(pool))])
        d1 = trajectory_occupancy(pool.preferred_states, pool.preferred_actions, space.shape, dtype=dt, device=dev)
        d2 = trajectory_occupancy(pool.rejected_states, pool.rejected_actions, space.shape, dtype=dt, device=dev)
        first, second = pool.flat_indices(space.shape)
        return _Pool("trajectory", d1 - d2, pool.t.to(dev, dt), first.to(dev), second.to(dev))
    if not isinstance(pool, (list, tuple)):
        raise InputDataError(f"pool: expected TrajectoryComparisons or a list of PolicyComparison, got "
                             f"{type(pool).__name__}")
    pool = list(pool)
    if not pool:
        raise InputDataError("pool: no candidate query")
    for i, p in enumerate(pool):
        if not isinstance(p, PolicyComparison):
            raise InputDataError(f"pool: candidate {i} is a {type(p).__name__}; expected TrajectoryComparisons or "
                                 "a sequence of PolicyComparison")
        check_occupancy(p.preferred_occupancy, f"pool: candidate {i}", space.shape)
    d1 = torch.stack([p.preferred_occupancy for p in pool]).to(dev, dt)
    d2 = torch.stack([p.rejected_occupancy for p in pool]).to(dev, dt)
    t = torch.tensor([p.t for p in pool], dtype=dt, device=dev)
    return _Pool("policy", d1 - d2, t, d1, d2)


# ---------------------------------------------------------------------------------------- stacked sets
def _stacked(fs: FeasibleSet, B: int, pool: _Pool | None = None, rows: Tensor | None = None,
             swap: Tensor | None = None) -> FeasibleSet:
    """A batch ``(B,)`` of copies of the single set ``fs``; with ``pool``, copy ``b`` gets one comparison
    appended: candidate ``rows[b]``, answered ``first > second`` unless ``swap[b]`` (then ``second > first``).

    Built from expanded views of ``fs``'s tensors (no per-element loop, no copy of the shared data)."""
    H, S, A = fs.space.shape
    idx_dtype = torch.int32 if B * H * S * A < 2 ** 31 else torch.int64
    shared = {b.name for b in BLOCKS if b.shared}
    new = {}
    for f in fields(ConstraintTensors):
        x = getattr(fs.tensors, f.name)
        if f.metadata["block"] not in shared:
            x = x.unsqueeze(0).expand(B, *x.shape)
            if f.metadata["role"] == "index":
                x = x.to(idx_dtype)
        new[f.name] = x
    labels = [tuple(fs.labels)] * B
    if pool is not None:
        new, labels = _append_answers(fs, new, pool, rows, swap, idx_dtype)
    return FeasibleSet.from_tensors(fs.space, ConstraintTensors(**new), labels)


def _append_answers(fs: FeasibleSet, new: dict, pool: _Pool, rows: Tensor, swap: Tensor, idx_dtype):
    """The tensors and labels with each element's answer appended to its comparison block."""
    mD, mT, mP, _ = fs.counts
    s = swap.view(-1, *([1] * (pool.first.dim() - 1)))
    pref = torch.where(s, pool.second[rows], pool.first[rows])  # (B, H) indices or (B, H, S, A) occupancies
    rej = torch.where(s, pool.first[rows], pool.second[rows])
    t = pool.t[rows]
    names = [f"candidate {int(j)}: {'second > first' if bool(w) else 'first > second'}"
             for j, w in zip(rows.tolist(), swap.tolist())]
    out = dict(new)
    if pool.kind == "trajectory":
        out["tc_preferred"] = torch.cat([new["tc_preferred"], pref.unsqueeze(1).to(idx_dtype)], 1)
        out["tc_rejected"] = torch.cat([new["tc_rejected"], rej.unsqueeze(1).to(idx_dtype)], 1)
        out["tc_t"] = torch.cat([new["tc_t"], t.unsqueeze(1)], 1)
        at = mD + mT
    else:
        out["pc_coef"] = torch.cat([new["pc_coef"], (rej - pref).unsqueeze(1)], 1)
        out["pc_t"] = torch.cat([new["pc_t"], t.unsqueeze(1)], 1)
        at = mD + mT + mP
    base = tuple(fs.labels)
    labels = [base[:at] + (name,) + base[at:] for name in names]
    return out, labels


# ---------------------------------------------------------------------------------------- solving
def _tiled_state(state: PDSMState | None, B: int) -> PDSMState | None:
    """A PDSM state of one problem per sense (``N = P``) tiled for ``B`` copies (``N = P * B``, index ``p * B + b``)."""
    if state is None:
        return None
    P = state.theta.shape[0]

    def tile(x: Tensor) -> Tensor:
        return x.unsqueeze(1).expand(P, B, *x.shape[1:]).reshape(P * B, *x.shape[1:]).clone()

    return replace(state, **{f.name: tile(getattr(state, f.name)) for f in fields(state)
                             if torch.is_tensor(getattr(state, f.name))})


def _warm(method: str, config: SolverConfig | None) -> bool:
    return method == "pdsm" and (config is None or (isinstance(config, PDSMConfig) and config.schedule == "adaptive"))


def _solve(fs: FeasibleSet, c: Tensor, method: str, config: SolverConfig | None,
           state: PDSMState | None) -> tuple[tuple[BoundResult, BoundResult], PDSMState | None]:
    """Both bounds; the adaptive PDSM from ``state`` (returns its new state), the other solvers cold."""
    if _warm(method, config):
        (lo, hi), new = pdsm_solve(fs, c, config, state=state)
        return (lo, hi), new
    lo, hi = solve_bounds(fs, c, method=method, config=config)
    return (lo, hi), None


def _answer_status(low: Tensor, high: Tensor, t: Tensor, tol: float) -> tuple[Tensor, Tensor]:
    """``(possible, implied)`` ``(n, 2)`` from the range ``[low, high]`` of ``<q, r>`` over ``F``.

    Column 0 (``first > second``: ``<q, r> >= -t``), column 1 (``second > first``: ``<q, r> <= t``)."""
    possible = torch.stack([high >= -t - tol, low <= t + tol], -1)
    implied = torch.stack([low >= -t - tol, high <= t + tol], -1)
    return possible, implied


def rank_queries(
    feasible_set: FeasibleSet,
    c: Tensor,
    pool: QueryPool,
    *,
    method: str = "auto",
    config: SolverConfig | None = None,
    device: torch.device | str | None = None,
    current: tuple[BoundResult, BoundResult] | None = None,
    state: PDSMState | None = None,
    tolerance: float = ANSWER_TOLERANCE,
    warm_start: bool = False,
) -> QueryRanking:
    """Rank the candidate queries of ``pool`` by their worst-case information gain for ``<c, r>`` over ``F``.

    Args:
        feasible_set: the current feedback ``F`` (a single set).
        c: ``(H, S, A)`` the application (``d^pi1 - d^pi2``, or ``d^w1 - d^w2``).
        pool: ``n`` candidates (:data:`QueryPool`); either answer gets the candidate's threshold ``t``
            (``0``: a hard preference).
        method, config: the solver (``"auto"``: chosen for ``F``).
        current: the solved bounds ``(lo, hi)`` of ``F`` if already known (with ``state``, PDSM's warm state).
        tolerance: of the decisions "answer possible" and "answer implied" (:data:`ANSWER_TOLERANCE`).
        warm_start: the adaptive PDSM: start the answers' batch from the current solve's ``state`` (default
            cold: measured faster, see the module docstring).

    Raises:
        InfeasibleFeedbackError: ``F`` is empty.
        InputDataError: malformed inputs, a batch of feasible sets.
    """
    t0 = time.perf_counter()
    require_feasible_set(feasible_set, "rank_queries")
    fs = feasible_set if device is None else feasible_set.to(device)
    if fs.batch_shape != ():
        raise InputDataError("rank_queries: takes a single feasible set (the current feedback)")
    check_choice(method, "method", METHODS)
    check_real(tolerance, "tolerance", low_open=False)
    check_flag(warm_start, "warm_start")
    check_config(config)
    c = check_objective(fs, c)
    cand = _pool(fs.space, pool)
    run = choose_method(fs, config) if method == "auto" else method
    if current is None:
        fs = check_feasibility(fs, "auto").feasible_set
        current, state = _solve(fs, c, run, config, state)
    lo, hi = current
    m, M = lo.value.to(torch.float64), hi.value.to(torch.float64)
    I_F = (M - m) / 2
    n = cand.n
    (q_lo, q_hi), _ = _solve(_stacked(fs, n), cand.q, run, config, None)  # other objectives: cold
    low, high = q_lo.value.to(torch.float64), q_hi.value.to(torch.float64)
    possible, implied = _answer_status(low, high, cand.t.to(torch.float64), tolerance)
    I_ans = torch.where(possible, I_F.expand(n, 2), torch.full((n, 2), math.nan, dtype=torch.float64,
                                                                device=I_F.device))
    todo = (possible & ~implied).nonzero()  # (B, 2): candidate, answer column
    if todo.shape[0]:
        rows, swap = todo[:, 0], todo[:, 1].bool()
        batch = _stacked(fs, int(todo.shape[0]), cand, rows.to(cand.t.device), swap.to(cand.t.device))
        warm = _tiled_state(state, int(todo.shape[0])) if warm_start else None
        (a_lo, a_hi), _ = _solve(batch, c, run, config, warm)
        solved = ((a_hi.value - a_lo.value) / 2).to(torch.float64).to(I_ans.device)
        I_ans = I_ans.index_put((todo[:, 0].to(I_ans.device), todo[:, 1].to(I_ans.device)), solved)
    worst = torch.where(possible, I_ans, torch.full_like(I_ans, -math.inf)).amax(-1)
    best = torch.where(possible, I_ans, torch.full_like(I_ans, math.inf)).amin(-1)
    some = possible.any(-1)
    gains = torch.where(some, I_F - worst, torch.full_like(worst, math.nan))
    best_gains = torch.where(some, I_F - best, torch.full_like(best, math.nan))
    order = _order(gains, best_gains, tolerance * max(1.0, float(I_F)))
    return QueryRanking(gains=gains, best_gains=best_gains, order=order, uninformativeness=I_F, m=m, M=M,
                        answer_uninformativeness=I_ans,
                        answer_possible=possible, answer_implied=implied, query_range=torch.stack([low, high], -1),
                        method=run, seconds=time.perf_counter() - t0, solved=int(todo.shape[0]))


def _order(gains: Tensor, best_gains: Tensor, tie: float) -> Tensor:
    """Indices by decreasing worst-case gain (equal within ``tie``: by decreasing best-case gain, then index), NaN last.

    When every worst-case gain is 0 (each query has an answer that teaches nothing), the best case still tells the
    queries that can teach something from those that cannot."""
    def key(x: Tensor) -> Tensor:
        return torch.where(torch.isnan(x), torch.full_like(x, -math.inf), x)

    order = torch.sort(key(best_gains), descending=True, stable=True).indices
    primary = torch.round(key(gains) / tie)  # gains within about one tolerance step tie
    return order[torch.sort(primary[order], descending=True, stable=True).indices]


def suggest_queries(feasible_set: FeasibleSet, c: Tensor, pool: QueryPool, k: int = 1, **options) -> Tensor:
    """The indices ``(min(k, n),)`` of the ``k`` candidates with the largest worst-case information gain
    (:func:`rank_queries` with ``options``)."""
    return rank_queries(feasible_set, c, pool, **options).top(k)


# ---------------------------------------------------------------------------------------- answering
def true_answers(space: RewardSpace, pool: QueryPool, theta: Tensor) -> Tensor:
    """``(n,)`` bool: candidate ``j``'s first element is preferred under the reward ``theta (k,)``
    (``G(w1) >= G(w2)``, or ``J^pi1 >= J^pi2``): the answers of an oracle knowing the target reward."""
    if not isinstance(space, RewardSpace):
        raise InputDataError(f"true_answers: space must be a RewardSpace, got {type(space).__name__}")
    cand = _pool(space, pool)
    r = space.reward(space.read_theta(theta))
    return (cand.q * r).sum((-3, -2, -1)) >= 0


def with_answer(feasible_set: FeasibleSet, pool: QueryPool, j: int, first_preferred: bool) -> FeasibleSet:
    """``F`` with candidate ``j``'s answer appended (``first_preferred``: ``w1 > w2``), labelled
    ``candidate j: ...``."""
    require_feasible_set(feasible_set, "with_answer")
    check_flag(first_preferred, "first_preferred")
    cand = _pool(feasible_set.space, pool)
    if not is_integer(j) or not 0 <= j < cand.n:
        raise InputDataError(f"with_answer: candidate {j!r} out of range 0..{cand.n - 1}")
    dev = cand.t.device
    return _stacked(feasible_set, 1, cand, torch.tensor([int(j)], device=dev),
                    torch.tensor([not first_preferred], device=dev))[0]
