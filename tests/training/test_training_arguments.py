"""Wrong argument types in the training-loop API (`RobustAuditor`) and the active queries are `InputDataError`s.

Found by calling each method 60 times with one argument replaced by a random wrong value: each case below raised a
bare `TypeError`, `RuntimeError`, `ValueError` or `AttributeError` before, e.g. `auditor.refresh([5])` "int()
argument must be ... not 'list'", `auditor.add_policy_comparisons(1.5)` "object of type 'float' has no len()",
`rank_queries(tensor, ...)` "'Tensor' object has no attribute 'batch_shape'".  `RobustAuditor(certify="no")`
certified (``bool("no")`` is true).  And a float32 ``theta`` (``torch.rand(k)``) failed in `contains` and `penalty`
of a float64 auditor with "expected scalar type Float but found Double"; it is cast now.
"""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from robrel_torch import PolicyComparison, TrajectoryComparisons
from robrel_torch.auditing.active_queries import rank_queries, suggest_queries, true_answers, with_answer
from robrel_torch.testing.random_problems import random_problem
from robrel_torch.training.auditor import RobustAuditor
from robrel_torch.training.ensemble_audit import audit_ensemble
from robrel_torch.training.imitation_data import feedback_from_imitation
from robrel_torch.training.interop import reward_from_module
from robrel_torch.training.observations import ObservationEncoding
from robrel_torch.training.reward_nets import tabulate_reward_net

from conftest import assert_names_argument, wrong_argument_cases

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


@wrong_argument_cases(CASES)
def test_a_wrong_type_is_an_input_data_error_naming_the_argument(problem, expected, build):
    assert_names_argument(expected, build, problem)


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


def _frag(states, actions):
    return SimpleNamespace(obs=np.array(list(states) + [0]), acts=np.array(actions))


def _pairs():
    return [(_frag([0, 1, 2], [1, 0, 1]), _frag([2, 2, 2], [0, 0, 0]))]


def _net(s, a, ns, done):
    return s.sum(-1) + a.sum(-1)


#: The readers of imitation's data and networks (the same fuzz, 80 calls per function, with a real FrozenLake
#: PreferenceDataset and BasicRewardNet: every case raised a bare error before, and a negative size reached torch:
#: `tabulate_reward_net(horizon=-5)` "Trying to create tensor with negative dimension -5").
IMITATION_CASES = [
    ("pairs: expected a PreferenceDataset or a list", lambda: feedback_from_imitation(3, [1.0], horizon=3, states=3,
                                                                                      actions=2)),
    ("pair 0: expected two fragments, got int", lambda: feedback_from_imitation([5], [1.0], horizon=3, states=3,
                                                                                actions=2)),
    ("preferences: expected numbers", lambda: feedback_from_imitation(_pairs(), {"q": 1}, horizon=3, states=3,
                                                                      actions=2)),
    ("(horizon, states, actions) must be (H, S, A), three positive integers",
     lambda: feedback_from_imitation(_pairs(), [1.0], horizon=None, states=3, actions=2)),
    ("(horizon, states, actions) must be (H, S, A)", lambda: feedback_from_imitation(_pairs(), [1.0], horizon=3,
                                                                                     states=-5, actions=2)),
    ("t: threshold t must be a number", lambda: feedback_from_imitation(_pairs(), [1.0], horizon=3, states=3,
                                                                         actions=2, t="0")),
    ("temperature must be a finite number >= 0", lambda: feedback_from_imitation(_pairs(), [0.7], horizon=3,
                                                                                 states=3, actions=2,
                                                                                 temperature=None)),
    ("tolerance: expected numbers", lambda: feedback_from_imitation(_pairs(), [0.7], horizon=3, states=3, actions=2,
                                                                    tolerance="0.1")),
    ("tolerance must be a finite number >= 0", lambda: feedback_from_imitation(_pairs(), [0.7], horizon=3, states=3,
                                                                               actions=2, tolerance=float("nan"))),
    ("starts: expected integer start steps", lambda: feedback_from_imitation(_pairs(), [1.0], horizon=3, states=3,
                                                                            actions=2, starts=[[0], [1, 2]])),
    ("stationary must be true or false", lambda: feedback_from_imitation(_pairs(), [1.0], horizon=3, states=3,
                                                                          actions=2, stationary=np.ones(3))),
    ("trajectories: expected a list of episodes", lambda: feedback_from_imitation(_pairs(), [1.0], horizon=3,
                                                                                  states=3, actions=2,
                                                                                  trajectories=7)),
    ("(horizon, states, actions) must be (H, S, A)", lambda: tabulate_reward_net(_net, horizon=-5, states=3,
                                                                                 actions=2)),
    ("net: expected a reward network or a callable", lambda: tabulate_reward_net(torch.ones(2), horizon=2, states=3,
                                                                                 actions=2)),
    ("unobserved_reward: expected a finite number or None",
     lambda: tabulate_reward_net(_net, horizon=2, states=3, actions=2, unobserved_reward="0")),
    ("shaping: one of", lambda: tabulate_reward_net(_net, horizon=2, states=3, actions=2, shaping=torch.ones(2))),
    ("observations: expected an ObservationEncoding", lambda: tabulate_reward_net(_net, horizon=2, states=3,
                                                                                  actions=2, observations=np.eye(3))),
    ("not a torch device", lambda: tabulate_reward_net(_net, horizon=2, states=3, actions=2, device=[0])),
    ("transitions: expected a tensor of numbers", lambda: tabulate_reward_net(_net, horizon=2, states=3, actions=2,
                                                                             transitions="p")),
    ("done: expected a tensor of numbers", lambda: tabulate_reward_net(
        _net, horizon=2, states=3, actions=2, transitions=torch.full((3, 2, 3), 1 / 3, dtype=torch.float64),
        done=None)),
    ("fn: expected a reward model", lambda: reward_from_module(None, 2, 3, 2)),
    ("(horizon, states, actions) must be (H, S, A)", lambda: reward_from_module(lambda h, s, a: h + s, 2, [3], 2)),
    ("dtype must be torch.float32 or torch.float64", lambda: reward_from_module(lambda h, s, a: h + s, 2, 3, 2,
                                                                                dtype=torch.int64)),
    ("the reward module's output: expected a tensor of numbers", lambda: reward_from_module(lambda h, s, a: None,
                                                                                            2, 3, 2)),
    ("observation encoding: n_observed must be a positive integer", lambda: ObservationEncoding.one_hot(-5)),
    ("observation encoding: n_observed must be a positive integer", lambda: ObservationEncoding.integer(None)),
    ("observation encoding: n_states must be a positive integer", lambda: ObservationEncoding.integer(4, n_states=0)),
    ("observation encoding: start must be an integer", lambda: ObservationEncoding.integer(4, start=0.5)),
    ("observation matrix: expected a tensor of numbers", lambda: ObservationEncoding.from_matrix("eye")),
    ("observation matrix: atol must be a finite number >= 0", lambda: ObservationEncoding.from_matrix(
        np.eye(3), atol=None)),
    ("audit_ensemble: feasible_set must be a FeasibleSet", lambda: audit_ensemble(None, None, None, None)),
]


@wrong_argument_cases(IMITATION_CASES)
def test_imitation_readers_name_a_wrong_argument(expected, build):
    assert_names_argument(expected, build)


def test_imitation_readers_take_numpy_sizes(problem):
    """What the checks pass: numpy sizes (`env.observation_space.n` is a numpy integer in some Gymnasium spaces)."""
    fb = feedback_from_imitation(_pairs(), np.array([1.0]), horizon=np.int64(3), states=np.int64(3), actions=2)
    assert len(fb.comparisons) == 1
    enc = ObservationEncoding.integer(np.int64(4), start=np.int64(1))
    assert (enc.n_states, enc.start) == (4, 1) and type(enc.n_states) is int
    table = tabulate_reward_net(_net, horizon=np.int32(2), states=3, actions=2)
    assert table.shape == (2, 3, 2)
    fs = problem.feasible_set
    ens = audit_ensemble(fs, problem.d_pi1, problem.d_pi2, torch.rand(2, H, S, A, dtype=torch.float64).tolist(),
                         method="lp")
    assert len(ens.members) == 2
