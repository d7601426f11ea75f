"""robrel_torch.testing.random_problems: seeded generators, checked against numpy brute force.

References: a numpy forward pass for occupancies, enumeration of every deterministic policy for the
optimal return J*, Monte Carlo counts for the sampler, closed forms for the chain.
"""


import numpy as np
import pytest
import torch

from robrel_torch.testing.random_problems import (chain_mdp, random_mdp, random_policy, random_problem,
                                                  sample_trajectories)
from np_reference import brute_optimal_return, np_occupancy


def test_random_mdp_is_a_seeded_valid_mdp():
    m = random_mdp(4, 3, 2, generator=torch.Generator().manual_seed(5))
    m2 = random_mdp(4, 3, 2, generator=torch.Generator().manual_seed(5))
    assert torch.equal(m.transitions, m2.transitions) and torch.equal(m.initial, m2.initial)
    assert m.shape == (2, 4, 3) and m.transitions.dtype == torch.float64
    # 1e-12: float64 normalisation of 4 entries
    torch.testing.assert_close(m.transitions.sum(-1), torch.ones(2, 4, 3, dtype=torch.float64), atol=1e-12, rtol=0)
    assert (m.transitions >= 0).all()
    assert sorted(m.initial.tolist()) == [0.0, 0.0, 0.0, 1.0]  # a one-hot initial state
    m3 = random_mdp(4, 3, 2, generator=torch.Generator().manual_seed(6))
    assert not torch.equal(m.transitions, m3.transitions)


def test_successors_limits_the_support_exactly():
    m = random_mdp(6, 2, 3, generator=torch.Generator().manual_seed(0), successors=2)
    assert ((m.transitions > 0).sum(-1) == 2).all()
    torch.testing.assert_close(m.transitions.sum(-1), torch.ones(3, 6, 2, dtype=torch.float64), atol=1e-12, rtol=0)


def test_chain_reaching_the_end_under_uniform_play_is_two_to_minus_k():
    K = 4
    m = chain_mdp(K)
    assert m.shape == (K + 1, K + 1, 2)
    d = np_occupancy(m.transitions.numpy(), m.initial.numpy(), np.full((K + 1, K + 1, 2), 0.5))
    # state K at the last stage needs K consecutive 'right' moves: probability 2^-K (closed form)
    assert d[K, K].sum() == pytest.approx(2.0 ** -K, abs=1e-15)


def test_random_policy_stochastic_and_deterministic():
    g = torch.Generator().manual_seed(1)
    pi = random_policy(3, 4, 2, generator=g)
    torch.testing.assert_close(pi.sum(-1), torch.ones(2, 3, dtype=torch.float64), atol=1e-12, rtol=0)
    det = random_policy(3, 4, 2, generator=g, deterministic=True)
    assert ((det == 0) | (det == 1)).all() and (det.sum(-1) == 1).all()


def test_sample_trajectories_frequencies_match_the_occupancy():
    g = torch.Generator().manual_seed(2)
    m = random_mdp(3, 2, 3, generator=g)
    pi = random_policy(3, 2, 3, generator=g)
    n = 20000
    st, ac = sample_trajectories(m, pi, n, generator=g)
    assert st.shape == ac.shape == (n, 3) and st.dtype == torch.int64
    freq = np.zeros((3, 3, 2))
    for h in range(3):
        np.add.at(freq[h], (st[:, h].numpy(), ac[:, h].numpy()), 1.0 / n)
    want = np_occupancy(m.transitions.numpy(), m.initial.numpy(), pi.numpy())
    # Monte Carlo: standard error <= 0.5 / sqrt(n) = 0.0035; 5 sigma = 0.018
    np.testing.assert_allclose(freq, want, atol=0.018)


def test_random_problem_target_satisfies_every_constraint_by_brute_force():
    H, S, A = 2, 2, 2
    pr = random_problem(S, A, H, seed=3, demonstrations=2, trajectory_comparisons=4, policy_comparisons=2,
                        linear_feedback=3, slack=0.2)
    fs = pr.feasible_set
    assert fs.counts == (2, 4, 2, 3)
    r = pr.theta_star.reshape(H, S, A).numpy()
    assert ((r >= 0) & (r <= 1)).all()
    for i in range(2):  # demonstration: J*(r*) - <d_E, r*> <= t, with an optimal expert the gap is 0
        P, mu = fs.demo_transitions[i].numpy(), fs.demo_initial[i].numpy()
        gap = brute_optimal_return(P, mu, r) - float((fs.demo_expert[i].numpy() * r).sum())
        assert abs(gap) <= 1e-12  # float64 sums of 8 terms
        assert 0 <= float(fs.demo_t[i]) <= 0.2 * H
    flat = r.reshape(-1)
    for i in range(4):  # trajectory comparison: G(rej) - G(pref) <= t, with margin u in [0, slack H]
        G = lambda idx: float(flat[idx.numpy()].sum())
        u = float(fs.tc_t[i]) - (G(fs.tc_rejected[i]) - G(fs.tc_preferred[i]))
        assert -1e-12 <= u <= 0.2 * H + 1e-12
    for i in range(2):
        u = float(fs.pc_t[i]) - float((fs.pc_coef[i].numpy() * r).sum())
        assert -1e-12 <= u <= 0.2 * H + 1e-12
    rows = fs.lf_coef.numpy()
    np.testing.assert_allclose(np.linalg.norm(rows, axis=1), 1.0, atol=1e-12)
    u = fs.lf_t.numpy() - rows @ pr.theta_star.numpy()
    assert (u >= -1e-12).all() and (u <= 0.2 + 1e-12).all()
    assert bool(fs.contains(pr.theta_star))
    # c = d1 - d2 of two occupancies: each sums to 1 per stage
    torch.testing.assert_close(pr.d_pi1.sum((-1, -2)), torch.ones(H, dtype=torch.float64), atol=1e-12, rtol=0)
    torch.testing.assert_close(pr.c, pr.d_pi1 - pr.d_pi2)


def test_random_problem_features_and_determinism():
    a = random_problem(3, 2, 2, seed=4, features=3)
    b = random_problem(3, 2, 2, seed=4, features=3)
    assert a.feasible_set.space.dim == 3 and not a.feasible_set.space.is_tabular
    phi = a.feasible_set.space.features
    assert phi.shape == (2, 3, 2, 3) and (phi >= 0).all() and (phi <= 1 / 3).all()
    assert torch.equal(a.theta_star, b.theta_star) and torch.equal(a.d_pi1, b.d_pi1)
    assert torch.equal(a.feasible_set.tc_t, b.feasible_set.tc_t)
    assert bool(a.feasible_set.contains(a.theta_star))


def test_the_generators_do_not_depend_on_torchs_default_dtype():
    """``torch.rand(1, generator=g)`` draws in the default dtype, and a float64 draw takes more of the stream: with
    ``torch.set_default_dtype(torch.float64)`` every later number differed.  The draws are float32 explicitly now,
    so a seed gives the same problem (the one it always gave under torch's float32 default) either way."""
    import torch

    from robrel_torch.testing.families import family_problem

    def draw():
        return [random_problem(5, 3, 4, seed=s, successors=2, linear_feedback=1) for s in range(3)] + \
               [family_problem("optimal", 8, 3, 4, seed=0)]

    before = torch.get_default_dtype()
    try:
        torch.set_default_dtype(torch.float32)
        a = draw()
        torch.set_default_dtype(torch.float64)
        b = draw()
    finally:
        torch.set_default_dtype(before)
    for x, y in zip(a, b):
        assert torch.equal(x.feasible_set.tensors.thresholds(), y.feasible_set.tensors.thresholds())
        assert torch.equal(x.feasible_set.demo_transitions, y.feasible_set.demo_transitions)
        assert torch.equal(x.d_pi1, y.d_pi1)
