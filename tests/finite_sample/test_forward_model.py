"""Forward models: the tabular simulator's law, the Gymnasium adapter and its absorbing state."""

import subprocess
import sys

import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.finite_sample.estimation import empirical_occupancy, transition_counts
from robrel_torch.finite_sample.exploration import rf_express
from robrel_torch.finite_sample.forward_model import ForwardModel, TabularSimulator, collect
from robrel_torch.testing import random_mdp, random_policy


def test_core_does_not_import_gymnasium():
    code = ("import sys, robrel_torch, robrel_torch.finite_sample.forward_model, robrel_torch.finite_sample.from_data, robrel_torch.finite_sample.exploration; "
            "assert 'gymnasium' not in sys.modules, 'gymnasium imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_simulator_samples_the_mdp():
    g = torch.Generator().manual_seed(0)
    mdp = random_mdp(3, 2, 3, generator=g)
    pol = random_policy(3, 2, 3, generator=g)
    sim = TabularSimulator(mdp)
    assert isinstance(sim, ForwardModel)
    n = 20000
    vec = sim.rollouts(pol, n, generator=g)
    occ = empirical_occupancy(vec, shape=mdp.shape).occupancy
    exact = mdp.occupancy(pol)
    assert (occ - exact).abs().max() < 4 * (0.25 / n) ** 0.5
    # the step-by-step path (collect) has the same law
    one = collect(sim, pol, 4000, generator=g)
    occ1 = empirical_occupancy(one, shape=mdp.shape).occupancy
    assert (occ1 - exact).abs().max() < 4 * (0.25 / 4000) ** 0.5
    # final states follow p_{H-1}
    c = transition_counts(vec, shape=mdp.shape)[-1].double()
    visited = c.sum(-1) > 2000
    p_hat = c[visited] / c[visited].sum(-1, keepdim=True)
    assert (p_hat - mdp.transitions[-1][visited]).abs().max() < 0.05


def test_simulator_is_seeded_and_episodes_have_H_steps():
    sim = TabularSimulator(random_mdp(3, 2, 2, generator=torch.Generator().manual_seed(1)))
    a = [sim.reset(seed=5), sim.step(0), sim.step(1)]
    b = [sim.reset(seed=5), sim.step(0), sim.step(1)]
    assert a == b
    with pytest.raises(InputDataError, match="already has H=2 steps"):
        sim.step(0)
    sim.reset(seed=0)
    with pytest.raises(InputDataError, match="action 7 is outside"):
        sim.step(7)


try:
    import gymnasium as gym
except ImportError:  # the optional extra is absent: the adapter tests below are skipped
    gym = None
from robrel_torch.finite_sample.forward_model import GymnasiumModel  # noqa: E402

needs_gym = pytest.mark.skipif(gym is None, reason="gymnasium is not installed (optional extra robrel_torch[gym])")


class Corridor(gym.Env if gym is not None else object):
    """States 0..3 (start 0); action 1 moves right, action 0 stays; reaching 3 terminates."""

    def __init__(self, start: int = 0, bad_obs: int | None = None):
        self.observation_space = gym.spaces.Discrete(4, start=start)
        self.action_space = gym.spaces.Discrete(2)
        self.offset = start
        self.bad_obs = bad_obs
        self.s = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = 0
        return self.s + self.offset, {}

    def step(self, action):
        if self.bad_obs is not None:
            return self.bad_obs, 0.0, False, False, {}
        slip = self.np_random.random() < 0.1
        if action == 1 and not slip:
            self.s = min(self.s + 1, 3)
        return self.s + self.offset, 0.0, self.s == 3, False, {}


@needs_gym
def test_gymnasium_adapter_absorbing_state():
    model = GymnasiumModel(Corridor(start=10), horizon=6)
    assert (model.n_states, model.n_actions, model.horizon, model.absorbing_index) == (5, 2, 6, 4)
    right = torch.ones(6, 5, dtype=torch.int64)
    data = collect(model, right, 50, generator=torch.Generator().manual_seed(0))
    assert data.states.shape == (50, 6)  # every episode exactly H steps
    for states, final in zip(data.states.tolist(), data.final_states.tolist()):
        path = states + [final]
        if 3 in path:
            k = path.index(3)
            assert all(s == 4 for s in path[k + 1:])  # after the terminal observation: absorbing
        assert 4 not in path[: (path.index(3) + 1) if 3 in path else None]
    # RF-Express on the adapter: seeded, and the absorbing state loops to itself
    a = rf_express(model, episodes=80, seed=3, progress=False)
    b = rf_express(model, episodes=80, seed=3, progress=False)
    assert torch.equal(a.data.states, b.data.states)
    vis = a.visits[:, 4] > 0
    assert vis.any() and torch.all(a.transitions[:, 4][vis][..., 4] == 1.0)


@needs_gym
def test_gymnasium_no_absorbing_state_raises_on_short_episode():
    model = GymnasiumModel(Corridor(), horizon=6, absorbing_state=False)
    assert model.n_states == 4
    with pytest.raises(InputDataError, match="ended after 3 steps, shorter than the horizon H=6"):
        collect(model, torch.ones(6, 4, dtype=torch.int64), 5, generator=torch.Generator().manual_seed(0))


@needs_gym
def test_gymnasium_bad_spaces_and_observations():
    env = Corridor()
    env.observation_space = gym.spaces.Box(0.0, 1.0, (2,))
    with pytest.raises(InputDataError, match="observation space .* Box.*only gymnasium.spaces.Discrete"):
        GymnasiumModel(env, horizon=3)
    env = Corridor()
    env.action_space = gym.spaces.MultiDiscrete([2, 2])
    with pytest.raises(InputDataError, match="action space"):
        GymnasiumModel(env, horizon=3)
    model = GymnasiumModel(Corridor(bad_obs=17), horizon=3)
    model.reset(seed=0)
    with pytest.raises(InputDataError, match="observation 17, outside the observation space"):
        model.step(1)
    with pytest.raises(InputDataError, match="GymnasiumModel: horizon must be a positive integer, got 0"):
        GymnasiumModel(Corridor(), horizon=0)
    # wrong types: int("x") and bool("no") had passed or raised bare errors
    with pytest.raises(InputDataError, match="GymnasiumModel: horizon must be a positive integer, got 'x'"):
        GymnasiumModel(Corridor(), horizon="x")
    with pytest.raises(InputDataError, match="GymnasiumModel: absorbing_state must be true or false"):
        GymnasiumModel(Corridor(), horizon=3, absorbing_state="no")
    with pytest.raises(InputDataError, match="GymnasiumModel: terminal must be one of"):
        GymnasiumModel(Corridor(), horizon=3, terminal=["visit"])
