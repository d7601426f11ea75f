"""Empirical occupancies (Eq. 7) and transition estimates against loop references."""

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from robrel_torch.errors import InputDataError
from robrel_torch.finite_sample.estimation import (
    TrajectoryData, empirical_occupancy, estimate_initial, estimate_mdp, estimate_transitions, transition_counts,
)
from robrel_torch.finite_sample.forward_model import TabularSimulator
from robrel_torch.testing import random_mdp, random_policy


def _setup(seed=0, S=4, A=3, H=3):
    g = torch.Generator().manual_seed(seed)
    mdp = random_mdp(S, A, H, generator=g)
    pol = random_policy(S, A, H, generator=g)
    return mdp, pol, g


def _loop_counts(states, actions, shape):
    H, S, A = shape
    c = np.zeros((H, S, A), dtype=np.int64)
    for j in range(states.shape[0]):
        for h in range(H):
            c[h, int(states[j, h]), int(actions[j, h])] += 1
    return c


def test_counts_match_loop_reference_and_mass_one():
    mdp, pol, g = _setup()
    data = TabularSimulator(mdp).rollouts(pol, 257, generator=g)
    est = empirical_occupancy(data, shape=mdp.shape)
    ref = _loop_counts(data.states, data.actions, mdp.shape)
    np.testing.assert_array_equal(est.counts.numpy(), ref)
    assert est.n == 257
    torch.testing.assert_close(est.occupancy.sum((-2, -1)), torch.ones(mdp.H, dtype=torch.float64), rtol=0, atol=1e-15)


def test_batched_datasets_equal_one_by_one():
    mdp, pol, g = _setup(1)
    sim = TabularSimulator(mdp)
    ds = [sim.rollouts(pol, 40, generator=g) for _ in range(5)]
    batch = TrajectoryData(torch.stack([d.states for d in ds]).reshape(5, 1, 40, mdp.H),
                           torch.stack([d.actions for d in ds]).reshape(5, 1, 40, mdp.H))
    est = empirical_occupancy(batch, shape=mdp.shape)
    assert est.occupancy.shape == (5, 1) + mdp.shape
    for b, d in enumerate(ds):
        torch.testing.assert_close(est.occupancy[b, 0], empirical_occupancy(d, shape=mdp.shape).occupancy)


def test_unbiased():
    # mean of B independent estimates of size n vs the exact occupancy: within 5 standard errors
    mdp, pol, g = _setup(2)
    B, n = 400, 25
    d = TabularSimulator(mdp).rollouts(pol, B * n, generator=g)
    est = empirical_occupancy(TrajectoryData(d.states.reshape(B, n, -1), d.actions.reshape(B, n, -1)), shape=mdp.shape)
    exact = mdp.occupancy(pol)
    mean = est.occupancy.mean(0)
    se = (exact * (1 - exact) / (B * n)).sqrt().clamp_min(1e-12)
    assert ((mean - exact).abs() <= 5 * se + 1e-12).all()


def _sup_reference(diff):
    """sup_{r in [0,1]^X} |<diff, r>| by two LPs (independent of the closed form)."""
    c = diff.reshape(-1).numpy()
    bounds = [(0.0, 1.0)] * c.size
    hi = -linprog(-c, bounds=bounds, method="highs").fun
    lo = linprog(c, bounds=bounds, method="highs").fun
    return max(hi, -lo)


def test_sup_error_shrinks_like_inverse_sqrt_n():
    mdp, pol, g = _setup(3, S=5, A=3, H=4)
    exact = mdp.occupancy(pol)
    sim = TabularSimulator(mdp)
    ns = [100, 400, 1600, 6400]
    errs = []
    for n in ns:
        vals = []
        for _ in range(8):
            diff = empirical_occupancy(sim.rollouts(pol, n, generator=g), shape=mdp.shape).occupancy - exact
            closed = float(diff.clamp_min(0).sum())  # sum_h sum_{s,a} max(0, d_hat - d)
            assert closed == pytest.approx(_sup_reference(diff), abs=1e-9)
            vals.append(closed)
        errs.append(float(np.mean(vals)))
    scaled = np.array(errs) * np.sqrt(ns)
    # sqrt(n) * error is roughly constant (within a factor 1.6), and the error falls 8x over 64x more data (>= 5x)
    assert scaled.max() / scaled.min() < 1.6, scaled
    assert errs[0] / errs[-1] > 5, errs


def test_transition_counts_and_unvisited_rule():
    mdp, pol, g = _setup(4)
    H, S, A = mdp.shape
    data = TabularSimulator(mdp).rollouts(pol, 300, generator=g)
    c = transition_counts(data, shape=mdp.shape)
    ref = np.zeros((H, S, A, S), dtype=np.int64)
    for j in range(300):
        for h in range(H):
            nxt = int(data.states[j, h + 1]) if h < H - 1 else int(data.final_states[j])
            ref[h, int(data.states[j, h]), int(data.actions[j, h]), nxt] += 1
    np.testing.assert_array_equal(c.numpy(), ref)
    est = estimate_transitions(c)
    torch.testing.assert_close(est.transitions.sum(-1), torch.ones(H, S, A, dtype=torch.float64))
    unvisited = est.visits == 0
    assert torch.all(est.transitions[unvisited] == 1.0 / S)
    vis = ~unvisited
    torch.testing.assert_close(est.transitions[vis], c[vis].double() / c[vis].sum(-1, keepdim=True).double())
    # without final states, stage H-1 is unobserved and uniform
    c2 = transition_counts(TrajectoryData(data.states, data.actions), shape=mdp.shape)
    assert int(c2[H - 1].sum()) == 0 and torch.equal(c2[: H - 1], c[: H - 1])


def test_estimate_mdp_converges():
    mdp, _, g = _setup(5, S=3, A=2, H=3)
    H, S, A = mdp.shape
    uniform = torch.full((H, S, A), 1.0 / A, dtype=torch.float64)
    data = TabularSimulator(mdp).rollouts(uniform, 20000, generator=g)
    est = estimate_mdp(data, shape=mdp.shape)
    reach = mdp.occupancy(uniform) > 0.05
    assert (est.transitions - mdp.transitions).abs().sum(-1)[reach].max() < 0.1
    torch.testing.assert_close(estimate_initial(data, n_states=S), mdp.initial)


@pytest.mark.parametrize("states, actions, match", [
    (torch.zeros(0, 3, dtype=torch.long), torch.zeros(0, 3, dtype=torch.long), "zero trajectories"),
    (torch.zeros(2, 4, dtype=torch.long), torch.zeros(2, 4, dtype=torch.long), "longer than the horizon H=3"),
    (torch.zeros(2, 2, dtype=torch.long), torch.zeros(2, 2, dtype=torch.long), "shorter than the horizon H=3"),
    (torch.tensor([[0, 9, 1]]), torch.zeros(1, 3, dtype=torch.long), "state 9 in trajectory 0 at step 1 is outside"),
    (torch.zeros(1, 3, dtype=torch.long), torch.tensor([[0, 0, -1]]), "action -1 .* outside"),
])
def test_bad_datasets(states, actions, match):
    with pytest.raises(InputDataError, match=match):
        empirical_occupancy(TrajectoryData(states, actions, name="D1"), shape=(3, 4, 2))


def test_bad_shapes():
    with pytest.raises(InputDataError, match="same shape"):
        TrajectoryData(torch.zeros(2, 3, dtype=torch.long), torch.zeros(2, 4, dtype=torch.long))
    with pytest.raises(InputDataError, match="integer"):
        TrajectoryData(torch.full((2, 3), 0.5), torch.zeros(2, 3, dtype=torch.long))
