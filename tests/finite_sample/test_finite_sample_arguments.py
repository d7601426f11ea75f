"""Wrong argument types in the finite-sample API (Algorithm 1 from data) are `InputDataError`s naming the argument.

Found by calling each public function of `robrel_torch.finite_sample` 150 times with one argument replaced by a
random wrong value (None, a string, a dict, a list, a bool, NaN, inf, 10**30, a tensor of the wrong shape): every
case below raised a bare `TypeError`, `ValueError`, `OverflowError`, `RuntimeError` or `AttributeError` before, e.g.
`rf_express(None, episodes=5)` "'NoneType' object has no attribute 'horizon'", `sample_complexity(epsilon=None, ...)`
"float() argument must be a string or a real number", `TabularSimulator(mdp).rollouts(policy, 10**30, ...)` "Overflow
when unpacking long long", `synthetic_problem(S=2.5)` "'float' object cannot be interpreted as an integer".
"""

import numpy as np
import pytest
import torch

from robrel_torch import FeasibleSet, InputDataError, PolicyComparison, RewardSpace, TabularMDP
from robrel_torch.finite_sample.estimation import (TrajectoryData, empirical_occupancy, estimate_initial,
                                                   estimate_transitions, transition_counts)
from robrel_torch.finite_sample.exploration import beta_threshold, rf_express, rf_express_bound
from robrel_torch.finite_sample.forward_model import TabularSimulator, check_policy, collect
from robrel_torch.finite_sample.from_data import (DemonstrationData, PolicyComparisonData, audit_from_data,
                                                  feasible_set_from_data)
from robrel_torch.finite_sample.sample_complexity import estimate_slater_slack, sample_complexity
from robrel_torch.finite_sample.synthetic_problem import synthetic_problem

from conftest import assert_names_argument, wrong_argument_cases

H, S, A = 3, 4, 2
SHAPE = (H, S, A)


def _mdp():
    g = torch.Generator().manual_seed(0)
    p = torch.rand(H, S, A, S, generator=g, dtype=torch.float64)
    return TabularMDP(p / p.sum(-1, keepdim=True), torch.full((S,), 1.0 / S, dtype=torch.float64))


def _data(n=5):
    g = torch.Generator().manual_seed(1)
    return torch.randint(0, S, (n, H), generator=g), torch.randint(0, A, (n, H), generator=g)


def _uniform():
    return torch.full((H, S, A), 1.0 / A, dtype=torch.float64)


def _space():
    return RewardSpace.tabular(H, S, A)


CASES = [
    # estimation
    ("shape must be (H, S, A), three positive integers", lambda: empirical_occupancy(_data(), shape=(H, S))),
    ("shape must be (H, S, A)", lambda: empirical_occupancy(_data(), shape=5)),
    ("shape must be (H, S, A)", lambda: transition_counts(_data(), shape=(H, S, 2.0))),
    ("dtype must be torch.float32 or torch.float64", lambda: empirical_occupancy(_data(), shape=SHAPE,
                                                                                   dtype=torch.int64)),
    ("not a torch device", lambda: empirical_occupancy(_data(), shape=SHAPE, device={"d": 1})),
    ("n_states must be a positive integer", lambda: estimate_initial(_data(), n_states=None)),
    ("dtype must be torch.float32 or torch.float64", lambda: estimate_transitions(torch.zeros(H, S, A, S,
                                                                                            dtype=torch.int64),
                                                                                  dtype="float64")),
    # exploration
    ("rf_express: model: expected a forward model", lambda: rf_express(None, episodes=5, progress=False)),
    ("rf_express: model: expected a forward model", lambda: rf_express(_mdp(), episodes=5, progress=False)),
    ("episodes must be a positive integer", lambda: rf_express(TabularSimulator(_mdp()), episodes=[5],
                                                               progress=False)),
    ("episodes must be a positive integer", lambda: rf_express(TabularSimulator(_mdp()), episodes=float("inf"),
                                                               progress=False)),
    ("seed must be an integer in", lambda: rf_express(TabularSimulator(_mdp()), episodes=2, seed="0",
                                                      progress=False)),
    ("seed must be an integer in", lambda: rf_express(TabularSimulator(_mdp()), episodes=2, seed=2 ** 64,
                                                      progress=False)),
    ("delta must be a number in (0, 1)", lambda: rf_express(TabularSimulator(_mdp()), episodes=2, delta=None,
                                                            progress=False)),
    ("delta must be a number in (0, 1)", lambda: rf_express(TabularSimulator(_mdp()), episodes=2, delta=True,
                                                            progress=False)),
    ("epsilon must be a positive number", lambda: rf_express(TabularSimulator(_mdp()), epsilon="0.1",
                                                             progress=False)),
    ("sampling must be one of", lambda: rf_express(TabularSimulator(_mdp()), episodes=2, sampling=["clipped"],
                                                   progress=False)),
    ("progress must be true or false", lambda: rf_express(TabularSimulator(_mdp()), episodes=2, progress="no")),
    ("generator must be a torch.Generator", lambda: rf_express(TabularSimulator(_mdp()), episodes=2, generator=0,
                                                               progress=False)),
    ("transition counts: expected a tensor of numbers", lambda: rf_express_bound(None, delta=0.1)),
    ("transition counts: expected real counts of shape (H, S, A, S)",
     lambda: rf_express_bound(torch.ones(H, S, A), delta=0.1)),
    ("shape must be (H, S, A)", lambda: beta_threshold(1.0, delta=0.1, shape=None)),
    # forward models
    ("the number of rollouts must be a positive integer",
     lambda: TabularSimulator(_mdp()).rollouts(_uniform(), 10 ** 30, generator=torch.Generator())),
    ("the number of rollouts must be a positive integer",
     lambda: TabularSimulator(_mdp()).rollouts(_uniform(), None, generator=torch.Generator())),
    ("generator must be a torch.Generator", lambda: TabularSimulator(_mdp()).rollouts(_uniform(), 3, generator=7)),
    ("policy: expected a tensor of numbers", lambda: TabularSimulator(_mdp()).rollouts(
        {"p": 1}, 3, generator=torch.Generator())),
    ("policy: expected action probabilities or action indices", lambda: check_policy(
        torch.ones(H, S, dtype=torch.bool), SHAPE)),
    ("shape must be (H, S, A)", lambda: check_policy(_uniform(), True)),
    ("seed must be an integer in", lambda: TabularSimulator(_mdp()).reset(seed=None)),
    ("model: expected a forward model", lambda: collect(_mdp(), _uniform(), 3, generator=torch.Generator())),
    # data and the estimated set
    ("demonstration data: threshold t must be a number", lambda: DemonstrationData(_data(), "0.1", mdp=_mdp())),
    ("demonstration data: episodes must be a positive integer",
     lambda: DemonstrationData(_data(), 0.1, model=TabularSimulator(_mdp()), episodes=2.5)),
    ("demonstration data: epsilon must be a positive number",
     lambda: DemonstrationData(_data(), 0.1, model=TabularSimulator(_mdp()), epsilon=[0.1])),
    ("demonstration data: model: expected a forward model",
     lambda: DemonstrationData(_data(), 0.1, model=_mdp(), episodes=2)),
    ("demonstration data: mdp must be a TabularMDP", lambda: DemonstrationData(_data(), 0.1, mdp=torch.ones(3))),
    ("demonstration data: exploration must be an ExplorationResult",
     lambda: DemonstrationData(_data(), 0.1, exploration="run")),
    ("policy comparison data: threshold t must be finite", lambda: PolicyComparisonData(_data(), _data(),
                                                                                        float("nan"))),
    ("demonstrations: expected a list of data", lambda: feasible_set_from_data(
        _space(), demonstrations=DemonstrationData(_data(), 0.1, mdp=_mdp()), progress=False)),
    ("policy_comparisons: expected a list of data", lambda: feasible_set_from_data(
        _space(), policy_comparisons=1.5, progress=False)),
    ("delta must be a number in (0, 1)", lambda: feasible_set_from_data(_space(), delta="x", progress=False)),
    ("seed must be an integer in", lambda: feasible_set_from_data(_space(), seed=0.5, progress=False)),
    ("progress must be true or false", lambda: feasible_set_from_data(_space(), progress=None)),
    ("labels: expected a list of strings", lambda: feasible_set_from_data(
        _space(), policy_comparisons=[PolicyComparisonData(_data(), _data(), 1.0)], labels="a", progress=False)),
    ("seed must be an integer in", lambda: audit_from_data(_data(), _data(), space=_space(), seed=[0],
                                                           progress=False)),
    # the theorem's counts and the synthetic problem
    ("shape must be (H, S, A)", lambda: sample_complexity(epsilon=0.1, delta=0.1, xi=0.1, shape=(H, S, "A"))),
    ("epsilon must lie in (0, 2H]", lambda: sample_complexity(epsilon=None, delta=0.1, xi=0.1, shape=SHAPE)),
    ("epsilon must lie in (0, 2H]", lambda: sample_complexity(epsilon=torch.ones(2), delta=0.1, xi=0.1,
                                                             shape=SHAPE)),
    ("delta must be a number in (0, 1)", lambda: sample_complexity(epsilon=0.1, delta="x", xi=0.1, shape=SHAPE)),
    ("xi (Slater slack) must be a positive finite number", lambda: sample_complexity(epsilon=0.1, delta=0.1,
                                                                                    xi=[0.1], shape=SHAPE)),
    ("n_demonstrations must be an integer >= 0", lambda: sample_complexity(epsilon=0.1, delta=0.1, xi=0.1,
                                                                          shape=SHAPE, n_demonstrations=None)),
    ("n_policy_comparisons must be an integer >= 0", lambda: sample_complexity(
        epsilon=0.1, delta=0.1, xi=0.1, shape=SHAPE, n_policy_comparisons=float("inf"))),
    ("cap must be a positive finite number or None", lambda: estimate_slater_slack(
        FeasibleSet(_space(), [], [], [PolicyComparison(_uniform() / S, _uniform() / S, 0.5)]), cap="1")),
    ("S must be a positive integer", lambda: synthetic_problem(2.5)),
    ("H must be a positive integer", lambda: synthetic_problem(4, 2, None)),
    ("trajectory_comparisons must be an integer >= 0", lambda: synthetic_problem(trajectory_comparisons=-1)),
    ("margin must be a finite number >= 0", lambda: synthetic_problem(margin=float("nan"))),
    ("seed must be an integer in", lambda: synthetic_problem(seed="0")),
    ("n must be a positive integer", lambda: synthetic_problem().sample(torch.ones(2))),
    ("episodes must be a positive integer", lambda: synthetic_problem().sample(5, episodes=0)),
]


@wrong_argument_cases(CASES)
def test_a_wrong_type_is_an_input_data_error_naming_the_argument(expected, build):
    assert_names_argument(expected, build)


def test_the_right_types_still_run():
    """The checks refuse only wrong types: numpy integers and floats pass, and a seed is any 64-bit integer."""
    sim = TabularSimulator(_mdp())
    run = rf_express(sim, episodes=np.int64(3), delta=np.float32(0.1), seed=2 ** 64 - 1, progress=False)
    assert run.episodes == 3
    assert rf_express(sim, episodes=3, seed=-(2 ** 63), progress=False).episodes == 3
    d = sim.rollouts(_uniform(), np.int32(4), generator=torch.Generator())
    assert isinstance(d, TrajectoryData) and d.n == 4
    assert empirical_occupancy(d, shape=(np.int64(H), S, A)).occupancy.shape == SHAPE
    sc = sample_complexity(epsilon=np.float64(1.0), delta=0.1, xi=np.float32(0.5), shape=SHAPE,
                           n_demonstrations=np.int64(1))
    assert sc.n_demonstrations == 1 and sc.n_exploration > 0
    prob = synthetic_problem(np.int64(4), 2, 3, seed=np.int64(3), margin=0)
    assert prob.sample(np.int64(5), episodes=np.int32(2)).demonstrations[0].episodes == 2


@pytest.mark.parametrize("off, ok", [(2e-6, False), (5e-7, True)])
def test_a_policy_is_checked_and_renormalised_as_the_mdp_laws_are(off, ok):
    """A stochastic policy's rows must sum to 1 within 1e-6 (the MDP's rule, the first bad row named), and one
    within it is renormalised (rollouts and occupancies then keep mass 1); negative entries are named too."""
    p = torch.full(SHAPE, 1.0 / SHAPE[2], dtype=torch.float64)
    p[1, 0] *= 1 + off
    if not ok:
        with pytest.raises(InputDataError, match=r"policy: probabilities at h=1, s=0 sum to"):
            check_policy(p, SHAPE)
        return
    got = check_policy(p, SHAPE)
    assert float((got.sum(-1) - 1).abs().max()) <= 4e-16
    bad = p.clone()
    bad[0, 1, 0] = -0.5
    with pytest.raises(InputDataError, match=r"policy: negative probability -0.5 at h=0, s=1, a=0"):
        check_policy(bad, SHAPE)
