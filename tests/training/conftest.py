"""Real environments and imitation's own rollouts, shared by the imitation tests (skipped without the extra)."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from robrel_torch.model.mdp import TabularMDP

#: FrozenLake's behaviour policy: mostly down and right, so that some episodes reach the goal.
FROZEN_LAKE_POLICY = np.array([0.1, 0.4, 0.4, 0.1])  # left, down, right, up


def _imitation():
    pytest.importorskip("imitation", reason="the optional 'imitation' extra is not installed")
    from imitation.data import rollout
    from imitation.util.util import make_vec_env

    return rollout, make_vec_env


@pytest.fixture(scope="session")
def frozen_lake():
    """Deterministic FrozenLake-v1 with a TimeLimit of H = 8: the reference model and reward (17 states, the last
    absorbing), and 150 episodes from imitation's ``generate_trajectories`` (short ones end in a hole or the goal)."""
    rollout, make_vec_env = _imitation()
    import gymnasium as gym

    from robrel_torch.finite_sample.forward_model import toy_text_mdp

    H = 8
    env = gym.make("FrozenLake-v1", is_slippery=False, max_episode_steps=H)
    mdp, reward = toy_text_mdp(env, H)
    rng = np.random.default_rng(0)
    venv = make_vec_env("FrozenLake-v1", rng=rng, n_envs=1, max_episode_steps=H,
                        env_make_kwargs={"is_slippery": False})

    def policy(obs, state, starts):
        return rng.choice(4, size=len(obs), p=FROZEN_LAKE_POLICY), None

    trajs = rollout.generate_trajectories(policy, venv, rollout.make_min_episodes(150), rng=rng)
    pi = torch.as_tensor(FROZEN_LAKE_POLICY, dtype=torch.float64).expand(H, mdp.S, 4).contiguous()
    return SimpleNamespace(H=H, S=mdp.S, A=mdp.A, env=env, venv=venv, mdp=mdp, reward=reward, trajectories=trajs,
                           policy=pi, terminal_cells=(5, 7, 11, 12, 15))


@pytest.fixture(scope="session")
def seals_random():
    """seals Random-v0: 16 states seen as 5-dim vectors (its observation_matrix), 3 actions, H = 20, reward
    ``r(s)`` of the current state; 30 episodes of imitation's random rollouts."""
    rollout, make_vec_env = _imitation()
    pytest.importorskip("seals")
    import gymnasium as gym

    env = gym.make("seals/Random-v0")
    u = env.unwrapped
    S, A, H = u.state_dim, u.action_dim, u.horizon
    p = torch.as_tensor(u.transition_matrix, dtype=torch.float64)
    p = p / p.sum(-1, keepdim=True)  # float32 rows, renormalised in float64
    mu = torch.as_tensor(u.initial_state_dist, dtype=torch.float64)
    mdp = TabularMDP(p.expand(H, S, A, S).contiguous(), mu / mu.sum())
    reward = torch.as_tensor(u.reward_matrix, dtype=torch.float64)[None, :, None].expand(H, S, A).contiguous()
    rng = np.random.default_rng(1)
    venv = make_vec_env("seals/Random-v0", rng=rng, n_envs=1)
    trajs = rollout.generate_trajectories(None, venv, rollout.make_min_episodes(30), rng=rng)
    return SimpleNamespace(H=H, S=S, A=A, env=env, venv=venv, mdp=mdp, reward=reward, trajectories=trajs)


def replicate_random_fragmenter(trajectories, fragment_length, num_pairs, seed):
    """``(2 * num_pairs, 2)`` (episode, start) of imitation's ``RandomFragmenter(rng=default_rng(seed))``, by
    replaying its draws (an independent reference for the start steps)."""
    r = np.random.default_rng(seed)
    keep = [i for i, t in enumerate(trajectories) if len(t) >= fragment_length]
    w = np.array([len(trajectories[i]) for i in keep], dtype=np.float64)
    out = []
    for _ in range(2 * num_pairs):
        e = keep[int(r.choice(len(keep), p=w / w.sum()))]
        out.append((e, int(r.integers(0, len(trajectories[e]) - fragment_length, endpoint=True))))
    return np.array(out)


@pytest.fixture(scope="session")
def fragmenter_draws():
    """:func:`replicate_random_fragmenter`, as a fixture."""
    return replicate_random_fragmenter


@pytest.fixture(scope="session")
def quiet(tmp_path_factory):
    """An imitation logger that writes nothing (imitation's default makes a folder of logs in /tmp per object)."""
    pytest.importorskip("imitation", reason="the optional 'imitation' extra is not installed")
    from imitation.util import logger

    return logger.configure(tmp_path_factory.mktemp("imitation-logs"), format_strs=[])
