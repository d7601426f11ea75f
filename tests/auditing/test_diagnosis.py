import pytest
import torch
from hypothesis import given, settings, strategies as st

from robrel_torch import FeasibleSet, RewardSpace, TrajectoryComparisons
from robrel_torch.auditing.diagnosis import deletion_filter, find_conflict, infeasible_error, is_empty, preference_cycles, subset


def _fs(pairs, ts, n_traj=6, H=2, S=3, A=2, seed=0, dup=None):
    g = torch.Generator().manual_seed(seed)
    st_ = torch.randint(0, S, (n_traj, H), generator=g)
    ac = torch.randint(0, A, (n_traj, H), generator=g)
    if dup:
        st_[dup[1]], ac[dup[1]] = st_[dup[0]], ac[dup[0]]
    P = [p for p, _ in pairs]
    R = [r for _, r in pairs]
    tcs = TrajectoryComparisons(st_[P], ac[P], st_[R], ac[R], torch.tensor(ts, dtype=torch.float64))
    return FeasibleSet(RewardSpace.tabular(H, S, A, lower=0.0, upper=1.0), [], tcs, [])


def test_cycles_and_self_loops():
    # 0>1>2>0 sums to -0.3; 0 vs its copy 4 with t=-0.1; 3>1 harmless
    fs = _fs([(0, 1), (1, 2), (2, 0), (0, 4), (3, 1)], [-0.1, -0.1, -0.1, -0.1, 0.5], dup=(0, 4))
    cyc = preference_cycles(fs)
    assert sorted(c.constraints for c in cyc) == [(0, 2, 1), (3,)]
    assert all(c.total < 0 for c in cyc)
    assert find_conflict(fs) == ("trajectory comparison 1", "trajectory comparison 2", "trajectory comparison 3")
    err = infeasible_error(fs)
    assert "cycle [trajectory comparison 4]" in str(err) and err.conflicting


def test_subset_mask_and_indices():
    fs = _fs([(0, 1), (1, 2), (2, 0)], [-0.1, 0.0, 0.0])
    a, b = subset(fs, [0, 2]), subset(fs, [True, False, True])
    assert a.labels == b.labels == ("trajectory comparison 1", "trajectory comparison 3")
    assert torch.equal(a.tc_t, b.tc_t) and is_empty(fs) and not is_empty(a)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, 4), st.integers(0, 4), st.floats(-1.0, 1.0)), min_size=1, max_size=8))
def test_cycles_agree_with_lp(edges):
    """Whenever a contradictory cycle is found the set is empty (LP) and the cycle's constraints
    alone are empty; the deletion filter gives an irreducible infeasible subset."""
    pairs = [(p, r) for p, r, _ in edges]
    ts = [round(t, 3) for _, _, t in edges]
    fs = _fs(pairs, ts, n_traj=5, H=3, S=2, A=2)
    fs = FeasibleSet.from_tensors(RewardSpace.tabular(3, 2, 2, lower=-100.0, upper=100.0), fs.tensors, fs.labels)
    cyc = preference_cycles(fs)
    empty = is_empty(fs)
    for c in cyc:
        assert is_empty(subset(fs, c.constraints))
    assert empty or not cyc  # a cycle is a contradiction whatever the reward (not conversely: returns
    # of trajectories sharing (h, s, a) entries are linearly dependent)
    if empty:
        iis = deletion_filter(fs)
        assert is_empty(subset(fs, iis))
        for i in iis:
            assert not is_empty(subset(fs, [j for j in iis if j != i]))


def test_batch_warns_when_an_audit_has_no_strictly_feasible_reward():
    import torch

    from robrel_torch import SlaterWarning, TrajectoryComparisons
    from robrel_torch.io.named_audits import solve_audits
    from robrel_torch.testing import random_problem

    pr = random_problem(4, 2, 2, seed=2, demonstrations=0, trajectory_comparisons=0, policy_comparisons=0)
    s = torch.tensor([[0, 0], [1, 1]])
    a = torch.zeros_like(s)
    tight = pr.feasible_set.with_feedback(
        trajectory_comparisons=TrajectoryComparisons(s, a, s.flip(0), a, torch.zeros(2)))
    with pytest.warns(SlaterWarning, match="audit tight: no strictly feasible reward"):
        entries = solve_audits([("tight", tight)], pr.c, method="lp")
    assert "error" not in entries[0]


def test_conflict_between_a_comparison_and_linear_feedback_is_named():
    """Box [0, 1]; trajectory 0 preferred to 1 by a margin of 0.5 (G(1) - G(0) <= -0.5) contradicts a linear row
    bounding the same return difference from the other side; the deletion filter finds exactly that pair."""
    from robrel_torch.model.feedback import LinearFeedback

    fs = _fs([(0, 1), (2, 3)], [-0.5, 0.0])
    rows, _ = fs.comparison_rows()  # theta-space row of G(1) - G(0), row 0
    lf = LinearFeedback(torch.stack([-rows[0], torch.zeros_like(rows[0])]), torch.tensor([-0.6, 1.0]))
    both = fs.with_feedback(linear_feedback=lf)  # -(G(1) - G(0)) <= -0.6, i.e. G(1) - G(0) >= 0.6
    assert both.labels[2:] == ("linear feedback 1", "linear feedback 2")
    assert is_empty(both) and not is_empty(subset(both, [0, 1, 3]))
    assert deletion_filter(both) == (0, 2)
    assert find_conflict(both) == ("trajectory comparison 1", "linear feedback 1")
    err = infeasible_error(both)
    assert "2 linear feedback rows" in str(err) and err.conflicting == ("trajectory comparison 1", "linear feedback 1")
    kept = subset(both, [False, True, True, False])
    assert kept.labels == ("trajectory comparison 2", "linear feedback 1") and kept.n_linear_feedback == 1
    assert torch.equal(kept.lf_coef, lf.coefficients[:1].to(kept.lf_coef.dtype))
