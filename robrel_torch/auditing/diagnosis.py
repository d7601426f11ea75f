"""Diagnosis of infeasible feedback: which constraints contradict each other.

Two tools, cheapest first:

- :func:`preference_cycles` (exact, no LP): trajectory comparisons ``G(rej) - G(pref) <= t``
  form a directed graph on trajectories (edge ``rej -> pref`` with weight ``t``).  Along a
  cycle the returns telescope to 0, so a cycle whose thresholds add to less than 0 is
  infeasible *whatever the reward and the box*.  Identical trajectories (same states and
  actions, different ids) are one node, so ``A ≻ A'`` with ``t < 0`` and ``A == A'`` is a
  cycle of length one.  Negative cycles are found by a vectorised Bellman-Ford.
- :func:`deletion_filter` (one Slater-slack LP per constraint): an irreducible infeasible
  subset (IIS) of any single feasible set: removing any one of its constraints makes it
  feasible.

:func:`find_conflict` combines them (cycles first, then the deletion filter restricted to the
first cycle, else to the whole set) and :func:`infeasible_error` builds the error that names
the conflicting constraints by their labels (``preferences.csv row 7``, ``demonstration 1``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from ..errors import InfeasibleFeedbackError, InputDataError
from ..model.feasible_set import FeasibleSet
from .feasibility import EMPTY_SLACK

__all__ = ["EMPTY_SLACK", "CONFLICT_LIMIT", "CYCLE_TOLERANCE", "PreferenceCycle", "subset", "is_empty",
           "trajectory_nodes", "preference_cycles", "contradictory_cycles", "deletion_filter", "find_conflict",
           "infeasible_error"]

#: Deletion filter (one LP per constraint) only for sets with at most this many constraints.
CONFLICT_LIMIT = 60
#: A cycle is contradictory when its thresholds add to less than ``-CYCLE_TOLERANCE``.
CYCLE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class PreferenceCycle:
    """A contradictory cycle of trajectory comparisons.

    Attributes:
        constraints: indices of the constraints (in the feasible set's stacking order), in
            cycle order: the preferred trajectory of each is the rejected one of the next.
        labels: their labels.
        total: the sum of their thresholds (``< 0``).
    """

    constraints: tuple[int, ...]
    labels: tuple[str, ...]
    total: float

    def __str__(self) -> str:
        return f"cycle [{' -> '.join(self.labels)}] (thresholds sum to {self.total:.6g} < 0)"


def _single(fs: FeasibleSet, what: str) -> None:
    if fs.batch_shape != ():
        raise InputDataError(f"{what}: takes a single feasible set (index a batch first: fs[b])")


def subset(fs: FeasibleSet, indices: Sequence[int] | Sequence[bool]) -> FeasibleSet:
    """The single feasible set made of some constraints of ``fs``.

    ``indices``: constraint indices in stacking order (demonstrations, trajectory comparisons,
    policy comparisons, linear feedback), or a boolean mask of length ``fs.n_constraints``.
    The kept constraints stay in stacking order; labels follow them
    (:meth:`~robrel_torch.model.feasible_set.FeasibleSet.select`).
    """
    _single(fs, "subset")
    n = fs.n_constraints
    items = list(indices.tolist() if torch.is_tensor(indices) else indices)
    if items and all(isinstance(x, (bool, np.bool_)) for x in items):
        if len(items) != n:
            raise InputDataError(f"subset: mask of length {len(items)}, expected {n}")
        keep = torch.as_tensor([bool(x) for x in items], dtype=torch.bool)
    else:
        keep = torch.zeros(n, dtype=torch.bool)
        for i in items:
            i = int(i)
            if not 0 <= i < n:
                raise InputDataError(f"subset: constraint index {i} out of range 0..{n - 1}")
            keep[i] = True
    return fs.select(keep)


def is_empty(fs: FeasibleSet) -> bool:
    """Whether the feasible set is empty (exact: the Slater-slack LP is below ``EMPTY_SLACK``)."""
    from ..solvers.table import slack_of

    return slack_of(fs).xi < EMPTY_SLACK


# ---------------------------------------------------------------------------------------- cycles
def trajectory_nodes(fs: FeasibleSet) -> tuple[np.ndarray, np.ndarray, int]:
    """Node ids ``(mT,)`` of the rejected and the preferred trajectory of every trajectory comparison, and the
    number of nodes; trajectories (segments) with the same ``(h, s, a)`` set share a node."""
    mT = fs.n_trajectory_comparisons
    pref = fs.tc_preferred.reshape(mT, -1).cpu().numpy()
    rej = fs.tc_rejected.reshape(mT, -1).cpu().numpy()
    both = np.sort(np.concatenate([rej, pref]), axis=1)  # G depends on the set of (h, s, a) only
    _, inv = np.unique(both, axis=0, return_inverse=True)
    inv = np.asarray(inv).reshape(-1)
    return inv[:mT], inv[mT:], int(inv.max()) + 1 if inv.size else 0


def _pred_cycles(u: np.ndarray, pred: np.ndarray) -> list[list[int]]:
    """Cycles (edge lists, backwards) of the predecessor graph ``x -> u[pred[x]]``."""
    n = pred.shape[0]
    state = np.zeros(n, dtype=np.int8)  # 0 new, 1 on the current walk, 2 done
    cycles = []
    for start in range(n):
        if state[start] or pred[start] < 0:
            continue
        walk, x = [], start
        while x >= 0 and state[x] == 0:
            state[x] = 1
            walk.append(x)
            x = int(u[pred[x]]) if pred[x] >= 0 else -1
        if x >= 0 and state[x] == 1:
            k = walk.index(x)
            cycles.append([int(pred[y]) for y in walk[k:]])
        for y in walk:
            state[y] = 2
    return cycles


def _negative_cycle(u: np.ndarray, v: np.ndarray, w: np.ndarray, n: int, tol: float) -> list[int] | None:
    """Edge indices (in cycle order) of one cycle of weight < -tol, or ``None`` (vectorised Bellman-Ford)."""
    if u.shape[0] == 0:
        return None
    dist = np.zeros(n)  # a virtual source joined to every node with weight 0
    pred = np.full(n, -1, dtype=np.int64)
    eps = tol / max(n, 1)
    for rnd in range(3 * n + 3):
        cand = dist[u] + w
        better = cand < dist[v] - eps
        if not better.any():
            return None  # converged: no cycle of weight below -tol
        e = np.nonzero(better)[0]
        e = e[np.lexsort((cand[e], v[e]))]  # by target, then by candidate distance
        first = np.ones(e.shape[0], dtype=bool)
        first[1:] = v[e][1:] != v[e][:-1]
        e = e[first]
        dist[v[e]] = cand[e]
        pred[v[e]] = e
        if rnd >= n:  # still relaxing: the predecessor graph holds a negative cycle
            best = min(_pred_cycles(u, pred), key=lambda c: float(w[c].sum()), default=None)
            if best is not None and float(w[best].sum()) < -tol:
                return best[::-1]  # rej -> pref order along the cycle
    return None  # pragma: no cover - numerical corner


def preference_cycles(fs: FeasibleSet, *, tol: float = CYCLE_TOLERANCE,
                      max_cycles: int | None = None) -> list[PreferenceCycle]:
    """Contradictory cycles of trajectory comparisons (exact; no LP).

    Repeatedly finds a cycle whose thresholds sum to less than ``-tol`` and takes its
    most negative edge out of the graph, until none is left (or ``max_cycles`` are found).
    The cycles returned are distinct, and removing one constraint of each (the one taken out)
    removes every contradictory cycle: every such cycle of the feedback contains a constraint
    of some returned cycle.  (Listing *all* elementary cycles can take exponential time.)
    Self-comparisons of identical trajectories with ``t < 0`` are cycles of length one.
    """
    _single(fs, "preference_cycles")
    mT = fs.n_trajectory_comparisons
    if mT == 0:
        return []
    u, v, n = trajectory_nodes(fs)
    w = fs.tc_t.detach().cpu().to(torch.float64).numpy().copy()
    return contradictory_cycles(u, v, w, n, fs.labels, offset=fs.n_demonstrations, tol=tol, max_cycles=max_cycles)


def contradictory_cycles(u: np.ndarray, v: np.ndarray, w: np.ndarray, n_nodes: int, labels: Sequence[str], *,
                         offset: int = 0, tol: float = CYCLE_TOLERANCE,
                         max_cycles: int | None = None) -> list[PreferenceCycle]:
    """Contradictory cycles of a preference graph: comparison ``e`` is the edge ``u[e] -> v[e]`` (rejected to
    preferred node, ``(m,)`` ints below ``n_nodes``) with threshold ``w[e]``; constraint ``offset + e`` is labelled
    ``labels[offset + e]``.  The rule of :func:`preference_cycles` (whose nodes are trajectories); any feedback
    whose values telescope along a cycle (responses to one prompt, keyed by their text) has the same graph."""
    m = u.shape[0]
    alive = np.ones(m, dtype=bool)
    out: list[PreferenceCycle] = []
    while max_cycles is None or len(out) < max_cycles:
        idx = np.nonzero(alive)[0]
        cyc = _negative_cycle(u[idx], v[idx], w[idx], n_nodes, tol)
        if cyc is None:
            break
        edges = [int(idx[e]) for e in cyc]
        # rotate so that the cycle starts at its first constraint in file order
        r = edges.index(min(edges))
        edges = edges[r:] + edges[:r]
        cons = tuple(offset + e for e in edges)
        out.append(PreferenceCycle(cons, tuple(labels[i] for i in cons), float(w[edges].sum())))
        alive[min(edges, key=lambda e: w[e])] = False
    return out


# ---------------------------------------------------------------------------------------- deletion filter
def deletion_filter(fs: FeasibleSet, candidates: Sequence[int] | None = None) -> tuple[int, ...]:
    """Indices of an irreducible infeasible subset of the constraints ``candidates`` (default all).

    ``subset(fs, candidates)`` must be empty.  One Slater-slack LP per candidate: a constraint
    is dropped when the rest stays empty.  Returns ``()`` when the candidates are feasible.
    """
    _single(fs, "deletion_filter")
    keep = list(range(fs.n_constraints)) if candidates is None else sorted(set(int(i) for i in candidates))
    if not is_empty(subset(fs, keep)):
        return ()
    for i in list(keep):
        trial = [j for j in keep if j != i]
        if is_empty(subset(fs, trial)):
            keep = trial
    return tuple(keep)


def find_conflict(fs: FeasibleSet, limit: int = CONFLICT_LIMIT) -> tuple[str, ...]:
    """Labels of a small conflicting subset of an empty feasible set, or ``()`` when none was found.

    A contradictory preference cycle first (exact and cheap), shrunk to an irreducible subset
    by the deletion filter; otherwise the deletion filter over every constraint when there
    are at most ``limit`` of them.
    """
    _single(fs, "find_conflict")
    cycles = preference_cycles(fs, max_cycles=1)
    if cycles:
        idx = deletion_filter(fs, cycles[0].constraints) or cycles[0].constraints
        return tuple(fs.labels[i] for i in idx)
    if fs.n_constraints > limit:
        return ()
    return tuple(fs.labels[i] for i in deletion_filter(fs))


def infeasible_error(fs: FeasibleSet, limit: int = CONFLICT_LIMIT) -> InfeasibleFeedbackError:
    """The :class:`InfeasibleFeedbackError` of an empty feasible set, naming its conflicting constraints."""
    from ..solvers.lp import _infeasible_message

    msg = _infeasible_message(fs)
    cycles = preference_cycles(fs)
    names: tuple[str, ...] = ()
    if cycles:
        idx = deletion_filter(fs, cycles[0].constraints) or cycles[0].constraints
        names = tuple(fs.labels[i] for i in idx)
        shown = "; ".join(str(c) for c in cycles[:10])
        more = f" and {len(cycles) - 10} more" if len(cycles) > 10 else ""
        msg += f"; contradictory preference {'cycles' if len(cycles) > 1 else 'cycle'}: {shown}{more}"
    elif fs.n_constraints <= limit:
        names = tuple(fs.labels[i] for i in deletion_filter(fs))
    if names:
        msg += "; conflicting constraints: " + ", ".join(names)
    elif fs.n_constraints > limit:
        msg += f"; too many constraints ({fs.n_constraints} > {limit}) to name a conflicting subset"
    return InfeasibleFeedbackError(msg, names)
