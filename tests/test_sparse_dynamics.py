"""Sparse transitions (K successors per (h, s, a)) against the dense path and enumeration."""

import itertools

import pytest
import torch

from robrel_torch.mdp import (SparseTransitions, TabularMDP, auto_dynamics, backward_induction,
                              deterministic_occupancy, evaluate_policy, occupancy, optimal_return)
from robrel_torch.testing import random_mdp, random_policy


def _mdp(S=30, A=3, H=5, succ=3, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return random_mdp(S, A, H, generator=g, successors=succ, dtype=dtype), g


def test_round_trip_and_auto_choice():
    m, _ = _mdp()
    sp = m.sparse()
    assert sp.k == 3 and sp.shape == m.transitions.shape
    assert torch.equal(sp.to_dense(), m.transitions)
    assert isinstance(auto_dynamics(m.transitions), SparseTransitions)
    assert isinstance(m.dynamics, SparseTransitions)
    dense, _ = _mdp(S=8, succ=None)
    assert auto_dynamics(dense.transitions) is dense.transitions


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_backward_induction_and_occupancy_match_dense(dtype):
    m, g = _mdp(dtype=dtype)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    sp = m.sparse()
    r = torch.rand(4, 5, 30, 3, generator=g).to(dtype)
    a = backward_induction(m.transitions, m.initial, r)
    b = backward_induction(sp, m.initial, r)
    assert (a.V - b.V).abs().max() <= tol and (a.Q - b.Q).abs().max() <= tol
    assert torch.equal(a.policy, b.policy)
    assert (a.occupancy - b.occupancy).abs().max() <= tol
    pol = random_policy(30, 3, 5, generator=g, dtype=dtype)
    assert (occupancy(m.transitions, m.initial, pol) - occupancy(sp, m.initial, pol)).abs().max() <= tol
    det = torch.randint(3, (5, 30), generator=g)
    assert (deterministic_occupancy(m.transitions, m.initial, det)
            - deterministic_occupancy(sp, m.initial, det)).abs().max() <= tol
    ea, eb = evaluate_policy(m.transitions, m.initial, pol, r), evaluate_policy(sp, m.initial, pol, r)
    assert (ea.V - eb.V).abs().max() <= tol


def test_batched_sparse_and_optimal_return_gradient():
    mdps = [_mdp(seed=s)[0] for s in range(3)]
    P = torch.stack([m.transitions for m in mdps])
    mu = torch.stack([m.initial for m in mdps])
    sp = SparseTransitions.from_dense(P)
    r = torch.rand(2, 1, 5, 30, 3, dtype=torch.float64, requires_grad=True)
    v1, o1 = optimal_return(r, P, mu)
    v2, o2 = optimal_return(r, sp, mu)
    assert v1.shape == (2, 3) and (v1 - v2).abs().max() <= 1e-12 and (o1 - o2).abs().max() <= 1e-12
    (g2,) = torch.autograd.grad(v2.sum(), r)
    assert (g2 - o2.sum(1, keepdim=True)).abs().max() <= 1e-12


def test_against_enumeration_of_deterministic_policies():
    S, A, H = 4, 2, 3
    m, g = _mdp(S=S, A=A, H=H, succ=2, seed=3)
    sp = m.sparse()
    r = torch.rand(H, S, A, generator=g, dtype=torch.float64)
    best = -float("inf")
    for acts in itertools.product(range(A), repeat=H * S):
        pol = torch.tensor(acts).reshape(H, S)
        best = max(best, float((deterministic_occupancy(sp, m.initial, pol) * r).sum()))
    assert abs(float(backward_induction(sp, m.initial, r).value) - best) <= 1e-12


def test_tabular_mdp_behaviour_unchanged():
    m, g = _mdp()
    r = torch.rand(5, 30, 3, generator=g, dtype=torch.float64)
    assert isinstance(m.transitions, torch.Tensor)
    sol = m.solve(r)
    assert sol.V.shape == (6, 30)
    assert isinstance(TabularMDP(m.transitions, m.initial).transitions, torch.Tensor)
