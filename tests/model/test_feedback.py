"""Feedback labels (model/feedback.py): one spelling of the default constraint labels everywhere."""

import pytest
import torch

from robrel_torch import InputDataError, PolicyComparison, TrajectoryComparisons
from robrel_torch.model.feedback import feedback_label
from robrel_torch.testing import random_problem
from robrel_torch.training.auditor import RobustAuditor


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
