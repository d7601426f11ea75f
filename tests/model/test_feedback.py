"""Feedback types (model/feedback.py): LinearFeedback validation (names the row and column of bad data); one spelling
of the default constraint labels everywhere."""

import pytest
import torch

from robrel_torch import InputDataError, PolicyComparison, RewardSpace, TrajectoryComparisons
from robrel_torch.model.feedback import LinearFeedback, feedback_label
from robrel_torch.testing import random_problem
from robrel_torch.training.auditor import RobustAuditor


def test_linear_feedback_keeps_float_dtype_and_converts_integers():
    lf = LinearFeedback(torch.ones(3, 2, dtype=torch.float32), torch.zeros(3, dtype=torch.float32))
    assert lf.coefficients.dtype == torch.float32 and len(lf) == 3
    ints = LinearFeedback([[1, 2], [3, 4]], [0, 1])
    assert ints.coefficients.dtype == torch.float64 and ints.t.dtype == torch.float64
    assert LinearFeedback.empty(5).coefficients.shape == (0, 5)


def test_linear_feedback_errors_name_the_row():
    bad = torch.zeros(3, 2)
    bad[1, 1] = float("nan")
    with pytest.raises(InputDataError, match=r"linear feedback 2: coefficient 1 is not finite"):
        LinearFeedback(bad, torch.zeros(3))
    with pytest.raises(InputDataError, match=r"linear feedback 3: threshold t must be finite"):
        LinearFeedback(torch.zeros(3, 2), torch.tensor([0.0, 1.0, float("inf")]))
    with pytest.raises(InputDataError, match=r"t must have shape \(3,\), got \(2,\)"):
        LinearFeedback(torch.zeros(3, 2), torch.zeros(2))
    with pytest.raises(InputDataError, match=r"shape \(m, k\), got \(3,\)"):
        LinearFeedback(torch.zeros(3), torch.zeros(3))
    huge = torch.full((4, 2), 3e38, dtype=torch.float32)  # finite, but their float32 sum overflows
    assert len(LinearFeedback(huge, torch.zeros(4))) == 4
    with pytest.raises(InputDataError, match="real numbers"):
        LinearFeedback(torch.zeros(3, 2, dtype=torch.bool), torch.zeros(3))


def test_from_reward_coefficients_pulls_back_through_the_features():
    g = torch.Generator().manual_seed(0)
    phi = torch.rand(2, 3, 2, 4, generator=g, dtype=torch.float64)
    space = RewardSpace.linear(phi)
    w = torch.randn(5, 2, 3, 2, generator=g, dtype=torch.float64)
    lf = LinearFeedback.from_reward_coefficients(space, w, torch.zeros(5, dtype=torch.float64))
    loop = torch.tensor([[float((w[i] * phi[..., j]).sum()) for j in range(4)] for i in range(5)], dtype=torch.float64)
    torch.testing.assert_close(lf.coefficients, loop, rtol=0, atol=1e-12)
    tab = RewardSpace.tabular(2, 3, 2)
    assert torch.equal(LinearFeedback.from_reward_coefficients(tab, w, torch.zeros(5)).coefficients, w.reshape(5, -1))
    w[2, 1, 0, 1] = float("inf")
    with pytest.raises(InputDataError, match=r"linear feedback 3: coefficient at \(h, s, a\)=\(1, 0, 1\)"):
        LinearFeedback.from_reward_coefficients(space, w, torch.zeros(5))
    with pytest.raises(InputDataError, match=r"must be real with shape \(m, 2, 3, 2\)"):
        LinearFeedback.from_reward_coefficients(space, w[:, :1], torch.zeros(5))


def test_default_labels_of_a_feasible_set_and_of_the_auditor_are_one_spelling():
    pr = random_problem(4, 2, 3, seed=0, demonstrations=1, trajectory_comparisons=2, policy_comparisons=2)
    expected = ([feedback_label("demonstration", 0)] + [feedback_label("trajectory_comparison", i) for i in range(2)]
                + [feedback_label("policy_comparison", i) for i in range(2)])
    assert list(pr.feasible_set.labels) == expected
    assert expected == ["demonstration 1", "trajectory comparison 1", "trajectory comparison 2",
                        "policy comparison 1", "policy comparison 2"]
    auditor = RobustAuditor(pr.feasible_set.space, pr.d_pi1, pr.d_pi2)
    s = torch.zeros(1, 3, dtype=torch.long)
    auditor.add_trajectory_comparisons(TrajectoryComparisons(s, s, s + 1, s, torch.zeros(1)))
    auditor.add_policy_comparisons([PolicyComparison(pr.d_pi1, pr.d_pi2, 1.0)] * 2)
    assert auditor.labels == ["trajectory comparison 1", "policy comparison 1", "policy comparison 2"]
    # after load_state_dict into an empty auditor, it names the loaded constraints the same way
    other = RobustAuditor(pr.feasible_set.space, pr.d_pi1, pr.d_pi2)
    other.load_state_dict(auditor.state_dict())
    assert other.labels == auditor.labels


def test_unknown_kind_is_rejected():
    with pytest.raises(InputDataError, match="feedback kind"):
        feedback_label("trajectory", 0)


def test_segments_are_laid_out_so_that_padding_cancels():
    """A comparison of segments at their own start steps: every value equals G(rej) - G(pref) over the segments'
    steps (a loop over the definition), the unused columns hold equal indices on both sides."""
    from robrel_torch import FeasibleSet, Trajectory, TrajectoryComparison

    g = torch.Generator().manual_seed(0)
    H, S, A = 5, 3, 2
    space = RewardSpace.tabular(H, S, A)
    comps = []
    for L, s1, s2 in ((2, 0, 3), (3, 1, 2), (1, 4, 4), (5, 0, 0)):
        st = torch.randint(S, (2, L), generator=g)
        ac = torch.randint(A, (2, L), generator=g)
        comps.append(TrajectoryComparison(Trajectory(st[0], ac[0], start=s1), Trajectory(st[1], ac[1], start=s2), 0.1))
    tcs = TrajectoryComparisons.from_list(comps)
    assert tcs.is_segments and tcs.preferred_states.shape == (4, 5) and tcs.length.tolist() == [2, 3, 1, 5]
    pref, rej = tcs.flat_indices(space.shape)
    assert pref.shape == (4, H) and torch.equal(pref[0, 2:], rej[0, 2:])  # padding: the same index on both sides
    fs = FeasibleSet(space, (), comps)
    thetas = torch.rand(7, space.dim, generator=g, dtype=torch.float64)
    r = space.reward(thetas)
    loop = torch.stack([torch.stack([c.rejected.ret(r[e]) - c.preferred.ret(r[e]) - c.t for c in comps])
                        for e in range(7)])
    torch.testing.assert_close(fs.values(thetas), loop, rtol=0, atol=1e-12)
    # whole trajectories keep today's layout (column h is step h)
    s5, a5 = torch.randint(S, (1, H), generator=g), torch.randint(A, (1, H), generator=g)
    whole = TrajectoryComparisons(s5, a5, s5, a5, torch.zeros(1))
    assert not whole.is_segments
    assert whole.flat_indices(space.shape)[0].tolist() == [[h * S * A + int(s5[0, h]) * A + int(a5[0, h])
                                                            for h in range(H)]]


def test_segment_errors_name_the_comparison():
    from robrel_torch import FeasibleSet, Trajectory, TrajectoryComparison

    space = RewardSpace.tabular(4, 2, 2)
    seg = Trajectory(torch.tensor([0, 1]), torch.tensor([1, 1]), start=3)
    with pytest.raises(InputDataError, match=r"trajectory comparison 1: preferred segment at steps 3..4 does not fit "
                                             r"the horizon H=4"):
        FeasibleSet(space, (), [TrajectoryComparison(seg, Trajectory(seg.states, seg.actions, start=0))])
    with pytest.raises(InputDataError, match="trajectory comparison 1: the rejected trajectory has 2 steps and no "
                                             "start step"):
        FeasibleSet(space, (), [TrajectoryComparison(seg, Trajectory(torch.tensor([0, 1]), torch.tensor([1, 1])))])
    # a whole trajectory among segments is the segment from step 0
    whole = Trajectory(torch.tensor([0, 1, 1, 0]), torch.tensor([1, 1, 0, 0]))
    seg2 = Trajectory(seg.states, seg.actions, start=2)
    mixed = FeasibleSet(space, (), [TrajectoryComparison(whole, whole, 0.0),
                                    TrajectoryComparison(seg2, Trajectory(seg.states, seg.actions, start=0))])
    r = torch.arange(16, dtype=torch.float64)  # flat index h * 4 + s * 2 + a
    assert mixed.values(r).tolist() == [0.0, (1.0 + 7.0) - (9.0 + 15.0)]
    with pytest.raises(InputDataError, match="different lengths .* LinearFeedback.from_reward_coefficients"):
        TrajectoryComparison(seg, Trajectory(torch.tensor([0]), torch.tensor([1]), start=0))
    short = Trajectory(torch.tensor([0, 1]), torch.tensor([1, 1]))
    with pytest.raises(InputDataError, match=r"have 2 steps, expected H=4 \(a shorter segment needs its start step"):
        FeasibleSet(space, (), [TrajectoryComparison(short, short)])
    with pytest.raises(InputDataError, match="start must be a step >= 0"):
        Trajectory(torch.tensor([0]), torch.tensor([0]), start=-1)
    z = torch.zeros(1, 2, dtype=torch.long)
    with pytest.raises(InputDataError, match="both preferred_start and rejected_start"):
        TrajectoryComparisons(z, z, z, z, torch.zeros(1), preferred_start=torch.zeros(1, dtype=torch.long))
    with pytest.raises(InputDataError, match=r"length 3 must be in 1..2"):
        TrajectoryComparisons(z, z, z, z, torch.zeros(1), preferred_start=torch.zeros(1, dtype=torch.long),
                              rejected_start=torch.zeros(1, dtype=torch.long), length=torch.tensor([3]))
    bad = Trajectory(torch.tensor([0, 5]), torch.tensor([1, 1]), start=1)
    with pytest.raises(InputDataError, match=r"preferred state 5 at step 2 is out of range 0..1"):
        FeasibleSet(space, (), [TrajectoryComparison(bad, Trajectory(torch.tensor([0, 1]), torch.tensor([0, 0]), start=0))])


def test_trajectory_occupancy_and_fractional_rows():
    from robrel_torch import Trajectory
    from robrel_torch.model.feedback import trajectory_occupancy

    w = Trajectory(torch.tensor([1, 0]), torch.tensor([0, 1]))
    d = trajectory_occupancy(w, (2, 2, 2))
    r = torch.arange(8, dtype=torch.float64).reshape(2, 2, 2)
    assert float((d * r).sum()) == float(w.ret(r))
    p = PolicyComparison(d, trajectory_occupancy(Trajectory(torch.tensor([0, 0]), torch.tensor([0, 0])), (2, 2, 2)),
                         alpha=0.5)
    torch.testing.assert_close(p.row(), 0.5 * p.rejected_occupancy - d)
    with pytest.raises(InputDataError, match=r"alpha must be in \(0, 1\], got 0.0"):
        PolicyComparison(d, d, alpha=0.0)
    with pytest.raises(InputDataError, match=r"alpha must be in \(0, 1\], got 1.5"):
        PolicyComparison(d, d, alpha=1.5)
    with pytest.raises(InputDataError, match="needs a whole trajectory"):
        trajectory_occupancy(Trajectory(torch.tensor([1]), torch.tensor([0]), start=1), (2, 2, 2))


def test_demonstration_constructors_and_sign():
    from robrel_torch import Demonstration
    from robrel_torch.testing import random_mdp

    mdp = random_mdp(2, 2, 2, generator=torch.Generator().manual_seed(0))
    d = mdp.occupancy(torch.full((2, 2, 2), 0.5, dtype=torch.float64))
    assert Demonstration.optimal(mdp, d).t == 0.0 and Demonstration.optimal(mdp, d).sign == 1
    bad = Demonstration.bad(mdp, d, 0.3)
    assert bad.sign == -1 and bad.t == 0.3
    assert "Slater" in Demonstration.optimal.__doc__
    for sign in (0, 2, True):
        with pytest.raises(InputDataError, match="sign must be"):
            Demonstration(mdp, d, 0.0, sign=sign)
