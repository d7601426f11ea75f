"""robrel_torch.finite_sample.synthetic_problem: the hidden reward satisfies every feedback with the margin;
the sampled data follows the problem's policies.

References: numpy forward-pass occupancies, enumeration of deterministic policies for J*, Monte Carlo
frequencies.
"""


import numpy as np
import torch

from robrel_torch.finite_sample.synthetic_problem import synthetic_problem
from np_reference import brute_optimal_return, np_occupancy


def test_theta_star_satisfies_every_constraint_with_the_margin():
    H, S, A, margin = 2, 3, 2, 0.3
    pr = synthetic_problem(S, A, H, seed=1, demonstrations=2, trajectory_comparisons=3, policy_comparisons=2,
                           margin=margin)
    r = pr.space.reward(pr.theta_star).numpy()
    for m, e, t in zip(pr.demo_mdps, pr.experts, pr.demo_t):
        P, mu = m.transitions.numpy(), m.initial.numpy()
        J_e = float((np_occupancy(P, mu, np.eye(A)[e.numpy()]) * r).sum())  # experts are (H, S) actions
        assert abs(brute_optimal_return(P, mu, r) - J_e) <= 1e-12  # the expert is optimal (float64 sums)
        assert t == margin
    tc = pr.trajectory_comparisons
    for i in range(3):
        g = lambda st, ac: float(r[np.arange(H), st.numpy(), ac.numpy()].sum())
        gap = g(tc.rejected_states[i], tc.rejected_actions[i]) - g(tc.preferred_states[i], tc.preferred_actions[i])
        assert gap <= 0 and abs(float(tc.t[i]) - (gap + margin)) <= 1e-12
    for (p, q), t in zip(pr.pc_policies, pr.pc_t):
        P, mu = pr.mdp.transitions.numpy(), pr.mdp.initial.numpy()
        Jp = float((np_occupancy(P, mu, p.numpy()) * r).sum())
        Jq = float((np_occupancy(P, mu, q.numpy()) * r).sum())
        assert Jp >= Jq and abs(t - (margin - (Jp - Jq))) <= 1e-12
    # so every constraint value of the exact set is <= -margin (equal for demonstrations); 1e-9: solver-free
    # float64 arithmetic through the feasible set's own evaluation
    v = pr.exact_feasible_set().values(pr.theta_star)
    assert v.shape == (2 + 3 + 2,) and (v <= -margin + 1e-9).all()
    torch.testing.assert_close(v[:2], torch.full((2,), -margin, dtype=torch.float64), atol=1e-9, rtol=0)
    d1, d2 = pr.exact_occupancies()
    np.testing.assert_allclose(d1.numpy(), np_occupancy(pr.mdp.transitions.numpy(), pr.mdp.initial.numpy(),
                                                        pr.pi1.numpy()), atol=1e-12)


def test_sample_is_seeded_and_follows_the_policies():
    pr = synthetic_problem(3, 2, 2, seed=0)
    a, b, c = pr.sample(4000, seed=7), pr.sample(4000, seed=7), pr.sample(4000, seed=8)
    assert torch.equal(a.d1.states, b.d1.states) and not torch.equal(a.d1.states, c.d1.states)
    assert a.d1.states.shape == (4000, 2) and a.d1.name == "D1" and a.d2.name == "D2"
    assert len(a.demonstrations) == 1 and a.demonstrations[0].episodes == 4000
    assert pr.sample(10, episodes=3).demonstrations[0].episodes == 3
    assert len(a.policy_comparisons) == 1 and a.policy_comparisons[0].t == pr.pc_t[0]
    assert a.trajectory_comparisons is pr.trajectory_comparisons
    freq = np.zeros((2, 3, 2))
    for h in range(2):
        np.add.at(freq[h], (a.d1.states[:, h].numpy(), a.d1.actions[:, h].numpy()), 1 / 4000)
    want = pr.exact_occupancies()[0].numpy()
    # Monte Carlo: standard error <= 0.5 / sqrt(4000) = 0.008; 5 sigma = 0.04
    np.testing.assert_allclose(freq, want, atol=0.04)
