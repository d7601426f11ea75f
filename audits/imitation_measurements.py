"""The imitation adapters measured on the real library: what each reading of a run changes.

    python audits/imitation_measurements.py [--pairs 300] [--seed 0]

With imitation's own rollouts, ``RandomFragmenter``, ``SyntheticGatherer`` and ``PreferenceDataset``:

1. FrozenLake (deterministic, H = 8), ``temperature=0`` labels: how many pairs are ties, and the exact
   bounds ``[m, M]`` of ``J(pi) - J(uniform)`` with the ties (two-sided ``G1 = G2``) and without them,
   the true reward inside both.
2. A tiny temperature (``1e-3``): labels ``1.0`` and their mirror (about ``2e-22``), both hard.
3. Sampled labels (``sample=True``, imitation's default) on seals Random-v0: the labels that went the
   wrong way, whether the judge's reward is still feasible, the conflicts named, and the threshold that
   makes the judge's reward feasible again.
4. seals Random-v0's 5-dim observation vectors: states read by arg-max (as a one-hot reading would)
   and through the ``observation_matrix``, against the states the environment reports; a
   ``BasicRewardNet`` on the ``Box`` space tabulated against its ``predict``.
5. Slippery FrozenLake: labels from realised rewards ``r(s, a, s')`` against the expected reward.

Takes well under a minute on two cores.  The PPO loop (ties, ``RunningNorm`` count) is
``audits/imitation_ppo_loop.py``.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import torch

from robrel_torch import RewardSpace, SlaterWarning
from robrel_torch.errors import DataWarning
from robrel_torch.finite_sample.forward_model import toy_text_mdp
from robrel_torch.model.mdp import TabularMDP
from robrel_torch.model.rewards import state_features
from robrel_torch.solvers.lp import lp_bounds
from robrel_torch.training.imitation_data import feedback_from_imitation
from robrel_torch.training.observations import ObservationEncoding
from robrel_torch.training.reward_nets import tabulate_reward_net
from robrel_torch.training.sampled_labels import (
    label_conflicts,
    sampled_label_threshold,
)

H = 8
BEHAVIOUR = np.array([0.1, 0.4, 0.4, 0.1])  # FrozenLake: left, down, right, up


def _imitation():
    from imitation.algorithms import preference_comparisons as pc
    from imitation.data import rollout
    from imitation.util import logger
    from imitation.util.util import make_vec_env

    return pc, rollout, logger.configure("out/imitation-logs", format_strs=[]), make_vec_env


def _frozen_lake(slippery: bool, seed: int):
    import gymnasium as gym

    _pc, rollout, _quiet, make_vec_env = _imitation()
    mdp, reward = toy_text_mdp(gym.make("FrozenLake-v1", is_slippery=slippery, max_episode_steps=H), H)
    rng = np.random.default_rng(seed)
    venv = make_vec_env("FrozenLake-v1", rng=rng, n_envs=1, max_episode_steps=H,
                        env_make_kwargs={"is_slippery": slippery})
    trajs = rollout.generate_trajectories(lambda o, s, e: (rng.choice(4, len(o), p=BEHAVIOUR), None), venv,
                                          rollout.make_min_episodes(150), rng=rng)
    return mdp, reward, trajs, rng


def _dataset(pairs, gatherer):
    pc = _imitation()[0]
    ds = pc.PreferenceDataset()
    ds.push(pairs, gatherer(pairs).astype(np.float32))
    return ds


def _read(ds, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", (SlaterWarning, DataWarning))
        return feedback_from_imitation(ds, **kw)


def ties(n_pairs: int, seed: int) -> None:
    pc, _, quiet, _ = _imitation()
    mdp, reward, trajs, rng = _frozen_lake(False, seed)
    S, A = mdp.S, mdp.A
    pairs = pc.RandomFragmenter(rng=rng, warning_threshold=0, custom_logger=quiet)(trajs, 4, n_pairs)
    ds = _dataset(pairs, pc.SyntheticGatherer(temperature=0, sample=False, custom_logger=quiet))
    fb = _read(ds, horizon=H, states=S, actions=A, temperature=0, trajectories=trajs)
    space = RewardSpace.tabular(H, S, A, lower=-1.0, upper=1.0)
    fs = fb.feasible_set(space)
    pi = torch.as_tensor(BEHAVIOUR, dtype=torch.float64).expand(H, S, A)
    c = mdp.occupancy(pi) - mdp.occupancy(torch.full((H, S, A), 0.25, dtype=torch.float64))
    x = float((c * reward).sum())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SlaterWarning)
        m, M = (float(b.value) for b in lp_bounds(fs, c))
        mh, Mh = (float(b.value) for b in lp_bounds(fs.select(fb.hard), c))
    s = fb.summary
    print(f"1. FrozenLake, temperature 0: {s.ties} of {s.pairs} pairs are ties ({s.hard} hard); rewards in [-1, 1]: "
          f"[m, M] = [{mh:+.3f}, {Mh:+.3f}] without the ties, [{m:+.3f}, {M:+.3f}] with them; true x = {x:+.3f}, "
          f"feasible: {float(fs.violation(space.parameters_of(reward))) == 0.0}")
    print(f"   {s.terminal} fragments terminal ({s.truncated} by the TimeLimit); {s.episodes} episodes, "
          f"{s.short_episodes} shorter than H, {s.too_short} shorter than the fragments")
    tiny = _dataset(pairs, pc.SyntheticGatherer(temperature=1e-3, sample=False, custom_logger=quiet))
    q = tiny.preferences
    fb2 = _read(tiny, horizon=H, states=S, actions=A, temperature=1e-3, trajectories=trajs)
    print(f"2. temperature 1e-3: {int((q == 1).sum())} labels 1.0, {int(((q > 0) & (q < 1e-12)).sum())} mirrors "
          f"in (0, 1e-12) (smallest {q[q > 0].min():.2g}), {int((q == 0.5).sum())} ties: read as "
          f"{fb2.summary.hard} hard, {fb2.summary.ties} ties, {fb2.summary.soft} soft")


def _seals(seed: int):
    import gymnasium as gym
    import seals  # noqa: F401

    _, rollout, _, make_vec_env = _imitation()
    env = gym.make("seals/Random-v0")
    u = env.unwrapped
    S, A, Hs = u.state_dim, u.action_dim, u.horizon
    p = torch.as_tensor(u.transition_matrix, dtype=torch.float64)
    mu = torch.as_tensor(u.initial_state_dist, dtype=torch.float64)
    mdp = TabularMDP((p / p.sum(-1, keepdim=True)).expand(Hs, S, A, S).contiguous(), mu / mu.sum())
    rng = np.random.default_rng(seed)
    venv = make_vec_env("seals/Random-v0", rng=rng, n_envs=1)
    venv.action_space.seed(seed)  # imitation's random policy (policy=None) samples the action space
    trajs = rollout.generate_trajectories(None, venv, rollout.make_min_episodes(30), rng=rng)
    return env, venv, mdp, trajs, rng


def sampled(n_pairs: int, seed: int) -> None:
    pc, _, quiet, _ = _imitation()
    env, _, mdp, trajs, rng = _seals(seed + 1)
    S, A, Hs = mdp.S, mdp.A, mdp.H
    pairs = pc.RandomFragmenter(rng=rng, warning_threshold=0, custom_logger=quiet)(trajs, 5, n_pairs)
    ds = _dataset(pairs, pc.SyntheticGatherer(temperature=1.0, sample=True, rng=rng, custom_logger=quiet))
    g1 = np.array([f.rews.astype(np.float64).sum() for f in ds.fragments1])
    g2 = np.array([f.rews.astype(np.float64).sum() for f in ds.fragments2])
    q = ds.preferences
    wrong_pairs = np.flatnonzero(((q == 1) & (g1 < g2)) | ((q == 0) & (g1 > g2)))
    wrong = len(wrong_pairs)
    enc = ObservationEncoding.for_env(env)
    space = RewardSpace.linear(state_features(torch.eye(S, dtype=torch.float64), Hs, A), lower=-6.0, upper=6.0)
    theta = torch.as_tensor(env.unwrapped.reward_matrix, dtype=torch.float64)
    fb = _read(ds, horizon=Hs, states=S, actions=A, observations=enc, stationary=True)
    lc = label_conflicts(fb, space, temperature=1.0, max_conflicts=400)
    t = sampled_label_threshold(1.0, len(ds))
    relaxed = _read(ds, horizon=Hs, states=S, actions=A, observations=enc, stationary=True, t=t)
    print(f"3. seals Random-v0, sampled labels (temperature 1): {wrong} of {len(ds)} labels against the true returns; "
          f"true reward feasible at t = 0: {float(fb.feasible_set(space).violation(theta)) == 0.0}; "
          f"{len(lc.conflicts)} conflicts named{'' if lc.complete else ' (the search limit)'} (e.g. "
          f"{', '.join(lc.labels[0]) if lc else '-'}; {len(lc.pairs)} pairs in all, "
          f"{len(set(wrong_pairs.tolist()) & set(lc.pairs))} of the {wrong} wrong labels among them); "
          f"suggested t = {t:.3f}: true reward feasible {float(relaxed.feasible_set(space).violation(theta)) == 0.0}, "
          f"conflicts left {len(label_conflicts(relaxed, space).conflicts)}")
    observations(env, trajs)


def observations(env, trajs) -> None:
    from imitation.rewards.reward_nets import BasicRewardNet

    obs = np.concatenate([t.obs[1:] for t in trajs])
    truth = np.array([info["new_state"] for t in trajs for info in t.infos])
    enc = ObservationEncoding.for_env(env)
    wrong_argmax = int((obs.argmax(1) != truth).sum())
    wrong_matrix = int((enc.states(obs).numpy() != truth).sum())
    print(f"4. seals Random-v0: {len(obs)} observations ({obs.shape[1]}-dim vectors of 16 states): arg-max reads "
          f"{wrong_argmax} wrongly, the observation matrix {wrong_matrix}")
    torch.manual_seed(0)
    space_env = env.unwrapped
    net = BasicRewardNet(env.observation_space, env.action_space)
    S, A, Hs = space_env.state_dim, space_env.action_dim, space_env.horizon
    table = tabulate_reward_net(net, horizon=Hs, states=S, actions=A, observations=enc)
    s, a = np.meshgrid(np.arange(S), np.arange(A), indexing="ij")
    om = space_env.observation_matrix[s.ravel()]
    ref = net.predict(om, a.ravel(), om, np.zeros(S * A, bool))
    err = np.abs(table.numpy() - ref.reshape(S, A)[None]).max()
    print(f"   BasicRewardNet on the Box space: {table.numel()} table entries, largest difference to predict {err:.1e}")


def next_state(n_pairs: int, seed: int) -> None:
    pc, _, quiet, _ = _imitation()
    mdp, reward, trajs, rng = _frozen_lake(True, seed)
    S, A = mdp.S, mdp.A
    pairs = pc.RandomFragmenter(rng=rng, warning_threshold=0, custom_logger=quiet)(trajs, 4, n_pairs)
    ds = _dataset(pairs, pc.SyntheticGatherer(temperature=0, sample=False, custom_logger=quiet))
    fb = _read(ds, horizon=H, states=S, actions=A, temperature=0, trajectories=trajs)
    space = RewardSpace.tabular(H, S, A)
    values = fb.feasible_set(space).values(space.parameters_of(reward))
    print(f"5. slippery FrozenLake, labels from realised rewards: {len(fb)} rows, {int((values > 1e-12).sum())} "
          f"violated by the expected reward (largest {float(values.max()):.3f}): read them with t > 0 or a tolerance")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    ties(a.pairs, a.seed)
    sampled(a.pairs, a.seed)
    next_state(a.pairs, a.seed)


if __name__ == "__main__":
    main()
