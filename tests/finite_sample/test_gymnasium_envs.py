"""GymnasiumModel on real toy-text environments (FrozenLake, CliffWalking, Taxi), audited end to end.

Reference: the environments' own tabular model ``env.unwrapped.P`` (:func:`toy_text_mdp`, with the
adapter's absorbing-state convention).  RF-Express's estimate must match it on every visited
``(h, s, a)`` within the concentration bound ``||p_hat - p||_1 <= sqrt(2 beta / n)`` (beta from the
module's ``beta_threshold``), and the audit from data must approach the exact audit.
"""

import warnings

import pytest
import torch

from robrel_torch import Demonstration, FeasibleSet, PolicyComparison, RewardSpace, audit
from robrel_torch.finite_sample.exploration import beta_threshold, rf_express
from robrel_torch.finite_sample.forward_model import GymnasiumModel, collect, toy_text_mdp
from robrel_torch.finite_sample.estimation import empirical_occupancy
from robrel_torch.model.mdp import backward_induction

gym = pytest.importorskip("gymnasium")


def _l1_within_bound(res, mdp, delta):
    """Every visited (h, s, a): ||p_hat - p||_1 <= sqrt(2 beta(n) / n)."""
    H, S, A = res.visits.shape
    n = res.visits.to(torch.float64)
    seen = n > 0
    err = (res.transitions - mdp.transitions).abs().sum(-1)
    beta = beta_threshold(n.clamp_min(1), delta=delta, shape=(H, S, A))
    bound = torch.sqrt(2 * beta / n.clamp_min(1))
    assert bool(seen.any())
    assert bool((err[seen] <= bound[seen] + 1e-12).all()), float((err - bound)[seen].max())


# Taxi has 501 states: RF-Express's bound is an (H, S, A, S) pass per episode, so it gets fewer episodes
@pytest.mark.parametrize("name,terminal,H,episodes", [("FrozenLake-v1", "visit", 6, 400), ("FrozenLake-v1", "absorb", 6, 400),
                                                      ("CliffWalking-v0", "visit", 8, 400), ("Taxi-v3", "absorb", 5, 40)])
def test_rf_express_on_toy_text_matches_the_tabular_model(name, terminal, H, episodes):
    env = gym.make(name)
    model = GymnasiumModel(env, horizon=H, terminal=terminal)
    mdp, _ = toy_text_mdp(env, H, terminal=terminal)
    assert mdp.shape == (H, model.n_states, model.n_actions)
    res = rf_express(model, episodes=episodes, delta=0.1, seed=0, progress=False)
    _l1_within_bound(res, mdp, 0.1)
    # the absorbing state loops to itself, and it is reached only from terminal states
    absorbing = model.absorbing_index
    assert bool((res.counts[:, absorbing, :, :absorbing] == 0).all())


def test_taxi_needs_the_absorbing_terminal_convention():
    from robrel_torch import InputDataError

    with pytest.raises(InputDataError, match="use terminal='absorb'"):
        toy_text_mdp(gym.make("Taxi-v3"), 5)
    with pytest.raises(InputDataError, match="toy_text_mdp: horizon must be a positive integer, got 2.5"):
        toy_text_mdp(gym.make("FrozenLake-v1"), 2.5)  # int(2.5) had made it 2
    with pytest.raises(InputDataError, match="toy_text_mdp: terminal must be one of"):
        toy_text_mdp(gym.make("FrozenLake-v1"), 5, terminal=None)


def test_frozenlake_terminal_states_lead_to_the_absorbing_state():
    env = gym.make("FrozenLake-v1")
    H = 8
    model = GymnasiumModel(env, horizon=H)
    res = rf_express(model, episodes=300, delta=0.1, seed=1, progress=False)
    holes_and_goal = [5, 7, 11, 12, 15]  # the 4x4 map's H and G cells
    visited = res.counts[:, holes_and_goal].sum(-1) > 0
    assert bool(visited.any()) and model.terminated_episodes > 0
    # from a terminal cell every observed transition goes to the absorbing state
    nxt = res.counts[:, holes_and_goal]
    assert int(nxt[..., : model.n_obs].sum()) == 0
    assert model.truncated_episodes == 0  # the default TimeLimit (100) is longer than H


def test_truncation_by_a_time_limit_shorter_than_the_horizon():
    env = gym.make("CliffWalking-v0", max_episode_steps=3)
    H = 6
    model = GymnasiumModel(env, horizon=H)
    mdp, _ = toy_text_mdp(env, H)
    res = rf_express(model, episodes=200, delta=0.1, seed=2, progress=False)
    assert model.truncated_episodes == 200 and model.terminated_episodes == 0
    # from stage 3 on every transition goes to the absorbing state, in the data and in the reference
    assert int(res.counts[3:, :, :, : model.n_obs].sum()) == 0
    assert bool((mdp.transitions[3:, :, :, model.n_obs] == 1).all())
    _l1_within_bound(res, mdp, 0.1)


def test_a_truncated_or_terminated_episode_errors_without_the_absorbing_state():
    from robrel_torch import InputDataError

    model = GymnasiumModel(gym.make("CliffWalking-v0", max_episode_steps=2), horizon=4, absorbing_state=False)
    with pytest.raises(InputDataError, match="shorter than the horizon"):
        rf_express(model, episodes=1, seed=0, progress=False)


def _exact_and_estimated_audit(name, terminal, H, episodes, rollouts, features, method="lp", seed=0):
    """The exact audit (the environment's model) and the audit from data (RF-Express + rollouts).

    Feedback: the optimal policy of the environment's own (expected) reward as a 0.05-suboptimal
    expert, and the preference of that policy over the uniform one; the application compares them.
    """
    env = gym.make(name)
    model = GymnasiumModel(env, horizon=H, terminal=terminal)
    mdp, reward = toy_text_mdp(env, H, terminal=terminal)
    S, A = model.n_states, model.n_actions
    opt = backward_induction(mdp.transitions, mdp.initial, reward)
    expert = torch.nn.functional.one_hot(opt.policy, A).to(torch.float64)  # (H, S, A) optimal policy
    uniform = torch.full((H, S, A), 1.0 / A, dtype=torch.float64)
    if features:
        scale = reward.abs().max()
        act = torch.nn.functional.one_hot(torch.arange(A), A).to(torch.float64)  # per-action indicators
        phi = torch.cat([(reward / scale).unsqueeze(-1), act[:, :2].expand(H, S, A, 2)], -1)  # (H, S, A, 3)
        space = RewardSpace.linear(phi, lower=-1.0, upper=1.0)
    else:
        space = RewardSpace.tabular(H, S, A, lower=float(reward.min()), upper=float(reward.max()))
    t = 0.05
    g = torch.Generator().manual_seed(seed)
    exact = FeasibleSet(space, [Demonstration(mdp, mdp.occupancy(expert), t)],
                        policy_comparisons=[PolicyComparison(mdp.occupancy(expert), mdp.occupancy(uniform), 0.0)])
    rep = audit(exact, mdp.occupancy(expert), mdp.occupancy(uniform), method=method)
    res = rf_express(model, episodes=episodes, delta=0.1, seed=seed, progress=False)
    d_exp = empirical_occupancy(collect(model, expert, rollouts, generator=g), shape=(H, S, A)).occupancy
    d_uni = empirical_occupancy(collect(model, uniform, rollouts, generator=g), shape=(H, S, A)).occupancy
    est = FeasibleSet(space, [Demonstration(res.mdp, d_exp, t)], policy_comparisons=[PolicyComparison(d_exp, d_uni, 0.0)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rep_hat = audit(est, d_exp, d_uni, method=method)
    true_gap = float(((mdp.occupancy(expert) - mdp.occupancy(uniform)) * reward).sum())
    if features:
        true_gap = true_gap / float(scale)  # theta* = (1, 0, 0) scales the reward by 1 / scale
    return rep, rep_hat, true_gap


# Taxi (501 states, 3 features): PDSM, accurate to 2e-3 H, far inside the 5% asserted; HiGHS takes ~10 s a bound
@pytest.mark.parametrize("name,terminal,H,small,large,features,method", [
    ("FrozenLake-v1", "visit", 6, (100, 100), (3000, 3000), False, "lp"),
    ("CliffWalking-v0", "visit", 8, (30, 30), (600, 3000), False, "lp"),
    ("Taxi-v3", "absorb", 4, (20, 20), (60, 3000), True, "pdsm"),
])
def test_audit_from_data_approaches_the_exact_audit(name, terminal, H, small, large, features, method):
    """With more exploration episodes and rollouts, [m_hat, M_hat] gets within 5% of the exact width of [m, M]."""
    rep, est_small, true_gap = _exact_and_estimated_audit(name, terminal, H, *small, features, method)
    _, est_large, _ = _exact_and_estimated_audit(name, terminal, H, *large, features, method)
    m, M = float(rep.m), float(rep.M)
    assert m - 1e-7 <= true_gap <= M + 1e-7  # the environment's reward is feasible for the exact feedback
    err_small = max(abs(float(est_small.m) - m), abs(float(est_small.M) - M))
    err_large = max(abs(float(est_large.m) - m), abs(float(est_large.M) - M))
    assert err_large < err_small
    assert err_large <= 0.05 * (M - m)
