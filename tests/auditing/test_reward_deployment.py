"""Deploying a reward (auditing/reward_deployment.py): the L_inf Chebyshev centre against closed forms (the paper's
tetrahedron), vertex enumeration, an independent scipy LP, the exact LP per coordinate, PDSM, batches, certificates."""

import itertools

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from robrel_torch import (
    FeasibleSet,
    InputDataError,
    LinearFeedback,
    PDSMConfig,
    RewardSpace,
    TrajectoryComparisons,
)
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.solvers.pdhg import PDHGConfig
from robrel_torch.auditing.reward_deployment import (DEPLOYMENT_PDSM_TOL, coordinate_objectives, deploy_reward,
                                                     linf_worst_case_loss)
from robrel_torch.testing import random_problem

#: the paper's appendix C example: conv{(1,1,1), (-1,1,1), (1,-1,1), (1,1,-1)} = [-1, 1]^3 with x + y + z >= 1
VERTICES = torch.tensor([[1.0, 1, 1], [-1, 1, 1], [1, -1, 1], [1, 1, -1]], dtype=torch.float64)


def tetrahedron() -> FeasibleSet:
    space = RewardSpace.tabular(1, 1, 3, lower=-1.0, upper=1.0)
    return FeasibleSet(space, linear_feedback=LinearFeedback(torch.tensor([[-1.0, -1.0, -1.0]]), torch.tensor([-1.0])))


@pytest.mark.parametrize("method", ["lp", "pdsm"])
def test_the_papers_example_has_its_centre_outside_the_feasible_set(method):
    fs = tetrahedron()
    assert bool(fs.contains(VERTICES).all())
    g = torch.Generator().manual_seed(0)
    xs = torch.rand(50, 3, generator=g, dtype=torch.float64) * 4 - 2
    dep = deploy_reward(fs, rewards=[torch.zeros(3), VERTICES[0]], method=method)
    tol = 1e-9 if method == "lp" else 2e-3
    assert torch.allclose(dep.lower, -torch.ones(3, dtype=torch.float64), atol=tol)
    assert torch.allclose(dep.upper, torch.ones(3, dtype=torch.float64), atol=tol)
    assert torch.allclose(dep.center, torch.zeros(3, dtype=torch.float64), atol=tol)
    assert float(dep.radius) == pytest.approx(1.0, abs=tol) and float(dep.diameter) == pytest.approx(2.0, abs=2 * tol)
    assert not bool(dep.center_in_feasible_set) and not bool(fs.contains(dep.center))  # 0 + 0 + 0 < 1
    # brute force: a convex function (the L_inf distance to x) is maximised over the polytope at a vertex
    brute = (xs[:, None, :] - VERTICES[None]).abs().amax(-1).amax(-1)
    assert torch.allclose(dep.worst_case_loss(xs), brute, atol=2 * tol)
    center_loss, vertex_loss = (r.worst_case_loss for r in dep.reward_estimates)
    assert float(center_loss) == pytest.approx(1.0, abs=tol) and float(vertex_loss) == pytest.approx(2.0, abs=tol)
    assert [bool(r.in_feasible_set) for r in dep.reward_estimates] == [False, True]
    # every feasible reward (convex combinations of the vertices) does worse than the outside centre
    w = torch.rand(200, 4, generator=g, dtype=torch.float64)
    inside = (w / w.sum(-1, keepdim=True)) @ VERTICES
    assert bool((dep.worst_case_loss(inside) >= 1.0 + 0.05).all())


def _scipy_ranges(fs: FeasibleSet) -> tuple[np.ndarray, np.ndarray]:
    """min and max of each theta_i by scipy on the explicit rows (an LP built independently of robrel's)."""
    rows, rhs = fs.comparison_rows()
    bounds = list(zip(fs.space.lower.tolist(), fs.space.upper.tolist()))
    k = fs.space.dim
    lo, hi = np.zeros(k), np.zeros(k)
    for i in range(k):
        e = np.eye(k)[i]
        lo[i] = linprog(e, A_ub=rows.numpy(), b_ub=rhs.numpy(), bounds=bounds, method="highs").fun
        hi[i] = -linprog(-e, A_ub=rows.numpy(), b_ub=rhs.numpy(), bounds=bounds, method="highs").fun
    return lo, hi


@pytest.mark.parametrize("features", [None, 3])
def test_ranges_match_an_independent_lp_without_demonstrations(features):
    pr = random_problem(3, 2, 2, seed=4, demonstrations=0, trajectory_comparisons=6, policy_comparisons=2,
                        features=features)
    fs = pr.feasible_set
    dep = deploy_reward(fs, rewards=[pr.theta_star], method="lp")
    lo, hi = _scipy_ranges(fs)
    assert np.allclose(dep.lower.numpy(), lo, atol=1e-8) and np.allclose(dep.upper.numpy(), hi, atol=1e-8)
    assert bool(dep.reward_estimates[0].in_feasible_set)  # the target lies in the feasible set ...
    assert float(dep.reward_estimates[0].worst_case_loss) >= float(dep.radius) - 1e-12  # ... so costs >= the radius


@pytest.mark.parametrize("features", [None, 3])
def test_with_demonstrations_the_ranges_are_the_exact_lps_and_the_extremes_attain_the_loss(features):
    pr = random_problem(3, 2, 3, seed=7, features=features)
    fs = pr.feasible_set
    k = fs.space.dim
    dep = deploy_reward(fs, method="lp")
    C = coordinate_objectives(fs.space)
    assert torch.allclose(fs.space.pullback(C), torch.eye(k, dtype=torch.float64), atol=1e-10)
    extremes = []
    for i in range(k):
        lo, hi = lp_bound(fs, C[i], "min"), lp_bound(fs, C[i], "max")
        assert float(dep.lower[i]) == pytest.approx(float(lo.value), abs=1e-9)
        assert float(dep.upper[i]) == pytest.approx(float(hi.value), abs=1e-9)
        extremes += [lo.theta, hi.theta]
    extremes = torch.stack(extremes)
    assert bool(fs.contains(extremes).all())
    g = torch.Generator().manual_seed(1)
    xs = fs.space.lower + (fs.space.upper - fs.space.lower) * torch.rand(30, k, generator=g, dtype=torch.float64)
    # the formula max_i max(x_i - lower_i, upper_i - x_i) is attained by the 2k extreme (feasible) rewards
    brute = (xs[:, None, :] - extremes[None]).abs().amax(-1).amax(-1)
    assert torch.allclose(dep.worst_case_loss(xs), brute, atol=1e-8)
    assert torch.allclose(dep.worst_case_loss(dep.center), dep.radius, atol=1e-12)
    assert float(dep.diameter) == pytest.approx(2 * float(dep.radius), abs=1e-12)
    assert bool((dep.worst_case_loss(xs) >= dep.radius - 1e-12).all())


def test_pdsm_batch_and_certificate_agree_with_the_lp():
    pr = random_problem(3, 2, 3, seed=11, features=3)
    sets = [pr.feasible_set, pr.feasible_set.select(torch.arange(pr.feasible_set.n_constraints) != 1)]
    batch = FeasibleSet.stack(sets)
    dep = deploy_reward(batch, rewards=[pr.theta_star], method="pdsm",
                        config=PDSMConfig(warn=False, tol=DEPLOYMENT_PDSM_TOL), certify=True)
    assert dep.center.shape == (2, 3) and dep.radius.shape == (2,) and dep.lower.shape == (2, 3)
    cert = dep.certificate
    for b, fs in enumerate(sets):
        one = deploy_reward(fs, rewards=[pr.theta_star], method="lp")
        # 6e-3 = 2e-3 H: at deploy_reward's own tolerance (5e-4 H) the ranges end within 6.6e-4 here; at PDSM's
        # default 2e-3 H they end 2.3e-2 away (its rule bounds the violation and the gap, not a bound's error)
        assert torch.allclose(dep.lower[b], one.lower, atol=6e-3) and torch.allclose(dep.upper[b], one.upper, atol=6e-3)
        # certified intervals contain the exact ranges; the certified loss bounds the exact one from above
        assert bool((cert.m_lower[b] <= one.lower + 1e-9).all()) and bool((cert.M_upper[b] >= one.upper - 1e-9).all())
        # and the ranges reported lie in them (Certificate.clamp)
        assert bool(((cert.m_lower[b] <= dep.lower[b]) & (dep.lower[b] <= cert.m_upper[b])).all())
        assert bool(((cert.M_lower[b] <= dep.upper[b]) & (dep.upper[b] <= cert.M_upper[b])).all())
        exact = float(one.reward_estimates[0].worst_case_loss)
        got = float(dep.reward_estimates[0].worst_case_loss[b])
        assert got >= exact - 1e-9
        assert got == pytest.approx(float(linf_worst_case_loss(pr.theta_star, cert.m_lower[b], cert.M_upper[b])),
                                    abs=1e-12)
        assert float(dep.certified_radius[b]) >= float(one.radius) - 1e-9


@pytest.mark.parametrize("method,seed,config", [("pdsm", 4, PDSMConfig(warn=False)), ("pdhg", 3, PDHGConfig())])
def test_first_order_deployment_stays_within_001H_on_a_tight_feature_set(method, seed, config):
    """Unit objectives in a tight feature set magnify a small violation: at the solver's default config this
    problem's ranges end 0.011-0.015 H from the LP's, past the 0.01 H accuracy; ``deploy_reward`` without a config
    tightens the stopping rule (``deployment_config``) and stays within it.  (Seeds 3 and 1 until stop 38: their
    features' spread is 0.76 and 0.72, and the tolerance unit ``H * min(1, spread)`` brought their default-config
    errors inside 0.01 H.)"""
    H = 6
    pr = random_problem(10, 3, H, seed=seed, demonstrations=1, trajectory_comparisons=60, policy_comparisons=2,
                        features=8, slack=0.02)
    fs = pr.feasible_set
    exact = deploy_reward(fs, method="lp")

    def error(dep):
        return float(torch.maximum((dep.lower - exact.lower).abs(), (dep.upper - exact.upper).abs()).max())

    assert error(deploy_reward(fs, method=method, config=config)) > 0.01 * H
    dep = deploy_reward(fs, method=method)
    assert dep.lower_result.method == method and error(dep) <= 0.01 * H


def test_bad_inputs_are_clear_errors():
    fs = tetrahedron()
    with pytest.raises(InputDataError, match=r"loss must be one of \('linf',\), got 'l2'"):
        deploy_reward(fs, loss="l2")
    with pytest.raises(InputDataError, match=r"rewards\[0\]: expected shape"):
        deploy_reward(FeasibleSet.stack([fs, fs]), rewards=[torch.zeros(3, 3)], method="lp")
    phi = torch.zeros(1, 2, 1, 3, dtype=torch.float64)
    phi[0, 0, 0] = 1.0  # one state has features (1, 1, 1), the other (0, 0, 0): rank 1 < 3
    space = RewardSpace.linear(phi, lower=-1.0, upper=1.0)
    tc = TrajectoryComparisons(torch.tensor([[0]]), torch.tensor([[0]]), torch.tensor([[1]]), torch.tensor([[0]]),
                               torch.tensor([-1.0]))
    with pytest.raises(InputDataError, match=r"features are linearly dependent \(rank 1\): the weight theta\[0\]"):
        deploy_reward(FeasibleSet(space, trajectory_comparisons=tc), method="lp")
    phi = torch.tensor([[1.0, 1.0], [1.0, 1.0 + 1e-10]], dtype=torch.float64).reshape(1, 2, 1, 2)  # rank 2, barely
    tc1 = TrajectoryComparisons(torch.tensor([[0]]), torch.tensor([[0]]), torch.tensor([[1]]), torch.tensor([[0]]),
                                torch.tensor([0.0]))
    near = FeasibleSet(RewardSpace.linear(phi, lower=-1.0, upper=1.0), trajectory_comparisons=tc1)
    with pytest.raises(InputDataError, match=r"2 features are nearly linearly dependent \(condition number 4e\+10\)"):
        deploy_reward(near, method="lp")  # it had said "linearly dependent (rank 2)" of two features


def test_a_float32_feature_set_is_deployed():
    """The coordinate objectives are computed in float64: in a float32 space's own dtype the rounding of
    ``Phi^T pinv(Phi^T)`` (about 3e-7) exceeded ``RANK_TOLERANCE`` and every float32 feature set was refused as
    "linearly dependent (rank 3)" of 3 features."""
    pr = random_problem(2, 2, 2, seed=416615, demonstrations=0, trajectory_comparisons=1, policy_comparisons=0,
                        slack=0.5, features=3)
    exact = deploy_reward(pr.feasible_set, method="lp")
    got = deploy_reward(pr.feasible_set.to(dtype=torch.float32), method="lp")
    # float32 data: the rounding of the features, thresholds and objectives
    assert torch.allclose(got.lower, exact.lower, atol=1e-5) and torch.allclose(got.upper, exact.upper, atol=1e-5)


def test_worst_case_loss_is_the_maximum_over_a_grid_of_the_feasible_set():
    """A 2-parameter feasible set checked on a fine grid: the formula equals the grid maximum up to the grid step."""
    space = RewardSpace.tabular(1, 1, 2, lower=0.0, upper=1.0)
    lf = LinearFeedback(torch.tensor([[1.0, 1.0], [-1.0, 2.0]]), torch.tensor([1.2, 0.5]))
    fs = FeasibleSet(space, linear_feedback=lf)
    dep = deploy_reward(fs, method="lp")
    step = 1e-3
    axis = torch.arange(0, 1 + step / 2, step, dtype=torch.float64)
    grid = torch.cartesian_prod(axis, axis)
    pts = grid[fs.contains(grid, tol=0.0)]
    assert torch.allclose(dep.lower, pts.amin(0), atol=step) and torch.allclose(dep.upper, pts.amax(0), atol=step)
    for x in itertools.product((0.0, 0.3, 0.9), repeat=2):
        x = torch.tensor(x, dtype=torch.float64)
        brute = float((x - pts).abs().amax(-1).amax())
        assert float(dep.worst_case_loss(x)) == pytest.approx(brute, abs=2 * step)
