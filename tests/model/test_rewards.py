import pytest
import torch

from robrel_torch import InputDataError, RewardSpace
from robrel_torch.model.rewards import MAX_REWARD, state_features, stationary_features


def test_linear_reward_and_pullback_are_adjoint():
    g = torch.Generator().manual_seed(0)
    phi = torch.rand(3, 4, 2, 5, generator=g, dtype=torch.float64)
    space = RewardSpace.linear(phi, lower=-1, upper=2)
    theta = torch.rand(7, 5, generator=g, dtype=torch.float64)
    c = torch.rand(7, 3, 4, 2, generator=g, dtype=torch.float64)
    lhs = (c * space.reward(theta)).sum((-3, -2, -1))
    rhs = (space.pullback(c) * theta).sum(-1)
    assert torch.allclose(lhs, rhs, atol=1e-12)
    # an explicit loop
    r0 = sum(phi[..., j] * theta[0, j] for j in range(5))
    assert torch.allclose(space.reward(theta[0]), r0)


def test_tabular_space_is_a_reshape_and_projection_is_a_clamp():
    space = RewardSpace.tabular(2, 3, 2, lower=0.0, upper=1.0)
    theta = torch.linspace(-1, 2, 12, dtype=torch.float64)
    assert torch.equal(space.reward(theta), theta.reshape(2, 3, 2))
    assert torch.equal(space.project(theta), theta.clamp(0, 1))
    assert space.dim == 12


def test_feature_helpers_broadcast():
    phi = torch.eye(3, dtype=torch.float64)
    f = state_features(phi, 4, 2)
    assert f.shape == (4, 3, 2, 3) and torch.equal(f[2, 1, 1], phi[1])
    f2 = stationary_features(torch.rand(3, 2, 5, dtype=torch.float64), 4)
    assert f2.shape == (4, 3, 2, 5) and torch.equal(f2[0], f2[3])


def test_parameters_of_recovers_theta():
    phi = state_features(torch.eye(3, dtype=torch.float64), 2, 2)
    space = RewardSpace.linear(phi)
    theta = torch.tensor([0.2, 0.5, 0.9], dtype=torch.float64)
    assert torch.allclose(space.parameters_of(space.reward(theta)), theta)
    with pytest.raises(InputDataError, match="not representable"):
        bad = space.reward(theta).clone()
        bad[0, 0, 0] += 1
        space.parameters_of(bad)


def test_bad_bounds():
    with pytest.raises(InputDataError, match="lower > upper at entry 1"):
        RewardSpace.linear(torch.ones(1, 1, 1, 2, dtype=torch.float64), lower=[0, 2], upper=[1, 1])
    with pytest.raises(InputDataError, match="not finite"):
        RewardSpace.tabular(1, 1, 1, upper=float("inf"))


def test_rewards_beyond_max_reward_are_refused_and_the_limit_itself_is_not():
    """At a box of [0, 1e300] PDHG returned m = M = 0 and PDSM a non-finite iterate; HiGHS failed from 1e15 on."""
    assert RewardSpace.tabular(1, 1, 2, lower=-MAX_REWARD, upper=MAX_REWARD).reach() == MAX_REWARD
    with pytest.raises(InputDataError, match=r"rewards reach 1\.5e\+12 in magnitude, beyond 1e\+12"):
        RewardSpace.tabular(1, 1, 2, upper=1.5e12)
    phi = torch.tensor([[[[2.0, -3.0]]]], dtype=torch.float64)  # one (h, s, a): |r| <= 2 |theta_0| + 3 |theta_1|
    assert RewardSpace.linear(phi, lower=[-1.0, 0.0], upper=[0.5, 2.0]).reach() == 8.0
    with pytest.raises(InputDataError, match="rewards reach 5e\\+12"):
        RewardSpace.linear(phi, lower=0.0, upper=1e12)
    assert RewardSpace.l2_ball(phi, radius=2.0).reach() == pytest.approx(2.0 * 13 ** 0.5, rel=1e-15)
    with pytest.raises(InputDataError, match="beyond 1e\\+12"):
        RewardSpace.l2_ball(phi, radius=1e12)


def test_l2_ball_projection_support_and_membership_against_sampling():
    """The ball's projection, support function and minimiser against their definitions, by sampling the sphere."""
    import pytest as _pytest

    from robrel_torch.errors import InputDataError as _Err

    space = RewardSpace.parameters(3, radius=2.0)
    assert space.kind == "ball" and float(space.diameter()) == 4.0
    g = torch.Generator().manual_seed(0)
    pts = torch.randn(20000, 3, generator=g, dtype=torch.float64)
    sphere = 2.0 * pts / pts.norm(dim=-1, keepdim=True)
    for v in torch.randn(5, 3, generator=g, dtype=torch.float64):
        sampled = float((sphere @ v).min())
        assert float(space.min_linear(v)) <= sampled + 1e-12
        assert float(space.min_linear(v)) == _pytest.approx(sampled, rel=1e-2)
        assert float(space.minimizer(v) @ v) == _pytest.approx(float(space.min_linear(v)), abs=1e-12)
        far = 5 * v
        proj = space.project(far)
        assert float(proj.norm()) == _pytest.approx(2.0) and float((sphere - far).norm(dim=-1).min()) >= \
            float((proj - far).norm()) - 1e-12
    inside = torch.tensor([0.5, -0.5, 1.0], dtype=torch.float64)
    assert torch.equal(space.project(inside), inside) and bool(space.contains(inside))
    assert not bool(space.contains(torch.tensor([2.0, 0.1, 0.0], dtype=torch.float64)))
    with _pytest.raises(_Err, match="radius must be a positive"):
        RewardSpace.parameters(3, radius=-1.0)
    with _pytest.raises(_Err, match="L2 ball"):
        space.require_box("the LP backend")
    box = RewardSpace.parameters(2, lower=-1.0, upper=3.0)
    assert float(box.min_linear(torch.tensor([1.0, -2.0], dtype=torch.float64))) == -1.0 - 6.0


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.int64, torch.complex64])
def test_a_reward_space_is_float32_or_float64(dtype):
    """float16 and bfloat16 sets failed inside scipy.sparse or the LP ("Got unsupported ScalarType BFloat16"), an
    integer one in torch.finfo, a complex one in a comparison: every solver, for every such set."""
    from robrel_torch.testing import random_problem

    with pytest.raises(InputDataError, match=f"reward space: dtype must be torch.float32 or torch.float64, got {dtype}"):
        random_problem(4, 2, 3, seed=3).feasible_set.to(dtype=dtype)
    if dtype.is_floating_point:
        with pytest.raises(InputDataError, match="dtype must be torch.float32 or torch.float64"):
            RewardSpace.tabular(2, 2, 2, dtype=dtype)
    assert RewardSpace.tabular(2, 2, 2, dtype=torch.float32).dtype == torch.float32


@pytest.mark.parametrize("kind", ["tabular", "features", "ball"])
def test_contains_draws_the_line_at_its_tolerance_on_every_side(kind):
    """``contains(theta)`` (default ``tol=1e-6``): an entry 2e-6 past a bound (above the upper, below the lower; past
    the radius for a ball) is out, 5e-7 past it is in, whichever entry and side; a given ``tol`` moves the line."""
    phi = torch.rand(2, 2, 2, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    space = {"tabular": RewardSpace.tabular(2, 2, 2, lower=-0.5, upper=2.0),
             "features": RewardSpace.linear(phi, lower=torch.tensor([0.0, -1.0, 0.5]), upper=torch.tensor([1.0, 0.0, 3.0])),
             "ball": RewardSpace.l2_ball(phi, radius=2.0)}[kind]
    center = space.center()
    if kind == "ball":
        unit = torch.zeros(space.dim, dtype=torch.float64)
        unit[1] = 1.0
        for past, inside in ((2e-6, False), (5e-7, True)):
            assert bool(space.contains((2.0 + past) * unit)) is inside
            assert bool(space.contains((2.0 + past) * unit, tol=1e-5))
        return
    for j in range(space.dim):
        for bound, sign in ((space.upper, 1.0), (space.lower, -1.0)):
            for past, inside in ((2e-6, False), (5e-7, True)):
                theta = center.clone()
                theta[j] = bound[j] + sign * past
                assert bool(space.contains(theta)) is inside, (j, sign, past)
                assert bool(space.contains(theta, tol=1e-5))
