"""Wrong argument types in the training-loop API (`RobustAuditor`) and the active queries are `InputDataError`s.

Found by calling each method 60 times with one argument replaced by a random wrong value: each case below raised a
bare `TypeError`, `RuntimeError`, `ValueError` or `AttributeError` before, e.g. `auditor.refresh([5])` "int()
argument must be ... not 'list'", `auditor.add_policy_comparisons(1.5)` "object of type 'float' has no len()",
`rank_queries(tensor, ...)` "'Tensor' object has no attribute 'batch_shape'".  `RobustAuditor(certify="no")`
certified (``bool("no")`` is true).  And a float32 ``theta`` (``torch.rand(k)``) failed in `contains` and `penalty`
of a float64 auditor with "expected scalar type Float but found Double"; it is cast now.
"""

import pytest
import torch

from robrel_torch import InputDataError, PolicyComparison, TrajectoryComparisons
from robrel_torch.auditing.active_queries import rank_queries, suggest_queries, true_answers, with_answer
from robrel_torch.testing.random_problems import random_problem
from robrel_torch.training.auditor import RobustAuditor

H, S, A = 3, 4, 2


@pytest.fixture(scope="module")
def problem():
    return random_problem(S, A, H, seed=0)


def _occ(seed):
    d = torch.rand(H, S, A, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return d / d.sum((-2, -1), keepdim=True)


def _pool():
    g = torch.Generator().manual_seed(3)
    return TrajectoryComparisons(torch.randint(0, S, (4, H), generator=g), torch.randint(0, A, (4, H), generator=g),
                                 torch.randint(0, S, (4, H), generator=g), torch.randint(0, A, (4, H), generator=g),
                                 torch.zeros(4))


def _auditor(p, **kw):
    return RobustAuditor(p.feasible_set.space, p.d_pi1, p.d_pi2,
                         policy_comparisons=[PolicyComparison(_occ(1), _occ(2), 1.0)], **kw)


CASES = [
    ("certify must be true or false", lambda p: _auditor(p, certify="no")),
    ("certify_tol must be a positive number", lambda p: _auditor(p, certify_tol=float("inf"))),
    ("slater_method must be one of", lambda p: _auditor(p, slater_method=torch.ones(2))),
    ("policy comparisons: expected a list", lambda p: _auditor(p).add_policy_comparisons(1.5)),
    ("demonstrations: expected a list", lambda p: _auditor(p).add_demonstrations(torch.ones(2))),
    ("labels: expected a list of strings", lambda p: _auditor(p).add_policy_comparisons(
        [PolicyComparison(_occ(3), _occ(4), 1.0)], labels=torch.ones(1))),
    ("labels: expected a list of strings", lambda p: _auditor(p).add_trajectory_comparisons(
        _pool(), labels="abcd")),
    ("iterations must be a positive integer", lambda p: _auditor(p).refresh([5])),
    ("iterations must be a positive integer", lambda p: _auditor(p).refresh(float("inf"))),
    ("warm must be true or false", lambda p: _auditor(p).refresh(5, warm=torch.ones(2))),
    ("x: estimates must be a number", lambda p: _auditor(p).report({"x": 1})),
    ("x: estimates must be a number", lambda p: _auditor(p)(None)),
    ("theta: expected a tensor of numbers", lambda p: _auditor(p).penalty(None)),
    ("theta: expected shape", lambda p: _auditor(p).implied_estimate(torch.ones(3))),
    ("tol must be a finite number >= 0", lambda p: _auditor(p).contains(torch.rand(H * S * A), tol="0")),
    ("k must be a positive integer", lambda p: suggest_queries(p.feasible_set, p.d_pi1 - p.d_pi2, _pool(), None,
                                                               method="lp")),
    ("rank_queries: feasible_set must be a FeasibleSet", lambda p: rank_queries(torch.ones(2), p.d_pi1, _pool())),
    ("method must be one of", lambda p: rank_queries(p.feasible_set, p.d_pi1 - p.d_pi2, _pool(), method=["lp"])),
    ("tolerance must be a finite number >= 0", lambda p: rank_queries(p.feasible_set, p.d_pi1 - p.d_pi2, _pool(),
                                                                      method="lp", tolerance=None)),
    ("warm_start must be true or false", lambda p: rank_queries(p.feasible_set, p.d_pi1 - p.d_pi2, _pool(),
                                                                method="lp", warm_start="yes")),
    ("config: expected an LPConfig", lambda p: rank_queries(p.feasible_set, p.d_pi1 - p.d_pi2, _pool(),
                                                            config={"tol": 1})),
    ("pool: expected TrajectoryComparisons or a list of PolicyComparison",
     lambda p: rank_queries(p.feasible_set, p.d_pi1 - p.d_pi2, 4, method="lp")),
    ("true_answers: space must be a RewardSpace", lambda p: true_answers(p.d_pi1, _pool(), torch.rand(H * S * A))),
    ("theta: expected shape", lambda p: true_answers(p.feasible_set.space, _pool(), torch.rand(2))),
    ("with_answer: feasible_set must be a FeasibleSet", lambda p: with_answer(None, _pool(), 1, True)),
    ("with_answer: candidate 1.0 out of range", lambda p: with_answer(p.feasible_set, _pool(), 1.0, True)),
    ("first_preferred must be true or false", lambda p: with_answer(p.feasible_set, _pool(), 1, torch.ones(2))),
]


@pytest.mark.parametrize("expected, build", CASES, ids=[f"{i}-{c[0][:30]}" for i, c in enumerate(CASES)])
def test_a_wrong_type_is_an_input_data_error_naming_the_argument(problem, expected, build):
    with pytest.raises(InputDataError) as info:
        build(problem)
    assert expected in str(info.value)


def test_float32_parameters_reach_a_float64_auditor(problem):
    """A training loop's float32 parameters: the penalty and the implied estimate equal those of the float64 cast,
    and the penalty's gradient reaches the float32 tensor."""
    aud = _auditor(problem)
    th = torch.rand(aud.space.dim, requires_grad=True)
    pen = aud.penalty(th)
    torch.testing.assert_close(pen, aud.penalty(th.detach().double()), rtol=0, atol=0)
    pen.backward()
    assert th.grad is not None and th.grad.dtype == torch.float32
    torch.testing.assert_close(aud.implied_estimate(th.detach()), aud.implied_estimate(th.detach().double()),
                               rtol=0, atol=0)
    assert aud.contains(th.detach()) == aud.contains(th.detach().double())
    answers = true_answers(aud.space, _pool(), th.detach())
    assert torch.equal(answers, true_answers(aud.space, _pool(), th.detach().double()))
