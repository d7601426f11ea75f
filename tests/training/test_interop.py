"""imitation-style preference data and reward modules (duck-typed stand-ins; the real library when installed)."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from robrel_torch import InputDataError
from robrel_torch.training.interop import comparisons_from_imitation, reward_from_imitation_net, reward_from_module


def frag(states, actions):
    return SimpleNamespace(obs=np.array(list(states) + [0]), acts=np.array(actions))


def test_hard_preferences_become_comparisons_and_soft_ones_are_counted():
    pairs = [(frag([0, 1, 2], [1, 0, 1]), frag([2, 2, 2], [0, 0, 0])),
             (frag([1, 1, 1], [1, 1, 1]), frag([0, 0, 0], [0, 1, 0])),
             (frag([1, 1, 1], [1, 1, 1]), frag([0, 0, 0], [0, 1, 0]))]
    with pytest.warns(UserWarning, match="skipped 1 of 3"):
        tc = comparisons_from_imitation(pairs, [1.0, 0.0, 0.5], horizon=3, states=3, actions=2, t=0.1)
    assert len(tc) == 2
    assert tc.preferred_states[0].tolist() == [0, 1, 2] and tc.rejected_states[0].tolist() == [2, 2, 2]
    assert tc.preferred_states[1].tolist() == [0, 0, 0]  # preference 0: the second fragment wins
    assert torch.all(tc.t == 0.1)
    ds = SimpleNamespace(fragments1=[p[0] for p in pairs[:2]], fragments2=[p[1] for p in pairs[:2]],
                         preferences=np.array([1.0, 0.0]))
    assert len(comparisons_from_imitation(ds, horizon=3, states=3, actions=2)) == 2


def test_fragment_errors():
    with pytest.raises(InputDataError, match="expected a whole episode of H=3"):
        comparisons_from_imitation([(frag([0, 1], [0, 0]), frag([0, 1], [0, 0]))], [1.0], horizon=3, states=3, actions=2)
    with pytest.raises(InputDataError, match="out of range"):
        comparisons_from_imitation([(frag([0, 5, 1], [0, 0, 0]), frag([0, 1, 1], [0, 0, 0]))], [1.0], horizon=3,
                                   states=3, actions=2)


def test_reward_modules_are_tabulated():
    table = reward_from_module(lambda h, s, a: h * 100 + s * 10 + a, 2, 3, 2)
    assert table.shape == (2, 3, 2) and float(table[1, 2, 1]) == 121.0
    net = lambda s, a, ns, done: (s * torch.arange(3.0)).sum(-1) + a[:, 1]  # noqa: E731
    t2 = reward_from_imitation_net(net, 2, 3, 2)
    assert float(t2[0, 2, 1]) == 3.0 and torch.equal(t2[0], t2[1])


def test_with_the_real_imitation_types():
    types = pytest.importorskip("imitation.data.types", reason="the optional 'imitation' extra is not installed")
    t1 = types.TrajectoryWithRew(obs=np.array([0, 1, 2, 0]), acts=np.array([1, 0, 1]), infos=None, terminal=True,
                                 rews=np.zeros(3, dtype=np.float32))
    t2 = types.TrajectoryWithRew(obs=np.array([2, 2, 2, 0]), acts=np.array([0, 0, 0]), infos=None, terminal=True,
                                 rews=np.zeros(3, dtype=np.float32))
    tc = comparisons_from_imitation([(t1, t2)], [1.0], horizon=3, states=3, actions=2)
    assert tc.preferred_states[0].tolist() == [0, 1, 2]
