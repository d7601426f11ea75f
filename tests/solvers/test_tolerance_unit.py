"""The first-order solvers' tolerances are in units of `RewardSpace.tolerance_unit()` = `H * min(1, spread)`.

Before stop 38 the unit was `H` whatever the rewards' scale: for rewards in `[0, 1e-3]` the whole interval
`[m, M]` was narrower than `0.01 H`, and PDSM stopped after 50 iterations with `m` 18% off (PDHG after 64, `M` 7%
off).
Every constraint is positively homogeneous in the reward, so scaling the box and the thresholds by `L` scales the
feasible set and `m`, `M` by `L` exactly: the reference here is the exact LP of the unscaled problem, times `L`.
"""

import itertools

import pytest
import torch

from robrel_torch.auditing.pipeline import audit
from robrel_torch.model.feasible_set import FeasibleSet
from robrel_torch.model.rewards import RewardSpace
from robrel_torch.testing.random_problems import random_problem


def _scaled(problem, L):
    fs = problem.feasible_set
    H, S, A = fs.space.shape
    if fs.space.features is None:
        space = RewardSpace.tabular(H, S, A, upper=L)
    else:
        space = RewardSpace.linear(fs.space.features, lower=0.0, upper=L)
    t = fs.tensors.thresholds()
    return FeasibleSet.from_tensors(space, fs.tensors.with_thresholds(t * (L - 1)), fs.labels)


def test_spread_against_enumeration():
    g = torch.Generator().manual_seed(0)
    lower, upper = -torch.rand(2, 3, 2, generator=g, dtype=torch.float64), torch.rand(2, 3, 2, generator=g,
                                                                                        dtype=torch.float64)
    tab = RewardSpace.tabular(2, 3, 2, lower=lower, upper=upper)
    assert tab.spread() == pytest.approx(float((upper - lower).max()), abs=0)
    phi = torch.randn(2, 3, 2, 3, generator=g, dtype=torch.float64)
    box = RewardSpace.linear(phi, lower=torch.tensor([-1.0, 0.0, 0.5]), upper=torch.tensor([0.0, 2.0, 0.75]))
    vertices = torch.tensor(list(itertools.product(*zip(box.lower.tolist(), box.upper.tolist()))),
                            dtype=torch.float64)  # (8, 3): a linear function's extremes over a box are at vertices
    r = torch.einsum("hsak,vk->vhsa", phi, vertices)
    assert box.spread() == pytest.approx(float((r.amax(0) - r.amin(0)).max()), rel=1e-12)
    ball = RewardSpace.l2_ball(phi, 0.5)
    u = torch.randn(20000, 3, generator=g, dtype=torch.float64)
    on_sphere = 0.5 * u / u.norm(dim=-1, keepdim=True)
    rs = torch.einsum("hsak,vk->vhsa", phi, on_sphere)
    sampled = float((rs.amax(0) - rs.amin(0)).max())
    assert sampled <= ball.spread() * (1 + 1e-12) and sampled >= 0.99 * ball.spread()


def test_the_unit_is_h_for_rewards_of_range_one_or_more_and_shrinks_below():
    assert RewardSpace.tabular(4, 2, 2).tolerance_unit() == 4.0
    assert RewardSpace.tabular(4, 2, 2, lower=-1.0).tolerance_unit() == 4.0  # never looser than H
    assert RewardSpace.tabular(4, 2, 2, upper=1e-3).tolerance_unit() == pytest.approx(4e-3)
    assert RewardSpace.tabular(4, 2, 2, lower=0.5, upper=0.5).tolerance_unit() == 4.0  # a single point: H


@pytest.mark.parametrize("seed,features", [(1, None), (2, 3), (3, None)])
@pytest.mark.parametrize("method", ["pdsm", "pdhg"])
def test_bounds_of_rewards_scaled_down_keep_their_relative_accuracy(seed, features, method):
    problem = random_problem(5, 3, 4, seed=seed, features=features)
    H = problem.feasible_set.space.shape[0]
    exact = audit(problem.feasible_set, problem.d_pi1, problem.d_pi2, method="lp")
    L = 1e-3
    small = _scaled(problem, L)
    assert small.space.tolerance_unit() == pytest.approx(H * L * min(1.0, problem.feasible_set.space.spread()))
    for certify in (False, True):
        got = audit(small, problem.d_pi1, problem.d_pi2, method=method, certify=certify)
        # the old unit H let m be 0.31 L off here (the interval [m, M] is 3.5 L wide)
        assert abs(float(got.m) / L - float(exact.m)) <= 0.01 * H
        assert abs(float(got.M) / L - float(exact.M)) <= 0.01 * H
        if certify:
            ce = got.certificate
            assert float(ce.m_lower) <= float(exact.m) * L + 1e-12 and float(ce.M_upper) >= float(exact.M) * L - 1e-12
            assert float(ce.gap.max()) <= 0.01 * H * L  # certify_tol in the same unit
    lp_small = audit(small, problem.d_pi1, problem.d_pi2, method="lp")
    assert float(lp_small.m) == pytest.approx(float(exact.m) * L, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("L", [1e-3, 1e-5])
def test_the_slater_test_is_relative_to_the_scale(L):
    """The Slater test (``xi < SLATER_TOLERANCE * unit``: "no strictly feasible reward") was absolute, ``1e-6 H``:
    a set with slack 0.002 (its Slater slack 3.7e-3, about 1e-3 H) scaled by ``1e-3`` warned, its slack 3.7e-6 below
    4e-6.  The slack scales with the set; the test now does too."""
    import warnings

    from robrel_torch import SlaterWarning

    pr = random_problem(5, 3, 4, seed=1, slack=0.002)
    base = audit(pr.feasible_set, pr.d_pi1, pr.d_pi2, method="lp", feasibility="check")
    with warnings.catch_warnings():
        warnings.simplefilter("error", SlaterWarning)
        scaled = audit(_scaled(pr, L), pr.d_pi1, pr.d_pi2, method="lp", feasibility="check")
    assert float(scaled.slater_slack) == pytest.approx(L * float(base.slater_slack), rel=1e-6)
    thin = random_problem(5, 3, 4, seed=1, slack=0.0)  # the true reward on every constraint's boundary: still warns
    with pytest.warns(SlaterWarning, match="no strictly feasible reward"):
        audit(_scaled(thin, L), thin.d_pi1, thin.d_pi2, method="lp", feasibility="check")
