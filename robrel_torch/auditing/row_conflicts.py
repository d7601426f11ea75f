"""Conflicting rows of a feasible set of linear rows (a preference log): name them, or drop a minimal set of them.

A preference log's rows are comparisons of responses: row ``i`` says response ``v[i]`` beats ``u[i]`` by
its margin (threshold ``t_i = -margin``).  Two kinds of contradiction make the feasible set empty:

- *cycles* (a duplicate pair with its label flipped, ``A > B > C > A``): the values telescope to 0 along
  a cycle whatever the reward, so a cycle whose thresholds add to less than 0 is infeasible; found
  exactly, without an LP, by :func:`~robrel_torch.auditing.diagnosis.contradictory_cycles` on the graph
  of responses;
- *linear* contradictions of the features (and the reward set): the rows tight at the most strictly
  feasible reward (the Slater point, slack ``xi < 0``) are infeasible together (they carry the
  optimal multipliers); the deletion filter shrinks them to an irreducible subset when small.

:func:`row_conflict` names one conflicting subset; :func:`drop_conflicts` removes rows until the set is
non-empty (one per cycle, then one per linear conflict: the largest margin, the later row on a tie),
then puts back every removed row that is not needed, so the dropped set is minimal: adding any one
of them back empties the set again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..errors import InputDataError, RobrelError
from ..model.feasible_set import FeasibleSet
from ..solvers.table import slack_of
from .diagnosis import CONFLICT_LIMIT, contradictory_cycles, deletion_filter, subset
from .feasibility import EMPTY_SLACK

__all__ = ["RowDrop", "row_conflict", "drop_conflicts", "tight_rows", "MAX_DROPS"]

#: :func:`drop_conflicts` gives up after removing this many rows.
MAX_DROPS = 1000


def _rows_only(fs: FeasibleSet) -> None:
    if fs.batch_shape != () or fs.n_demonstrations:
        raise InputDataError("row conflicts: take a single feasible set of linear rows (no demonstrations)")


def _thresholds(fs: FeasibleSet) -> np.ndarray:
    return fs.tensors.thresholds().detach().cpu().to(torch.float64).numpy()


def tight_rows(fs: FeasibleSet) -> tuple[float, list[int]]:
    """The Slater slack ``xi`` and the rows tight at the Slater point (``t_i - g_i(theta) <= xi``, to 1e-7)."""
    s = slack_of(fs)
    gap = -fs.values(s.theta).detach().cpu().to(torch.float64).numpy()  # t_i - <g_i, theta>
    return s.xi, [int(i) for i in np.nonzero(gap <= s.xi + 1e-7 * (1 + abs(s.xi)))[0]]


def row_conflict(fs: FeasibleSet, u: np.ndarray, v: np.ndarray, n_nodes: int) -> tuple[int, ...]:
    """Indices of a conflicting subset of an empty set's rows: a contradictory cycle, else an irreducible
    subset of the tight rows (the tight rows themselves when more than
    :data:`~robrel_torch.auditing.diagnosis.CONFLICT_LIMIT`); ``()`` when the set is not empty."""
    _rows_only(fs)
    cycles = contradictory_cycles(u, v, _thresholds(fs), n_nodes, fs.labels, max_cycles=1)
    if cycles:
        return cycles[0].constraints
    xi, tight = tight_rows(fs)
    if xi >= EMPTY_SLACK:
        return ()
    if len(tight) <= CONFLICT_LIMIT:
        return deletion_filter(fs, tight) or tuple(tight)
    return tuple(tight)


@dataclass(frozen=True, eq=False)
class RowDrop:
    """What :func:`drop_conflicts` did: ``feasible_set`` (the rows kept), ``dropped`` (row indices, file order),
    ``cycles`` (contradictory cycles found) and ``slack`` (the kept set's Slater slack)."""

    feasible_set: FeasibleSet
    dropped: tuple[int, ...]
    cycles: int
    slack: float


def _pick(rows: list[int], t: np.ndarray) -> int:
    """The row to drop from a conflict: the most negative threshold (largest margin), the later row on a tie."""
    return max(rows, key=lambda i: (-t[i], i))


def drop_conflicts(fs: FeasibleSet, u: np.ndarray, v: np.ndarray, n_nodes: int) -> RowDrop:
    """Drop a minimal set of rows so that the set is non-empty (see the module docstring)."""
    _rows_only(fs)
    n, t = fs.n_constraints, _thresholds(fs)
    keep = np.ones(n, dtype=bool)
    cycles = contradictory_cycles(u, v, t, n_nodes, fs.labels)
    for cyc in cycles:
        keep[_pick(list(cyc.constraints), t)] = False
    xi, dropped = None, 0
    while True:
        kept = np.nonzero(keep)[0]
        sub = subset(fs, keep.tolist())
        xi, tight = tight_rows(sub)
        if xi >= EMPTY_SLACK:
            break
        if not tight or dropped >= MAX_DROPS:
            raise RobrelError(f"--relax drop: gave up after dropping {int((~keep).sum())} rows (Slater slack {xi:.3g})")
        cand = [int(kept[i]) for i in tight]
        if len(cand) <= CONFLICT_LIMIT:
            cand = [int(kept[i]) for i in (deletion_filter(sub, tight) or tight)]
        keep[_pick(cand, t)] = False
        dropped += 1
    for i in sorted(np.nonzero(~keep)[0].tolist(), reverse=True):  # put back what is not needed
        trial = keep.copy()
        trial[i] = True
        if slack_of(subset(fs, trial.tolist())).xi >= EMPTY_SLACK:
            keep = trial
    final = subset(fs, keep.tolist())
    return RowDrop(final, tuple(int(i) for i in np.nonzero(~keep)[0]), len(cycles), float(slack_of(final).xi))
