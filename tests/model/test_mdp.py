"""Backward induction, policy evaluation and occupancies against brute-force enumeration."""

import itertools

import pytest
import torch
from hypothesis import given, settings, strategies as st

from robrel_torch import InputDataError, TabularMDP
from robrel_torch.model.mdp import backward_induction, evaluate_policy, occupancy, optimal_return
from robrel_torch.model.mdp import deterministic_occupancy
from robrel_torch.testing import random_mdp, random_policy


def enumerate_deterministic(mdp: TabularMDP, reward: torch.Tensor):
    """Values of every deterministic policy (A^(H*S) of them) by explicit occupancy propagation."""
    H, S, A = mdp.shape
    best = -float("inf")
    values = []
    for flat in itertools.product(range(A), repeat=H * S):
        pol = torch.tensor(flat).reshape(H, S)
        d = torch.zeros(H, S, A, dtype=torch.float64)
        state = mdp.initial.clone()
        for h in range(H):
            for s in range(S):
                d[h, s, pol[h, s]] += state[s]
            if h < H - 1:
                nxt = torch.zeros(S, dtype=torch.float64)
                for s in range(S):
                    nxt += state[s] * mdp.transitions[h, s, pol[h, s]]
                state = nxt
        v = float((d * reward).sum())
        values.append(v)
        best = max(best, v)
    return best, values


@pytest.mark.parametrize("seed,S,A,H", [(0, 2, 2, 3), (1, 3, 2, 2), (2, 2, 3, 2), (3, 3, 2, 3)])
def test_backward_induction_matches_enumeration(seed, S, A, H):
    g = torch.Generator().manual_seed(seed)
    mdp = random_mdp(S, A, H, generator=g)
    mdp = TabularMDP(mdp.transitions, torch.softmax(torch.randn(S, generator=g, dtype=torch.float64), 0))
    r = torch.rand(H, S, A, generator=g, dtype=torch.float64)
    sol = backward_induction(mdp.transitions, mdp.initial, r)
    best, _ = enumerate_deterministic(mdp, r)
    assert abs(float(sol.value) - best) < 1e-12
    # the greedy policy's occupancy attains J*
    assert abs(float((sol.occupancy * r).sum()) - best) < 1e-12
    # V_h(s) = max_a Q_h(s, a), V_H = 0
    assert torch.allclose(sol.V[:-1], sol.Q.max(-1).values)
    assert torch.all(sol.V[-1] == 0)


def test_lowest_index_tie_break():
    mdp = TabularMDP(torch.ones(2, 3, 2, dtype=torch.float64) / 2, torch.tensor([1.0, 0.0], dtype=torch.float64), horizon=3)
    sol = mdp.solve(torch.zeros(3, 2, 3, dtype=torch.float64))
    assert torch.all(sol.policy == 0)


def test_batched_backward_induction_equals_loop():
    g = torch.Generator().manual_seed(5)
    mdps = [random_mdp(4, 3, 3, generator=g) for _ in range(3)]
    P = torch.stack([m.transitions for m in mdps])
    mu = torch.stack([m.initial for m in mdps])
    r = torch.rand(2, 1, 3, 4, 3, generator=g, dtype=torch.float64)  # (2 rewards, broadcast over 3 MDPs)
    sol = backward_induction(P, mu, r)
    assert sol.value.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            single = backward_induction(P[j], mu[j], r[i, 0])
            assert torch.allclose(sol.value[i, j], single.value, atol=1e-13)
            assert torch.allclose(sol.occupancy[i, j], single.occupancy, atol=1e-13)


def test_policy_evaluation_matches_occupancy():
    g = torch.Generator().manual_seed(7)
    mdp = random_mdp(5, 3, 4, generator=g)
    pi = random_policy(5, 3, 4, generator=g)
    r = torch.rand(4, 5, 3, generator=g, dtype=torch.float64)
    d = occupancy(mdp.transitions, mdp.initial, pi)
    ev = evaluate_policy(mdp.transitions, mdp.initial, pi, r)
    assert abs(float(ev.value) - float((d * r).sum())) < 1e-12
    # a deterministic policy evaluates like its one-hot stochastic version
    det = torch.randint(3, (4, 5), generator=g)
    d1 = deterministic_occupancy(mdp.transitions, mdp.initial, det)
    d2 = occupancy(mdp.transitions, mdp.initial, torch.nn.functional.one_hot(det, 3).double())
    assert torch.equal(d1, d2)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), S=st.integers(1, 6), A=st.integers(1, 4), H=st.integers(1, 6))
def test_occupancy_stage_mass_is_one(seed, S, A, H):
    g = torch.Generator().manual_seed(seed)
    mdp = random_mdp(S, A, H, generator=g)
    d = mdp.occupancy(random_policy(S, A, H, generator=g))
    assert torch.allclose(d.sum((-2, -1)), torch.ones(H, dtype=torch.float64), atol=1e-12)
    assert torch.all(d >= 0)


def test_optimal_return_gradient_is_optimal_occupancy():
    g = torch.Generator().manual_seed(11)
    mdp = random_mdp(4, 3, 3, generator=g)
    r = torch.rand(3, 4, 3, generator=g, dtype=torch.float64, requires_grad=True)
    value, occ = optimal_return(r, mdp.transitions, mdp.initial)
    value.backward()
    assert torch.allclose(r.grad, occ)
    # finite differences at a tie-free point (random reward): J* is locally linear
    assert torch.autograd.gradcheck(lambda x: optimal_return(x, mdp.transitions, mdp.initial)[0],
                                    (r.detach().clone().requires_grad_(True),), eps=1e-6, atol=1e-6)


def test_optimal_return_subgradient_inequality():
    """J*(r') >= J*(r) + <d*(r), r' - r> for every r' (convexity, subgradient of appendix F.2)."""
    g = torch.Generator().manual_seed(12)
    mdp = random_mdp(4, 2, 3, generator=g)
    r = torch.rand(3, 4, 2, generator=g, dtype=torch.float64)
    v, occ = optimal_return(r, mdp.transitions, mdp.initial)
    others = torch.rand(200, 3, 4, 2, generator=g, dtype=torch.float64)
    v2, _ = optimal_return(others, mdp.transitions, mdp.initial)
    assert torch.all(v2 >= v + ((others - r) * occ).sum((-3, -2, -1)) - 1e-12)


def test_stationary_transitions_broadcast():
    p = torch.tensor([[[0.5, 0.5]], [[0.0, 1.0]]], dtype=torch.float64)  # (S=2, A=1, S=2)
    mdp = TabularMDP(p, torch.tensor([1.0, 0.0], dtype=torch.float64), horizon=4)
    assert mdp.transitions.shape == (4, 2, 1, 2)


@pytest.mark.parametrize(
    "transitions,initial,match",
    [
        (torch.tensor([[[[0.5, 0.6]]]]), torch.tensor([1.0, 0.0]), "shape"),
        (torch.tensor([[[[1.2, -0.2]], [[0.5, 0.5]]]]), torch.tensor([1.0, 0.0]), r"negative probability -0.2 at h=0, s=0, a=0, s'=1"),
        (torch.tensor([[[[0.5, 0.4]], [[0.5, 0.5]]]]), torch.tensor([1.0, 0.0]), r"h=0, s=0, a=0 sum to 0.9"),
        (torch.tensor([[[[float("nan"), 0.5]], [[0.5, 0.5]]]]), torch.tensor([1.0, 0.0]), "non-finite"),
        (torch.tensor([[[[0.5, 0.5]], [[0.5, 0.5]]]]), torch.tensor([1.0, 0.0, 0.0]), r"initial: expected shape \(2,\)"),
        (torch.tensor([[[[0.5, 0.5]], [[0.5, 0.5]]]]), torch.tensor([0.7, 0.0]), r"initial: probabilities sum to 0\.(7|69999)"),
    ],
)
def test_mdp_validation_errors(transitions, initial, match):
    with pytest.raises(InputDataError, match=match):
        TabularMDP(transitions.double(), initial.double())


def test_stationary_needs_horizon():
    with pytest.raises(InputDataError, match="horizon"):
        TabularMDP(torch.ones(2, 1, 2, dtype=torch.float64) / 2, torch.tensor([1.0, 0.0], dtype=torch.float64))


def test_tie_break_on_many_ties_dense_and_sparse():
    """Integer rewards and deterministic moves tie most Q values; both storages pick the first maximal action."""
    from robrel_torch.model.mdp import SparseTransitions

    g = torch.Generator().manual_seed(11)
    H, S, A = 4, 70, 4
    nxt = torch.randint(0, S, (H, S, A), generator=g)
    P = torch.nn.functional.one_hot(nxt, S).to(torch.float64)
    mu = torch.full((S,), 1.0 / S, dtype=torch.float64)
    r = torch.randint(0, 2, (5, H, S, A), generator=g).to(torch.float64)
    for dyn in (P, SparseTransitions.from_dense(P)):
        sol = backward_induction(dyn, mu, r)
        first = (sol.Q == sol.Q.max(-1, keepdim=True).values).to(torch.int64).argmax(-1)
        assert (sol.Q == sol.Q.max(-1, keepdim=True).values).sum(-1).max() > 1  # ties do occur
        assert torch.equal(sol.policy, first)


@pytest.mark.parametrize("p_batch,v_batch", [((2,), (5, 2)), ((), (4,)), ((3, 2), (2,)), ((1,), (4, 3)), ((2,), (2,)),
                                             ((), ())])
@pytest.mark.parametrize("shared_from", [0, 1 << 40])
def test_continuation_and_propagation_match_einsum_for_every_broadcast(p_batch, v_batch, shared_from, monkeypatch):
    """The stage products against ``einsum`` (float64 sums of S terms: 1e-12): the shared-rows path (the
    vectors only add leading dimensions; forced on here by a zero threshold) and the per-reward products
    give the same values and shapes."""
    import robrel_torch.model.mdp as mdp
    from robrel_torch.model.mdp import _continuation, _stage_propagate

    monkeypatch.setattr(mdp, "SHARED_ROWS_FROM", shared_from)

    g = torch.Generator().manual_seed(7)
    S, A, H = 4, 3, 2
    P = torch.rand(*p_batch, H, S, A, S, generator=g, dtype=torch.float64)
    v = torch.rand(*v_batch, S, generator=g, dtype=torch.float64)
    d = torch.rand(*v_batch, S, A, generator=g, dtype=torch.float64)
    ref_q = torch.einsum("...sat,...t->...sa", P[..., 1, :, :, :], v)
    ref_d = torch.einsum("...sat,...sa->...t", P[..., 1, :, :, :], d)
    got_q, got_d = _continuation(P[..., 1, :, :, :], v), _stage_propagate(P, 1, d)
    assert got_q.shape == ref_q.shape and torch.allclose(got_q, ref_q, atol=1e-12, rtol=0)
    assert got_d.shape == ref_d.shape and torch.allclose(got_d, ref_d, atol=1e-12, rtol=0)


def test_laws_within_the_tolerance_are_renormalised_exactly():
    """Transition rows and an initial law that sum to ``1 +- 5e-7`` (inside ``PROBABILITY_TOLERANCE = 1e-6``) are
    accepted and divided by their sums: every row of the MDP then sums to 1 to rounding, so occupancies keep mass
    1 per stage (a law of mass ``1 + 5e-7`` would give returns off by that factor); ``1 + 2e-6`` is refused."""
    g = torch.Generator().manual_seed(4)
    H, S, A = 3, 4, 2
    P = torch.rand(H, S, A, S, generator=g, dtype=torch.float64)
    P = P / P.sum(-1, keepdim=True)
    mu = torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=torch.float64)
    off = 1 + 5e-7 * torch.where(torch.rand(H, S, A, 1, generator=g) < 0.5, -1.0, 1.0).to(torch.float64)
    mdp = TabularMDP(P * off, mu * (1 + 5e-7))
    assert float((mdp.transitions.sum(-1) - 1).abs().max()) <= 4e-16
    assert abs(float(mdp.initial.sum()) - 1) <= 4e-16
    policy = torch.full((H, S, A), 1.0 / A, dtype=torch.float64)
    assert float((mdp.occupancy(policy).sum((-2, -1)) - 1).abs().max()) <= 1e-15
    with pytest.raises(InputDataError, match="sum to"):
        TabularMDP(P * (1 + 2e-6), mu)
