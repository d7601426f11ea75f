import pytest
import torch

from robrel_torch import InputDataError, RewardSpace, state_features, stationary_features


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
