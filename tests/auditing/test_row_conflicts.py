"""auditing/row_conflicts.py: conflicts of a preference log's linear rows against brute force with scipy HiGHS
(feasibility LPs of every subset of a few rows): row_conflict names an irreducible infeasible subset (a cycle, or a
linear conflict of the features), drop_conflicts drops a set whose removal makes the rows feasible and that is
minimal (putting any one back empties them), tight_rows against the LP's own Slater slack; the input checks."""

import itertools

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from robrel_torch import FeasibleSet
from robrel_torch.auditing.row_conflicts import drop_conflicts, row_conflict, tight_rows
from robrel_torch.errors import InputDataError
from robrel_torch.model.feedback import LinearFeedback
from robrel_torch.model.rewards import RewardSpace
from robrel_torch.solvers.lp import slater_slack
from robrel_torch.testing import random_problem


def _log(x, pairs):
    """Rows ``v beats u by margin``: ``<x_u - x_v, theta> <= -margin`` over theta in [-1, 1]^k."""
    x = np.asarray(x, dtype=float)
    k = x.shape[1]
    u = np.array([p[0] for p in pairs])
    v = np.array([p[1] for p in pairs])
    rows = torch.tensor(x[u] - x[v], dtype=torch.float64)
    t = torch.tensor([-p[2] for p in pairs], dtype=torch.float64)
    space = RewardSpace.linear(torch.rand(1, 1, 1, k, dtype=torch.float64), lower=-1.0, upper=1.0)
    return FeasibleSet(space, linear_feedback=LinearFeedback(rows, t)), u, v, x.shape[0], rows.numpy(), t.numpy()


def _feasible(rows, t, keep):
    """Brute-force reference: does some theta in the box satisfy the kept rows (HiGHS, strictly: a 1e-7 margin)?"""
    idx = [i for i in range(len(t)) if keep[i]]
    if not idx:
        return True
    k = rows.shape[1]
    res = linprog(np.zeros(k), A_ub=rows[idx], b_ub=t[idx] + 1e-7, bounds=[(-1, 1)] * k, method="highs")
    return res.status == 0


def _irreducible(rows, t, subset):
    n = len(t)
    mask = [i in subset for i in range(n)]
    if _feasible(rows, t, mask):
        return False
    return all(_feasible(rows, t, [i in subset and i != j for i in range(n)]) for j in subset)


CYCLE = ([[0.0], [0.5], [1.0], [3.0]], [(0, 1, 0.1), (1, 2, 0.1), (2, 0, 0.1), (2, 3, 0.0)])
# no cycle in the graph (edges 0->1, 3->2, 4->5), but theta >= 0.5 and theta <= -0.5 together
LINEAR = ([[0.0], [1.0], [0.0], [1.0], [0.2], [0.0]], [(0, 1, 0.5), (3, 2, 0.5), (4, 5, -1.0)])


@pytest.mark.parametrize("case", [CYCLE, LINEAR], ids=["cycle", "linear"])
def test_row_conflict_names_an_infeasible_subset(case):
    fs, u, v, n, rows, t = _log(*case)
    assert not _feasible(rows, t, [True] * len(t))
    got = row_conflict(fs, u, v, n)
    assert got and not _feasible(rows, t, [i in got for i in range(len(t))])
    if case is CYCLE:  # a contradictory cycle: its rows telescope to 0 and its thresholds add up below 0
        assert sorted(got) == [0, 1, 2]
        assert np.abs(rows[list(got)].sum(0)).max() <= 1e-15 and t[list(got)].sum() < 0
    else:  # a linear conflict: irreducible (the deletion filter), checked subset by subset
        assert sorted(got) == [0, 1] and _irreducible(rows, t, set(got))


def test_row_conflict_of_a_feasible_log_is_empty():
    fs, u, v, n, rows, t = _log([[0.0], [1.0]], [(0, 1, 0.2)])
    assert _feasible(rows, t, [True]) and row_conflict(fs, u, v, n) == ()


def test_drop_conflicts_is_minimal_against_brute_force():
    # two cycles sharing no row and a linear conflict; 2 features
    x = [[0.0, 0.0], [0.5, 0.1], [1.0, 0.3], [0.0, 1.0], [0.1, 0.0], [0.0, 0.0], [1.0, 0.0]]
    pairs = [(0, 1, 0.1), (1, 2, 0.3), (2, 0, 0.1),   # cycle 0-1-2 (sum of margins 0.5 > 0)
             (3, 4, 0.2), (4, 3, 0.2),                 # a duplicate pair with its label flipped
             (5, 6, 0.6), (6, 5, -2.0)]                # theta_1 >= 0.6 and theta_1 <= 2 : feasible, no conflict
    fs, u, v, n, rows, t = _log(x, pairs)
    out = drop_conflicts(fs, u, v, n)
    keep = [i not in out.dropped for i in range(len(t))]
    assert _feasible(rows, t, keep) and out.slack >= -1e-9
    for i in out.dropped:  # minimal: putting any one back empties the set
        again = list(keep)
        again[i] = True
        assert not _feasible(rows, t, again)
    # brute force: no smaller set of dropped rows makes the rest feasible
    smallest = min(len(d) for r in range(len(t) + 1) for d in itertools.combinations(range(len(t)), r)
                   if _feasible(rows, t, [i not in d for i in range(len(t))]))
    assert len(out.dropped) == smallest == 2
    assert out.cycles == 2 and out.feasible_set.n_constraints == len(t) - 2
    # the documented tie-break: the flipped pair's rows 3 and 4 have equal margins, the later row goes; the first
    # cycle loses one of its rows (which one depends on the linear conflicts its other rows still have)
    assert 4 in out.dropped and 3 not in out.dropped and len(set(out.dropped) & {0, 1, 2}) == 1


def test_tight_rows_against_the_slater_lp():
    fs, u, v, n, rows, t = _log(*LINEAR)
    xi, tight = tight_rows(fs)
    ref = slater_slack(fs)
    assert xi == pytest.approx(ref.xi, abs=1e-9) and xi < 0
    # max xi s.t. rows theta + xi <= t (the Slater LP written out for HiGHS): theta = 0, xi = -0.5
    res = linprog([0.0, 1.0], A_ub=np.hstack([rows, -np.ones((3, 1))]), b_ub=t, bounds=[(-1, 1), (None, None)],
                  method="highs")
    assert -res.fun == pytest.approx(xi, abs=1e-7) and tight == [0, 1]


def test_inputs_with_demonstrations_or_a_batch_are_rejected():
    pr = random_problem(3, 2, 2, seed=0, demonstrations=1, trajectory_comparisons=0, policy_comparisons=0)
    empty = np.zeros(0, dtype=int)
    with pytest.raises(InputDataError, match="single feasible set of linear rows"):
        row_conflict(pr.feasible_set, empty, empty, 0)
    fs = _log(*CYCLE)[0]
    with pytest.raises(InputDataError, match="single feasible set of linear rows"):
        drop_conflicts(FeasibleSet.stack([fs, fs]), empty, empty, 0)


@pytest.mark.parametrize("near", [1e-4, 1e-6])
def test_a_row_just_off_tight_is_not_tight(near):
    """``theta_1 <= 0.3`` and ``theta_1 >= 0.5`` conflict: the Slater point is ``theta_1 = 0.4`` with ``xi = -0.1``
    (unique in ``theta_1``).  A third row ``theta_1 <= 0.3 + near`` has the slack ``xi + near`` there: not tight for
    ``near`` of 1e-4 or 1e-6 (the tolerance is 1e-7 relative), tight at ``near = 0`` (a duplicate of row 0)."""
    space = RewardSpace.parameters(2, lower=0.0, upper=1.0)
    rows = torch.tensor([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]], dtype=torch.float64)
    for extra, want in ((near, [0, 1]), (0.0, [0, 1, 2])):
        t = torch.tensor([0.3, -0.5, 0.3 + extra], dtype=torch.float64)
        xi, tight = tight_rows(FeasibleSet(space, linear_feedback=LinearFeedback(rows, t)))
        assert xi == pytest.approx(-0.1, abs=1e-9)
        assert tight == want, (extra, tight)
