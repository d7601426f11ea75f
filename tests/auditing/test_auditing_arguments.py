"""Wrong arguments to the auditing helpers (the envelope, the grid reference, model selection, Slater points) are
`InputDataError`s naming the argument.

Found by calling each 40 times with one argument replaced by a random wrong value: each case below raised a bare
`AttributeError`, `TypeError`, `ValueError` or `RuntimeError` before, e.g. `differentiable_bounds(fs, 1, 2)` "'int'
object has no attribute 'shape'", `grid_bounds(fs, c, chunk=0)` "range() arg 3 must not be zero",
`compare_assertions(fs, c, ["as recorded"])` "'str' object has no attribute 'name'".  Stop 38 added the reward
deployment's helpers and the trajectory objective (`linf_worst_case_loss(theta, None, upper)` "unsupported operand
type(s) for -", `coordinate_objectives(fs)` "'FeasibleSet' object has no attribute 'shape'"), and a NumPy array given
where a choice is expected (`deploy_reward(fs, loss=np.ones(5))`: "The truth value of an array with more than one
element is ambiguous").
"""

import numpy as np
import torch

from robrel_torch.auditing.discretization import grid_bounds
from robrel_torch.auditing.envelope import differentiable_bounds
from robrel_torch.auditing.feasibility import check_feasibility
from robrel_torch.auditing.model_selection import (btl_comparisons, compare_assertions, default_assertions,
                                                   suboptimal_expert)
from robrel_torch.auditing.pipeline import audit
from robrel_torch.auditing.reward_deployment import coordinate_objectives, deploy_reward, linf_worst_case_loss
from robrel_torch.auditing.trajectory_preference import trajectory_objective
from robrel_torch.auditing.slater_point import slater_point
from robrel_torch.testing.random_problems import random_problem

from conftest import assert_names_argument, wrong_argument_cases

P = random_problem(4, 2, 3, seed=0, features=3)
FS, C = P.feasible_set, P.d_pi1 - P.d_pi2

CASES = [
    ("differentiable_bounds: feasible_set must be a FeasibleSet", lambda: differentiable_bounds(None, P.d_pi1, P.d_pi2)),
    ("d_pi1: expected a floating tensor", lambda: differentiable_bounds(FS, 1, P.d_pi2)),
    ("d_pi2: expected a floating tensor", lambda: differentiable_bounds(FS, P.d_pi1, P.d_pi2.long())),
    ("method must be one of", lambda: differentiable_bounds(FS, P.d_pi1, P.d_pi2, method=["lp"])),
    ("config: expected an LPConfig", lambda: differentiable_bounds(FS, P.d_pi1, P.d_pi2, config="lp")),
    ("grid_bounds: feasible_set must be a FeasibleSet", lambda: grid_bounds(C, C)),
    ("grid_bounds: step must be a positive finite number", lambda: grid_bounds(FS, C, step=None)),
    ("grid_bounds: tol must be a finite number >= 0", lambda: grid_bounds(FS, C, tol=torch.ones(2))),
    ("grid_bounds: chunk must be a positive integer", lambda: grid_bounds(FS, C, chunk=0)),
    ("grid_bounds: keep_points must be true or false", lambda: grid_bounds(FS, C, keep_points="no")),
    ("c: expected shape", lambda: grid_bounds(FS, torch.ones(3))),
    ("c: expected a tensor of numbers", lambda: grid_bounds(FS, {"c": 1})),
    ("compare_assertions: feasible_set must be a FeasibleSet", lambda: compare_assertions(None, C, [])),
    ("compare_assertions: assertions must be a list of Assertion",
     lambda: compare_assertions(FS, C, ["as recorded"])),
    ("compare_assertions: assertions must be a list of Assertion", lambda: compare_assertions(FS, C, 1.5)),
    ("method must be one of", lambda: compare_assertions(FS, C, default_assertions(FS), method=None)),
    ("c: expected shape", lambda: compare_assertions(FS, np.ones(5), default_assertions(FS))),
    ("default_assertions: feasible_set must be a FeasibleSet", lambda: default_assertions(C)),
    ("default_assertions: suboptimal must be a list of numbers", lambda: default_assertions(FS, suboptimal=0.1)),
    ("suboptimal_expert: t: expected a number", lambda: suboptimal_expert("0.1")),
    ("btl_comparisons: probability must be in (0.5, 1)", lambda: btl_comparisons(None)),
    ("btl_comparisons: probability must be in (0.5, 1)", lambda: btl_comparisons(torch.ones(2))),
    ("btl_comparisons: temperature must be a positive finite number", lambda: btl_comparisons(0.7, "1")),
    ("slater point: feasible_set must be a FeasibleSet", lambda: slater_point(C)),
    ("slater point: method must be one of", lambda: slater_point(FS, ["lp"])),
    ("slater point: previous must be a SlaterPoint", lambda: slater_point(FS, previous=torch.ones(2))),
    ("slater point: floor must be a finite number", lambda: slater_point(FS, floor=None)),
    # a NumPy array where a choice is expected raised "The truth value of an array ... is ambiguous"
    ("loss must be one of", lambda: deploy_reward(FS, loss=np.ones(5))),
    ("method must be one of", lambda: deploy_reward(FS, method=np.ones(2))),
    ("feasibility must be one of", lambda: deploy_reward(FS, method="lp", feasibility=np.ones(5))),
    ("feasibility must be one of", lambda: check_feasibility(FS, torch.ones(2))),
    ("method must be one of", lambda: audit(FS, P.d_pi1, P.d_pi2, method=np.ones(3))),
    ("linf_worst_case_loss: lower: expected a tensor of numbers", lambda: linf_worst_case_loss(torch.ones(3), None,
                                                                                                torch.ones(3))),
    ("linf_worst_case_loss: theta: expected real numbers", lambda: linf_worst_case_loss(torch.ones(3).bool(),
                                                                                         torch.zeros(3),
                                                                                         torch.ones(3))),
    ("must broadcast to (..., k)", lambda: linf_worst_case_loss(torch.ones(3), torch.zeros(5), torch.ones(3))),
    ("must broadcast to (..., k), k >= 1", lambda: linf_worst_case_loss(torch.ones(0), torch.zeros(0),
                                                                         torch.ones(0))),
    ("coordinate_objectives: space must be a RewardSpace", lambda: coordinate_objectives(FS)),
    ("trajectory_objective: feasible_set must be a FeasibleSet",
     lambda: trajectory_objective(None, P.d_pi1, P.d_pi2)),
]


@wrong_argument_cases(CASES)
def test_a_wrong_argument_is_an_input_data_error_naming_it(expected, build):
    assert_names_argument(expected, build)


def test_the_right_arguments_still_run():
    """NumPy numbers pass; `c` may be a NumPy array, as the bounds of the same `c` as a tensor."""
    g = grid_bounds(FS, C.numpy(), step=np.float64(0.25), chunk=np.int64(4096))
    g2 = grid_bounds(FS, C, step=0.25)
    assert (g.m, g.M) == (g2.m, g2.M)
    assert btl_comparisons(np.float32(0.75)).name.startswith("BTL comparisons, P >= 0.75")
    assert len(default_assertions(FS, suboptimal=[np.float64(0.1)])) >= 2
