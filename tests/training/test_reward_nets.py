"""imitation's reward networks tabulated: Discrete and Box observations, any dtype, no side effects, expectations
over p(s' | s, a), shaped / normalised networks by explicit choice, ensembles.

Reference: imitation's own ``predict`` / ``predict_processed`` (float32: agreement to 1e-6), evaluated state by
state; the expectation over next states is summed here in Python over ``p``; a float64 network (which imitation's
``predict`` cannot run: its ``preprocess`` casts to float32) against its MLP applied by hand.
"""

import copy

import numpy as np
import pytest
import torch

from robrel_torch import InputDataError
from robrel_torch.training.observations import ObservationEncoding
from robrel_torch.training.reward_nets import tabulate_ensemble, tabulate_reward_net

rn = pytest.importorskip("imitation.rewards.reward_nets", reason="the optional 'imitation' extra is not installed")
networks = pytest.importorskip("imitation.util.networks")

N_OBS = 16  # FrozenLake's cells; the reward domain adds the absorbing state 16


def _grid(n_obs, A):
    s, a = np.meshgrid(np.arange(n_obs), np.arange(A), indexing="ij")
    return s.ravel(), a.ravel()


def _predict(fn, s, a, s2=None, done=False):
    return fn(s, a, s if s2 is None else s2, np.full(len(s), done))


def test_discrete_and_box_observations(frozen_lake, seals_random):
    fl, sr = frozen_lake, seals_random
    torch.manual_seed(0)
    net = rn.BasicRewardNet(fl.venv.observation_space, fl.venv.action_space)
    with pytest.raises(InputDataError, match=r"states 16\.\.16 have no observation.*unobserved_reward="):
        tabulate_reward_net(net, horizon=fl.H, states=fl.S, actions=fl.A)
    table = tabulate_reward_net(net, horizon=fl.H, states=fl.S, actions=fl.A, unobserved_reward=0.0)
    s, a = _grid(N_OBS, fl.A)
    assert table.shape == (fl.H, 17, 4) and table.dtype == torch.float64 and bool((table[:, 16] == 0).all())
    np.testing.assert_allclose(table[3, :16].numpy().ravel(), _predict(net.predict, s, a), atol=1e-6)
    assert torch.equal(table[0], table[-1])  # no next state, no done: stationary
    # a Box observation space (seals Random-v0, 5-dim vectors) through the observation matrix
    box = rn.BasicRewardNet(sr.venv.observation_space, sr.venv.action_space)
    with pytest.raises(InputDataError, match="is not Discrete: give observations="):
        tabulate_reward_net(box, horizon=sr.H, states=sr.S, actions=sr.A)
    enc = ObservationEncoding.for_env(sr.env)
    tb = tabulate_reward_net(box, horizon=sr.H, states=sr.S, actions=sr.A, observations=enc)
    s, a = _grid(sr.S, sr.A)
    obs = sr.env.unwrapped.observation_matrix[s]
    np.testing.assert_allclose(tb[0].numpy().ravel(), box.predict(obs, a, obs, np.zeros(len(s), bool)), atol=1e-6)


def test_float64_network(frozen_lake):
    fl = frozen_lake
    torch.manual_seed(1)
    net = rn.BasicRewardNet(fl.venv.observation_space, fl.venv.action_space).double()
    table = tabulate_reward_net(net, horizon=fl.H, states=fl.S, actions=fl.A, unobserved_reward=0.0)
    s, a = _grid(N_OBS, fl.A)
    with torch.no_grad():
        x = torch.cat([torch.nn.functional.one_hot(torch.as_tensor(s), N_OBS),
                       torch.nn.functional.one_hot(torch.as_tensor(a), fl.A)], 1).double()
        ref = net.mlp(x).reshape(-1)
    np.testing.assert_allclose(table[0, :16].numpy().ravel(), ref.numpy(), rtol=0, atol=1e-12)


def test_mode_and_buffers_are_restored(frozen_lake):
    """A net left in training mode with a RunningNorm input layer: the tabulation runs it in eval mode (the values
    are the eval-mode ones) and leaves its statistics and every module's mode as they were."""
    fl = frozen_lake
    torch.manual_seed(2)
    net = rn.BasicRewardNet(fl.venv.observation_space, fl.venv.action_space,
                            normalize_input_layer=networks.RunningNorm)
    s, a = _grid(N_OBS, fl.A)
    net.train()
    for _ in range(3):  # statistics from training batches (of a few states: not the grid's statistics)
        net(*net.preprocess(s[:24], a[:24], s[:24], np.zeros(24, bool)))
    net.mlp.dense0.eval()  # the caller's own per-module modes survive too
    before = copy.deepcopy(net.state_dict())
    count = int(net.mlp.normalize_input.count)
    reference = copy.deepcopy(net).eval()
    table = tabulate_reward_net(net, horizon=fl.H, states=fl.S, actions=fl.A, unobserved_reward=0.0)
    assert count == 3 * 24 and int(net.mlp.normalize_input.count) == count
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
    assert net.training and net.mlp.training and not net.mlp.dense0.training
    np.testing.assert_allclose(table[0, :16].numpy().ravel(), _predict(reference.predict, s, a), atol=1e-6)


def test_next_state_and_done_by_the_expectation_over_transitions():
    """On slippery FrozenLake a net reading s' and done is tabulated as sum_s' p(s' | s, a) R(s, a, s', done),
    done at the last step (imitation flattens fixed-length episodes so); without transitions it is an error."""
    gym = pytest.importorskip("gymnasium")
    from robrel_torch.finite_sample.forward_model import toy_text_mdp

    env = gym.make("FrozenLake-v1", max_episode_steps=5)
    H = 5
    mdp, _ = toy_text_mdp(env, H)
    torch.manual_seed(3)
    net = rn.BasicRewardNet(env.observation_space, env.action_space, use_next_state=True, use_done=True)
    with pytest.raises(InputDataError, match="depends on the next state.*give transitions="):
        tabulate_reward_net(net, horizon=H, states=17, actions=4, unobserved_reward=0.0)
    table = tabulate_reward_net(net, horizon=H, states=17, actions=4, transitions=mdp, unobserved_reward=0.0)
    s, a = _grid(N_OBS, 4)
    p = mdp.transitions.numpy()
    for h in (0, H - 1):
        ref = np.zeros(len(s))
        for s2 in range(17):
            nxt = np.full(len(s), s2) if s2 < N_OBS else s  # the absorbing state is evaluated as s' = s
            ref += p[h, s, a, s2] * _predict(net.predict, s, a, nxt, done=h == H - 1)
        np.testing.assert_allclose(table[h, :16].numpy().ravel(), ref, atol=1e-6)
    assert not torch.equal(table[0], table[-1])
    # done alone needs no transitions: done at the last step by the convention
    torch.manual_seed(4)
    done_net = rn.BasicRewardNet(env.observation_space, env.action_space, use_done=True)
    td = tabulate_reward_net(done_net, horizon=H, states=17, actions=4, unobserved_reward=0.0)
    np.testing.assert_allclose(td[0, :16].numpy().ravel(), _predict(done_net.predict, s, a), atol=1e-6)
    np.testing.assert_allclose(td[-1, :16].numpy().ravel(), _predict(done_net.predict, s, a, done=True), atol=1e-6)
    never = tabulate_reward_net(done_net, horizon=H, states=17, actions=4, done="never", unobserved_reward=0.0)
    assert torch.equal(never[-1], never[0])


def test_shaped_networks_by_explicit_choice():
    gym = pytest.importorskip("gymnasium")
    from robrel_torch.finite_sample.forward_model import toy_text_mdp

    env = gym.make("FrozenLake-v1", max_episode_steps=4)
    H = 4
    mdp, _ = toy_text_mdp(env, H)
    torch.manual_seed(5)
    net = rn.BasicShapedRewardNet(env.observation_space, env.action_space, discount_factor=0.9)
    kw = {"horizon": H, "states": 17, "actions": 4, "unobserved_reward": 0.0}
    with pytest.raises(InputDataError, match="BasicShapedRewardNet: choose shaping='base'.*or 'shaped'"):
        tabulate_reward_net(net, **kw)
    s, a = _grid(N_OBS, 4)
    base = tabulate_reward_net(net, shaping="base", **kw)
    np.testing.assert_allclose(base[0, :16].numpy().ravel(), _predict(net.base.predict, s, a), atol=1e-6)
    with pytest.raises(InputDataError, match="shaping='shaped' reads the next state and done; give transitions="):
        tabulate_reward_net(net, shaping="shaped", **kw)
    shaped = tabulate_reward_net(net, shaping="shaped", transitions=mdp, **kw)
    p = mdp.transitions.numpy()
    ref = sum(p[1, s, a, s2] * _predict(net.predict, s, a, np.full(len(s), s2) if s2 < N_OBS else s)
              for s2 in range(17))
    np.testing.assert_allclose(shaped[1, :16].numpy().ravel(), ref, atol=1e-6)
    assert float((shaped - base).abs().max()) > 1e-3  # the potential terms are there


def test_normalized_networks_by_explicit_choice(frozen_lake):
    fl = frozen_lake
    torch.manual_seed(6)
    net = rn.NormalizedRewardNet(rn.BasicRewardNet(fl.venv.observation_space, fl.venv.action_space),
                                 networks.RunningNorm)
    s, a = _grid(N_OBS, fl.A)
    for k in range(3):  # imitation updates the statistics in predict_processed
        net.predict_processed(s[k:], a[k:], s[k:], np.zeros(len(s) - k, bool))
    before = copy.deepcopy(net.state_dict())
    kw = {"horizon": fl.H, "states": fl.S, "actions": fl.A, "unobserved_reward": 0.0}
    with pytest.raises(InputDataError, match="NormalizedRewardNet: choose normalization='raw'.*or 'normalized'"):
        tabulate_reward_net(net, **kw)
    raw = tabulate_reward_net(net, normalization="raw", **kw)
    norm = tabulate_reward_net(net, normalization="normalized", **kw)
    np.testing.assert_allclose(raw[0, :16].numpy().ravel(), _predict(net.predict, s, a), atol=1e-6)
    ref = net.predict_processed(s, a, s, np.zeros(len(s), bool), update_stats=False)
    np.testing.assert_allclose(norm[0, :16].numpy().ravel(), ref, atol=1e-5)
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
    assert float((raw - norm).abs().max()) > 1e-3


def test_ensembles_are_the_member_mean_and_each_member(frozen_lake):
    fl = frozen_lake
    torch.manual_seed(7)
    members = [rn.BasicRewardNet(fl.venv.observation_space, fl.venv.action_space) for _ in range(3)]
    ens = rn.RewardEnsemble(fl.venv.observation_space, fl.venv.action_space, members)
    std = rn.AddSTDRewardWrapper(ens, default_alpha=1.0)
    kw = {"horizon": fl.H, "states": fl.S, "actions": fl.A, "unobserved_reward": 0.0}
    s, a = _grid(N_OBS, fl.A)
    tabs = tabulate_ensemble(std, **kw)
    assert tabs.members.shape == (3, fl.H, 17, 4)
    for k, m in enumerate(members):
        np.testing.assert_allclose(tabs.members[k, 0, :16].numpy().ravel(), _predict(m.predict, s, a), atol=1e-6)
    np.testing.assert_allclose(tabs.mean[0, :16].numpy().ravel(), _predict(ens.predict, s, a), atol=1e-6)
    # the wrapper's predict_processed is mean + alpha * std (an exploration bonus); its table is the mean
    assert torch.allclose(tabulate_reward_net(std, **kw), tabs.mean, atol=1e-12)
    bonus = std.predict_processed(s, a, s, np.zeros(len(s), bool))
    assert np.abs(bonus - tabs.mean[0, :16].numpy().ravel()).max() > 1e-3
    with pytest.raises(InputDataError, match="is not a RewardEnsemble"):
        tabulate_ensemble(members[0], **kw)


def test_plain_callables_are_checked_for_a_next_state():
    enc = ObservationEncoding.integer(3)
    uses_next = lambda s, a, ns, done: (ns * torch.arange(3.0)).sum(-1)
    with pytest.raises(InputDataError, match="depends on the next state"):
        tabulate_reward_net(uses_next, horizon=2, states=3, actions=2, observations=enc)
    p = torch.zeros(3, 2, 3, dtype=torch.float64)
    p[:, :, 2] = 1.0  # every move leads to state 2: R = 2 everywhere
    assert bool((tabulate_reward_net(uses_next, horizon=2, states=3, actions=2, observations=enc,
                                     transitions=p) == 2.0).all())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
def test_a_network_on_cuda_gives_the_cpu_table(frozen_lake):
    fl = frozen_lake
    torch.manual_seed(8)
    net = rn.BasicRewardNet(fl.venv.observation_space, fl.venv.action_space)
    kw = {"horizon": fl.H, "states": fl.S, "actions": fl.A, "unobserved_reward": 0.0}
    cpu = tabulate_reward_net(net, **kw)
    gpu = tabulate_reward_net(net.cuda(), **kw)
    assert gpu.device.type == "cpu" and torch.allclose(cpu, gpu, atol=1e-5)


def test_buffers_changed_even_in_eval_mode_are_put_back():
    class Counting(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.tensor([1.0, 2.0, 3.0]))
            self.register_buffer("calls", torch.zeros((), dtype=torch.int64))

        def forward(self, s, a, ns, done):
            self.calls += 1  # a side effect no mode switch prevents
            self.seen.append((self.training, torch.is_grad_enabled()))
            return (s * self.w).sum(-1) + a[:, 1]

    net = Counting()
    net.seen = []
    table = tabulate_reward_net(net, horizon=2, states=3, actions=2, observations=ObservationEncoding.integer(3))
    assert int(net.calls) == 0 and net.training and torch.is_grad_enabled()
    assert net.seen and set(net.seen) == {(False, False)}  # every call in eval mode, under no_grad
    assert not table.requires_grad and net.w.grad is None
    assert table[1].tolist() == [[1.0, 2.0], [2.0, 3.0], [3.0, 4.0]]


@pytest.mark.parametrize("off, ok", [(2e-6, False), (-2e-6, False), (5e-7, True)])
def test_given_transitions_are_checked_as_probability_laws(off, ok):
    """``transitions=`` as a tensor: each ``p_h(. | s, a)`` must sum to 1 within 1e-6 (the MDP's rule), and a law
    within it is renormalised before the expectation (a law of mass ``1 + 5e-7`` would scale the reward by it); the
    refusal names the first bad ``(h, s, a)``."""
    enc = ObservationEncoding.integer(3)
    uses_next = lambda s, a, ns, done: (ns * torch.tensor([1.0, 2.0, 3.0])).sum(-1)  # R = index of s' + 1
    p = torch.zeros(2, 3, 2, 3, dtype=torch.float64)
    p[..., 2] = 1.0
    p[1, 0, 1, 2] = 1.0 + off  # (h=1, s=0, a=1)
    kw = dict(horizon=2, states=3, actions=2, observations=enc)
    if not ok:
        with pytest.raises(InputDataError, match=r"transitions: probabilities at h=1, s=0, a=1 sum to"):
            tabulate_reward_net(uses_next, transitions=p, **kw)
        return
    table = tabulate_reward_net(uses_next, transitions=p, **kw)
    assert bool((table == 3.0).all()), table  # exactly 3: the law renormalised


def test_a_stationary_law_is_checked_as_given():
    """A stationary ``(S, A, S)`` ``transitions=`` law is checked before it is broadcast over the steps: its error
    names ``(s, a)``, not a step the tensor does not have."""
    enc = ObservationEncoding.integer(3)
    p = torch.zeros(3, 2, 3, dtype=torch.float64)
    p[..., 2] = 1.0
    p[0, 1, 2] = 1.0 + 2e-6
    with pytest.raises(InputDataError, match=r"transitions: probabilities at s=0, a=1 sum to"):
        tabulate_reward_net(lambda s, a, ns, done: ns.sum(-1), horizon=2, states=3, actions=2, observations=enc,
                            transitions=p)
