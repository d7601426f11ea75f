"""RF-Express: bound recursion vs a loop reference, chain exploration, coverage, L1 accuracy, seeding."""

import math

import numpy as np
import pytest
import torch

from robrel_torch.testing import chain_mdp as _chain

from robrel_torch.errors import InputDataError
from robrel_torch.finite_sample.exploration import beta_threshold, rf_express, rf_express_bound
from robrel_torch.finite_sample.forward_model import TabularSimulator
from robrel_torch.model.mdp import TabularMDP
from robrel_torch.testing import random_mdp


def chain_mdp(K: int) -> TabularMDP:
    """The hard-exploration chain (see :func:`robrel_torch.testing.random_problems.chain_mdp`)."""
    return _chain(K)


def _reference_W(counts, delta, clip):
    """Plain loops over (h, s, a), straight from the formulas."""
    H, S, A, _ = counts.shape
    c = counts.numpy().astype(float)
    W = np.zeros((H + 1, S, A))
    for h in range(H - 1, -1, -1):
        for s in range(S):
            for a in range(A):
                n = c[h, s, a].sum()
                m = n if (n > 0 or clip) else 1.0
                p = c[h, s, a] / n if n > 0 else np.full(S, 1.0 / S)
                cont = (1 + 1 / H) * sum(p[t] * W[h + 1, t].max() for t in range(S))
                if clip and n == 0:
                    W[h, s, a] = H
                    continue
                beta = math.log(3 * S * A * H / delta) + S * math.log(8 * math.e * (m + 1))
                w = 15 * H * H * beta / m + cont
                W[h, s, a] = min(H, w) if clip else w
    return W[:H]


@pytest.mark.parametrize("clip", [True, False])
def test_bound_matches_reference(clip):
    g = torch.Generator().manual_seed(0)
    counts = torch.randint(0, 4, (3, 3, 2, 3), generator=g) * (torch.rand(3, 3, 2, 1, generator=g) > 0.3)
    counts[0, 0, 0] = 10 ** 6  # so that the clip is not active everywhere
    W = rf_express_bound(counts, delta=0.1, clip=clip)
    np.testing.assert_allclose(W.numpy(), _reference_W(counts, 0.1, clip), rtol=1e-12)


def test_beta_formula():
    b = beta_threshold(torch.tensor([0.0, 9.0]), delta=0.05, shape=(3, 4, 2))
    np.testing.assert_allclose(b.numpy(), [math.log(3 * 4 * 2 * 3 / 0.05) + 4 * math.log(8 * math.e * k) for k in (1, 10)])


def test_chain_beats_uniform_exploration():
    K, N = 8, 3000
    mdp = chain_mdp(K)
    sim = TabularSimulator(mdp)
    res = rf_express(sim, episodes=N, delta=0.1, seed=0, progress=False)
    rf_visits = int(res.visits[K, K].sum())
    uniform = torch.full((K + 1, K + 1, 2), 0.5, dtype=torch.float64)
    data = sim.rollouts(uniform, N, generator=torch.Generator().manual_seed(0))
    uni_visits = int((data.states[:, K] == K).sum())
    assert res.episodes == N and not res.stopped
    assert rf_visits >= 5 * max(uni_visits, 1), (rf_visits, uni_visits)


def test_small_random_mdp_coverage_and_l1_accuracy():
    g = torch.Generator().manual_seed(1)
    mdp = random_mdp(3, 2, 3, generator=g, successors=2)
    H, S, A = mdp.shape
    delta = 0.1
    res = rf_express(TabularSimulator(mdp), episodes=1500, delta=delta, seed=1, progress=False)
    # reachable (h, s, a): state s has positive probability at stage h under the uniform policy
    uniform = torch.full((H, S, A), 1.0 / A, dtype=torch.float64)
    reachable = mdp.occupancy(uniform) > 0
    assert (res.visits[reachable] > 0).all()
    assert (res.visits[~reachable] == 0).all()
    n = res.visits.double()
    l1 = (res.transitions - mdp.transitions).abs().sum(-1)
    bound = (2 * beta_threshold(n, delta=delta, shape=(H, S, A)) / n.clamp_min(1)).sqrt()
    assert (l1[reachable] <= bound[reachable]).all()
    torch.testing.assert_close(res.transitions[~reachable], torch.full_like(res.transitions[~reachable], 1 / S))
    torch.testing.assert_close(res.mdp.initial, mdp.initial)


def test_seeded_and_stopping_rule():
    sim = TabularSimulator(chain_mdp(3))
    a = rf_express(sim, episodes=60, seed=7, progress=False)
    b = rf_express(sim, episodes=60, seed=7, progress=False)
    c = rf_express(sim, episodes=60, seed=8, progress=False)
    assert torch.equal(a.data.states, b.data.states) and torch.equal(a.data.actions, b.data.actions)
    assert not torch.equal(a.data.actions, c.data.actions)
    # a huge epsilon stops after one episode; history records the clipped stopping value
    s = rf_express(sim, episodes=50, epsilon=1e9, seed=0, progress=False)
    assert s.stopped and s.episodes == 1 and s.history.shape == (1,)
    H = 4
    assert s.stopping_value == pytest.approx(3 * math.e * math.sqrt(H) + H)  # clipped W = H early on


def test_clipped_sampling_ties_are_random_not_action_zero():
    sim = TabularSimulator(chain_mdp(3))
    res = rf_express(sim, episodes=200, sampling="clipped", seed=0, progress=False)
    frac = float(res.data.actions.double().mean())
    assert 0.35 < frac < 0.65  # uniform among ties, not lowest index


@pytest.mark.parametrize("kw, match", [
    (dict(episodes=10, delta=0.0), "delta must lie in"),
    (dict(episodes=10, delta=1.5), "delta must lie in"),
    (dict(episodes=10, epsilon=-1.0), "epsilon must be a finite number > 0"),
    (dict(), "give an episode budget"),
    (dict(episodes=0), "episodes must be a positive integer"),
    (dict(episodes=5, sampling="greedy"), "sampling must be one of"),
])
def test_bad_arguments(kw, match):
    with pytest.raises(InputDataError, match=match):
        rf_express(TabularSimulator(chain_mdp(2)), progress=False, **kw)
