"""imitation's full PreferenceComparisons loop (a PPO agent) on FrozenLake, then the run audited.

    python audits/imitation_ppo_loop.py [--timesteps 6000] [--comparisons 300] [--temperature 0] [--seed 0]

FrozenLake-v1 (deterministic, 4x4) with a fixed horizon H = 8: seals' ``AbsorbAfterDoneWrapper`` keeps a
finished episode in its last cell with reward 0 and a ``TimeLimit`` ends every episode after H steps, so
imitation's ``allow_variable_horizon=False`` holds.  imitation trains a ``BasicRewardNet`` (with a
``RunningNorm`` input layer) from synthetic preferences while PPO learns on it.  Afterwards: the dataset's
labels as this library reads them (hard, ties, soft), conflicts among them, the feasible set of stationary
``(s, a)`` rewards (imitation's fragments carry no start step), the trained network's table and its
worst-case loss for "PPO's policy vs the uniform policy", next to the true reward's.  The reward network's
statistics are the same before and after the tabulation.  Takes about a minute on two cores.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import torch

from robrel_torch import RewardSpace, SlaterWarning, audit
from robrel_torch.errors import DataWarning
from robrel_torch.model.mdp import TabularMDP
from robrel_torch.model.rewards import stationary_features
from robrel_torch.training.imitation_data import feedback_from_imitation
from robrel_torch.training.reward_nets import tabulate_reward_net
from robrel_torch.training.sampled_labels import label_conflicts

H = 8


def absorbing_frozen_lake(env) -> tuple[TabularMDP, torch.Tensor]:
    """The model of FrozenLake under ``AbsorbAfterDoneWrapper``: a terminal cell (hole or goal) loops to itself with
    reward 0; ``r(s, a)`` is the expected reward of entering the goal.  ``(H, 16, 4, 16)`` and ``(H, 16, 4)``."""
    P = env.unwrapped.P
    S, A = len(P), len(P[0])
    p = torch.zeros(S, A, S, dtype=torch.float64)
    r = torch.zeros(S, A, dtype=torch.float64)
    ends = {nxt for s in P for a in P[s] for _, nxt, _, done in P[s][a] if done}
    for s in range(S):
        for a in range(A):
            if s in ends:
                p[s, a, s] = 1.0
                continue
            for prob, nxt, rew, _ in P[s][a]:
                p[s, a, nxt] += prob
                r[s, a] += prob * rew
    mu = torch.as_tensor(env.unwrapped.initial_state_distrib, dtype=torch.float64)
    return TabularMDP(p.expand(H, S, A, S).contiguous(), mu), r.expand(H, S, A).contiguous()


def train(timesteps: int, comparisons: int, temperature: float, seed: int):
    """imitation's loop: PPO on the learned reward, preferences from a SyntheticGatherer of the true one."""
    import gymnasium as gym
    from gymnasium.wrappers import TimeLimit
    from imitation.algorithms import preference_comparisons as pc
    from imitation.policies.base import FeedForward32Policy, NormalizeFeaturesExtractor
    from imitation.rewards.reward_nets import BasicRewardNet
    from imitation.util import logger, networks
    from imitation.util.util import make_vec_env
    from seals.util import AbsorbAfterDoneWrapper
    from stable_baselines3 import PPO

    rng = np.random.default_rng(seed)
    quiet = logger.configure("out/imitation-ppo-logs", format_strs=[])
    venv = make_vec_env("FrozenLake-v1", rng=rng, n_envs=4, env_make_kwargs={"is_slippery": False},
                        post_wrappers=[lambda e, _: TimeLimit(AbsorbAfterDoneWrapper(e), H)])
    net = BasicRewardNet(venv.observation_space, venv.action_space, normalize_input_layer=networks.RunningNorm)
    agent = PPO(FeedForward32Policy, venv, seed=seed, n_steps=256, batch_size=64, ent_coef=0.01, gamma=0.95,
                n_epochs=4, policy_kwargs={"features_extractor_class": NormalizeFeaturesExtractor,
                                           "features_extractor_kwargs": {"normalize_class": networks.RunningNorm}})
    loop = pc.PreferenceComparisons(
        pc.AgentTrainer(agent, net, venv, rng=rng, exploration_frac=0.05, custom_logger=quiet), net,
        num_iterations=5, fragmenter=pc.RandomFragmenter(rng=rng, warning_threshold=0, custom_logger=quiet),
        preference_gatherer=pc.SyntheticGatherer(temperature=temperature, sample=temperature > 0, rng=rng,
                                                 custom_logger=quiet),
        reward_trainer=pc.BasicRewardTrainer(pc.PreferenceModel(net), pc.CrossEntropyRewardLoss(), rng=rng,
                                             epochs=3, custom_logger=quiet),
        fragment_length=4, transition_oversampling=1, initial_comparison_frac=0.1, allow_variable_horizon=False,
        initial_epoch_multiplier=2, custom_logger=quiet)
    loop.train(total_timesteps=timesteps, total_comparisons=comparisons)
    return gym.make("FrozenLake-v1", is_slippery=False), venv, agent, net, loop.dataset


def agent_policy(agent, S: int, A: int) -> torch.Tensor:
    """PPO's stochastic policy on every cell, as a stationary ``(H, S, A)`` table."""
    obs = agent.policy.obs_to_tensor(np.arange(S))[0]
    with torch.no_grad():
        probs = agent.policy.get_distribution(obs).distribution.probs.to(torch.float64).cpu()
    return (probs / probs.sum(-1, keepdim=True)).expand(H, S, A).contiguous()


def run(timesteps: int = 6000, comparisons: int = 300, temperature: float = 0.0, seed: int = 0) -> dict:
    torch.manual_seed(seed)
    env, _venv, agent, net, dataset = train(timesteps, comparisons, temperature, seed)
    mdp, true_reward = absorbing_frozen_lake(env)
    S, A = mdp.S, mdp.A
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", (SlaterWarning, DataWarning))
        fb = feedback_from_imitation(dataset, horizon=H, states=S, actions=A, temperature=temperature,
                                     stationary=True)
    print(fb.summary)
    space = RewardSpace.linear(stationary_features(torch.eye(S * A, dtype=torch.float64).reshape(S, A, -1), H))
    fs = fb.feasible_set(space)
    conflicts = label_conflicts(fb, space, temperature=temperature or None)
    print(str(conflicts)[:400])
    stats = {k: v.clone() for k, v in net.state_dict().items()}
    count, mode = int(net.mlp.normalize_input.count), net.training
    table = tabulate_reward_net(net, horizon=H, states=S, actions=A)
    unchanged = all(torch.equal(stats[k], v) for k, v in net.state_dict().items())
    print(f"RunningNorm count {count} before the tabulation, {int(net.mlp.normalize_input.count)} after; training "
          f"mode {mode} before, {net.training} after")
    d1 = mdp.occupancy(agent_policy(agent, S, A))
    d2 = mdp.occupancy(torch.full((H, S, A), 1.0 / A, dtype=torch.float64))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SlaterWarning)
        rep = audit(fs, d1, d2, rewards=[table, true_reward], method="lp")
    learned, true = rep.reward_estimates
    print(f"[m, M] = [{float(rep.m):+.3f}, {float(rep.M):+.3f}] for J(PPO) - J(uniform); reward network: x = "
          f"{float(learned.x):+.3f}, worst-case loss {float(learned.worst_case_loss):.3f}, in the feasible set: "
          f"{bool(learned.in_feasible_set)}; true reward: x = {float(true.x):+.3f}, in the feasible set: "
          f"{bool(true.in_feasible_set)}; network statistics unchanged by the tabulation: {unchanged}")
    return {"m": float(rep.m), "M": float(rep.M), "x": float(learned.x), "loss": float(learned.worst_case_loss),
            "true_x": float(true.x), "true_inside": bool(true.in_feasible_set), "ties": fb.summary.ties,
            "pairs": fb.summary.pairs, "unchanged": unchanged, "count": count}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=6000)
    ap.add_argument("--comparisons", type=int, default=300)
    ap.add_argument("--temperature", type=float, default=0.0, help="0: deterministic labels (ties 0.5)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    run(a.timesteps, a.comparisons, a.temperature, a.seed)


if __name__ == "__main__":
    main()
