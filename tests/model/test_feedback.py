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
