"""Arguments of the wrong type are `InputDataError`s that name the argument, never a bare TypeError, RuntimeError or
AttributeError from deep inside torch (`model/tensor_input.py`, `model/scalar_input.py`).

Each case below raised one of those before (found by calling every public constructor with random wrong values:
None, strings, dicts, lists, bools, tensors of the wrong shape): e.g. `TrajectoryComparison(tensor, tensor)` gave
"'Tensor' object has no attribute 'horizon'", `PDSMConfig(tol=torch.ones(2))` "Boolean value of Tensor with more
than one value is ambiguous", `FeasibleSet(space, 1.5)` "object of type 'float' has no len()".
"""

import math

import pytest
import torch

from robrel_torch import (BTLPolicyComparison, BTLTrajectoryComparison, Demonstration, FeasibleSet, InputDataError,
                          LinearFeedback, LPConfig, PDHGConfig, PDSMConfig, PolicyComparison, RewardSpace, TabularMDP,
                          Trajectory, TrajectoryComparison, TrajectoryComparisons)
from robrel_torch.model.btl import hoeffding_tolerance, label_band
from robrel_torch.model.rewards import state_features, stationary_features
from robrel_torch.model.trajectory_occupancy import trajectory_occupancy
from robrel_torch.testing import random_mdp, random_policy, random_problem
from robrel_torch.testing.families import family_problem

from conftest import assert_names_argument, wrong_argument_cases

H, S, A = 3, 4, 2


def _mdp():
    return TabularMDP(torch.full((H, S, A, S), 1.0 / S, dtype=torch.float64), torch.full((S,), 1.0 / S,
                                                                                       dtype=torch.float64))


def _occ():
    return torch.full((H, S, A), 1.0 / (S * A), dtype=torch.float64)


def _traj():
    return Trajectory(torch.tensor([0, 1, 2]), torch.tensor([0, 1, 1]))


CASES = [
    ("trajectory states", lambda: Trajectory(None, torch.tensor([0, 1, 1]))),
    ("trajectory actions", lambda: Trajectory(torch.tensor([0, 1, 2]), {"a": 1})),
    ("trajectory comparison: preferred must be a Trajectory", lambda: TrajectoryComparison(torch.zeros(3), _traj())),
    ("trajectory comparison: rejected must be a Trajectory", lambda: TrajectoryComparison(_traj(), [0, 1, 2])),
    ("trajectory comparison: threshold t must be a number", lambda: TrajectoryComparison(_traj(), _traj(), True)),
    ("trajectory comparison: threshold t must be a number", lambda: TrajectoryComparison(_traj(), _traj(),
                                                                                         torch.ones(2))),
    ("preferred_states", lambda: TrajectoryComparisons(None, torch.zeros(1, H, dtype=torch.int64),
                                                       torch.zeros(1, H, dtype=torch.int64),
                                                       torch.zeros(1, H, dtype=torch.int64), torch.zeros(1))),
    ("trajectory comparisons: t", lambda: TrajectoryComparisons(*[torch.zeros(1, H, dtype=torch.int64)] * 4, "x")),
    ("demonstration expert occupancy", lambda: Demonstration(_mdp(), None, 0.1)),
    ("demonstration: sign", lambda: Demonstration(_mdp(), _occ(), 0.1, torch.ones(2))),
    ("policy comparison preferred occupancy", lambda: PolicyComparison("x", _occ())),
    ("policy comparison: alpha", lambda: PolicyComparison(_occ(), _occ(), 0.0, True)),
    ("linear feedback: coefficients", lambda: LinearFeedback(None, torch.zeros(1))),
    ("linear feedback: t", lambda: LinearFeedback(torch.ones(1, 2, dtype=torch.float64), {"t": 0})),
    ("BTL policy comparison: probability must be one number",
     lambda: BTLPolicyComparison(_occ(), _occ(), [0.6, 0.7])),
    ("BTL trajectory comparison: probability", lambda: BTLTrajectoryComparison(_traj(), _traj(), None)),
    ("BTL trajectory comparison: temperature", lambda: BTLTrajectoryComparison(_traj(), _traj(), 0.7, "hot")),
    ("reward space: horizon must be a positive integer", lambda: RewardSpace.tabular(torch.tensor(3), S, A)),
    ("reward space: states must be a positive integer", lambda: RewardSpace.tabular(H, 4.0, A)),
    ("upper", lambda: RewardSpace.tabular(H, S, A, upper="1")),
    ("features", lambda: RewardSpace.linear(None)),
    ("feasible set: space must be a RewardSpace", lambda: FeasibleSet(None)),
    ("feasible set: demonstrations must be a list", lambda: FeasibleSet(RewardSpace.tabular(H, S, A), 1.5)),
    ("feasible set: policy_comparisons must be a list",
     lambda: FeasibleSet(RewardSpace.tabular(H, S, A), [], [], PolicyComparison(_occ(), _occ()))),
    ("feasible set: trajectory_comparisons must be a list", lambda: FeasibleSet(RewardSpace.tabular(H, S, A), [],
                                                                                "rows")),
    ("tol must be a positive finite number", lambda: PDSMConfig(tol=torch.ones(2))),
    ("check_every must be a positive integer", lambda: PDSMConfig(check_every=None)),
    ("record_every must be a positive integer", lambda: PDSMConfig(record_every=True)),
    ("restarts must be true or false", lambda: PDSMConfig(restarts=1)),
    ("schedule must be one of", lambda: PDSMConfig(schedule=["adaptive"])),
    ("feasibility_tol must be a positive finite number", lambda: PDHGConfig(feasibility_tol="x")),
    ("ruiz_iterations must be an integer >= 0", lambda: PDHGConfig(ruiz_iterations=[1])),
    ("time_limit must be a positive finite number or None", lambda: PDHGConfig(time_limit={"s": 1})),
    ("primal_weight_smoothing must be a finite number in (0, 1]", lambda: PDHGConfig(primal_weight_smoothing=None)),
    ("reflection must be a finite number in [0, 1]", lambda: PDHGConfig(reflection=1.5)),
    ("primal_weight_max_change must be a finite number >= 1 or None", lambda: PDHGConfig(primal_weight_max_change=0.5)),
    ("primal_weight_max_change must be a finite number >= 1 or None", lambda: PDHGConfig(primal_weight_max_change="10")),
    ("dtype must be torch.float32, torch.float64 or None", lambda: PDHGConfig(dtype="float16")),
    ("sparse must be true or false or None", lambda: PDHGConfig(sparse="yes")),
    ("solver must be one of", lambda: LPConfig(solver=None)),
    ("time_limit must be a positive finite number or None", lambda: LPConfig(time_limit="10")),
]


@wrong_argument_cases(CASES)
def test_a_wrong_type_is_an_input_data_error_naming_the_argument(expected, build):
    assert_names_argument(expected, build)


def test_the_right_types_still_build():
    """The checks refuse only wrong types: numbers as ints or floats, float sign 1.0 and numpy scalars pass."""
    import numpy as np

    assert PDSMConfig(tol=1, check_every=10, step_size=0.5).tol == 1
    assert PDHGConfig(time_limit=5, reflection=0, dtype=torch.float32, sparse=None).reflection == 0
    assert LPConfig(time_limit=1.5).time_limit == 1.5
    assert Demonstration(_mdp(), _occ(), np.float64(0.1), 1.0).sign == 1
    assert TrajectoryComparison(_traj(), _traj(), np.float32(0.5)).t == 0.5
    assert BTLTrajectoryComparison(_traj(), _traj(), torch.tensor(0.7)).probability == pytest.approx(0.7)
    assert FeasibleSet(RewardSpace.tabular(H, S, A), (), (), ()).n_constraints == 0


def test_numpy_scalars_are_numbers():
    """`np.int64(100)` or `np.float32(1e-3)` (what array arithmetic returns) are numbers; stop 36's checks took only
    Python ints and floats and refused them ("iterations must be a positive integer, got np.int32(7)").  The configs
    store them as Python numbers."""
    import numpy as np

    cfg = PDSMConfig(iterations=np.int64(100), tol=np.float32(1e-3), check_every=np.int32(10))
    assert (cfg.iterations, cfg.check_every) == (100, 10) and type(cfg.iterations) is int
    assert type(cfg.tol) is float and cfg.tol == pytest.approx(1e-3)
    pd = PDHGConfig(iterations=np.int32(7), primal_weight=np.float32(2.0), ruiz_iterations=np.int64(0))
    assert (pd.iterations, pd.primal_weight, pd.ruiz_iterations) == (7, 2.0, 0) and type(pd.primal_weight) is float
    assert LPConfig(feasibility_tolerance=np.float32(1e-7)).feasibility_tolerance == pytest.approx(1e-7)
    ball = RewardSpace.l2_ball(torch.ones(H, S, A, 2, dtype=torch.float64), np.float32(2.0))
    assert ball.radius == 2.0
    direct = RewardSpace(ball.shape, ball.lower, ball.upper, ball.features, np.float32(2.0))  # refused until stop 38
    tab = RewardSpace.tabular(np.int64(3), np.int32(4), np.int64(2))  # refused until stop 38 ("must be a positive
    assert tab.shape == (3, 4, 2) and all(type(n) is int for n in tab.shape)  # integer, got np.int64(3)")
    assert direct.radius == 2.0 and type(direct.radius) is float
    with pytest.raises(InputDataError, match="radius must be a positive finite number"):
        RewardSpace(ball.shape, ball.lower, ball.upper, ball.features, np.float64("nan"))
    with pytest.raises(InputDataError, match="iterations must be a positive integer"):
        PDSMConfig(iterations=np.float64(100.0))  # a float is not a count, in numpy as in Python
    with pytest.raises(InputDataError, match="at most 2\\*\\*63 - 1"):
        PDSMConfig(iterations=10 ** 30)


def test_float32_parameters_against_a_float64_set():
    """`torch.rand(k)` is float32; a float64 set evaluated it with "expected scalar type Float but found Double".  The
    values equal those of the float64 cast, and gradients reach the float32 tensor."""
    from robrel_torch.testing.random_problems import random_problem

    fs = random_problem(4, 2, 3, seed=0).feasible_set
    lin = FeasibleSet(RewardSpace.linear(torch.rand(3, 4, 2, 2, dtype=torch.float64)), [], [],
                      [PolicyComparison(_occ_of(3, 4, 2), _occ_of(3, 4, 2), 0.5)])
    for s in (fs, lin):
        th = torch.rand(s.space.dim, requires_grad=True)
        v = s.values(th)
        assert v.dtype == torch.float64
        torch.testing.assert_close(v, s.values(th.detach().double()), rtol=0, atol=0)
        v.sum().backward()
        assert th.grad is not None and th.grad.dtype == torch.float32
        assert bool(s.contains(th.detach().double())) == bool(s.contains(th.detach()))
    with pytest.raises(InputDataError, match="theta: expected shape"):
        fs.values(torch.rand(fs.space.dim + 1))
    with pytest.raises(InputDataError, match="theta: expected a tensor of numbers"):
        fs.values("0.5")
    with pytest.raises(InputDataError, match="tol must be a finite number >= 0"):
        fs.contains(torch.rand(fs.space.dim), tol=None)


def _occ_of(h, s, a):
    return torch.full((h, s, a), 1.0 / (s * a), dtype=torch.float64)


#: The model's helpers and the seeded generators of `robrel_torch.testing` (40 random wrong values each): a wrong
#: shape reached torch ("cannot unpack non-iterable NoneType object", "Trying to create tensor with negative
#: dimension -1"), labels of another length an `expand` ("The expanded size of the tensor (2) must match..."), a
#: string seed `manual_seed` ("expected a long, but got str").
HELPER_CASES = [
    ("shape must be (H, S, A)", lambda: trajectory_occupancy(torch.zeros(2, 3, dtype=torch.int64),
                                                             torch.zeros(2, 3, dtype=torch.int64), None)),
    ("trajectory: states: expected a tensor of numbers", lambda: trajectory_occupancy(None, None, (H, S, A))),
    ("state features: horizon must be a positive integer", lambda: state_features(torch.eye(S), [3], A)),
    ("stationary features: horizon must be a positive integer", lambda: stationary_features(torch.ones(S, A, 2), -1)),
    ("hoeffding_tolerance: confidence must be in (0, 1), got 'high'",
     lambda: hoeffding_tolerance(torch.tensor([0.7]), 10, confidence="high")),
    ("hoeffding_tolerance: clip must be in (0, 0.5)", lambda: hoeffding_tolerance(torch.tensor([0.7]), 10, clip=None)),
    ("label_band: labels must be one count, or one per item (2), got 3 values",
     lambda: label_band(torch.tensor([7, 6]), torch.tensor([10, 10, 10]))),
    ("random_problem: (H, S, A) must be (H, S, A), three positive integers", lambda: random_problem(-1, 2, 3)),
    ("random_problem: seed must be an integer in", lambda: random_problem(seed="0")),
    ("random_problem: features must be a positive integer", lambda: random_problem(features=0)),
    ("random_problem: slack must be a finite number", lambda: random_problem(slack=None)),
    ("generator must be a torch.Generator", lambda: random_mdp(3, 2, 2, generator=0)),
    ("random_policy: (H, S, A) must be (H, S, A)", lambda: random_policy(3, None, 2, generator=torch.Generator())),
    ("family_problem: (H, S, A) must be (H, S, A)", lambda: family_problem("random_experts", 10 ** 30, 2, 3)),
    ("family_problem: seed must be an integer in",
     lambda: family_problem("random_experts", 4, 2, 3, seed=torch.ones(2))),
    ("family must be one of", lambda: family_problem(3, 4, 2, 3)),
]


@wrong_argument_cases(HELPER_CASES)
def test_the_model_helpers_and_generators_name_a_wrong_argument(expected, build):
    assert_names_argument(expected, build)


def test_no_silent_truncation_of_a_count():
    """`int(2.5)` is 2: `PDSMConfig.from_options(iterations=2.5)` ran 2 iterations, `GymnasiumModel(env,
    horizon=2.5)` and `toy_text_mdp(env, 2.5)` built horizon 2, and `sampled_label_threshold(1.0, 2.5)` counted 2
    pairs, each without a word.  A count must be an integer."""
    from robrel_torch.training.sampled_labels import sampled_label_threshold

    for kw in ({"iterations": 2.5}, {"iterations": 2.5, "step_size": 0.1}, {"iterations": "7"}):
        with pytest.raises(InputDataError, match="iterations must be a positive integer"):
            PDSMConfig.from_options(**kw)
    assert PDSMConfig.from_options(iterations=7, step_size=0.1).iterations == 7
    with pytest.raises(InputDataError, match="pairs must be an integer >= 1, got 2.5"):
        sampled_label_threshold(1.0, 2.5)
    with pytest.raises(InputDataError, match="confidence must be in"):
        sampled_label_threshold(1.0, 3, confidence="0.9")
    assert sampled_label_threshold(1.0, 3) == pytest.approx(math.log(3 / 0.05 - 1.0))


def test_a_non_string_where_a_choice_is_expected():
    """`x not in ("min", "max")` with a NumPy array raised "The truth value of an array ... is ambiguous" (NumPy
    compares element-wise); `model/scalar_input.is_choice` tests the type first, and every choice goes through it."""
    import numpy as np

    from robrel_torch.model.scalar_input import check_choice, is_choice
    from robrel_torch.solvers.shared import check_senses
    from robrel_torch.solvers.slater import slater_solve
    from robrel_torch.testing.families import Family

    assert is_choice("max", ("min", "max")) and not is_choice(np.array(["max"]), ("min", "max"))
    assert not is_choice(torch.ones(2), ("min",)) and not is_choice(None, ("min",))
    fs = random_problem(3, 2, 2, seed=0).feasible_set
    for build, expected in [
        (lambda: check_choice(np.ones(3), "mode", ("a", "b")), "mode must be one of ('a', 'b')"),
        (lambda: check_senses([np.ones(3)]), "sense must be 'min' or 'max'"),
        (lambda: slater_solve(fs, np.ones(2)), "slater_solve: method must be one of"),
        (lambda: Family("f", "a family", expert=np.ones(2)), "family f: expert must be one of"),
    ]:
        assert_names_argument(expected, build)
