"""Sparse transitions (K successors per (h, s, a)) against the dense path and enumeration."""

import itertools

import pytest
import torch

from robrel_torch.model.mdp import (SparseTransitions, TabularMDP, auto_dynamics, backward_induction,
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
    # 3 successors of 30 states: sparse by density, but below SPARSE_MIN_STATES dense is faster
    assert auto_dynamics(m.transitions) is m.transitions
    assert isinstance(auto_dynamics(m.transitions, min_states=16), SparseTransitions)
    big, _ = _mdp(S=64, H=2, succ=5)
    assert isinstance(auto_dynamics(big.transitions), SparseTransitions)
    assert isinstance(big.dynamics, SparseTransitions)
    crowded, _ = _mdp(S=64, H=2, succ=9)  # 9 > 64 / 8 successors: dense
    assert auto_dynamics(crowded.transitions) is crowded.transitions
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


def test_feasible_set_uses_cached_sparse_dynamics_and_matches_dense():
    """FeasibleSet picks sparse storage for 64 states with 5 successors, caches it, hands it to derived
    sets, and every constraint evaluation (values, jvp, gradient norms) equals the dense definition."""
    from robrel_torch import FeasibleSet
    from robrel_torch.testing import random_problem

    pr = random_problem(64, 2, 3, seed=4, successors=5, demonstrations=2, trajectory_comparisons=6,
                        policy_comparisons=2)
    fs = pr.feasible_set
    dyn = fs.demo_dynamics
    assert isinstance(dyn, SparseTransitions) and fs.demo_dynamics is dyn
    assert torch.equal(dyn.to_dense(), fs.demo_transitions)
    assert FeasibleSet.stack([fs, fs]).demo_dynamics is dyn
    assert FeasibleSet.stack([fs, fs])[1].demo_dynamics is dyn
    assert fs.with_thresholds(torch.zeros(fs.n_constraints)).demo_dynamics is dyn
    assert fs.concat(FeasibleSet(fs.space)).demo_dynamics is dyn
    g = torch.Generator().manual_seed(0)
    theta = torch.rand(3, fs.space.dim, generator=g, dtype=torch.float64)
    r = fs.space.reward(theta).reshape(3, 1, 3, 64, 2)
    jstar, occ = optimal_return(r, fs.demo_transitions, fs.demo_initial)  # dense reference
    expert = torch.einsum("ex,dx->ed", r.reshape(3, -1), fs.demo_expert.reshape(2, -1))
    assert (fs.values(theta)[:, :2] - (jstar - expert - fs.demo_t)).abs().max() <= 1e-12
    w = torch.randn(3, fs.space.dim, generator=g, dtype=torch.float64)
    ref = torch.einsum("ex,edx->ed", w, (occ - fs.demo_expert).reshape(3, 2, -1))
    assert (fs.jvp(theta, w)[:, :2] - ref).abs().max() <= 1e-12
    dense = fs.with_dynamics(False)
    assert dense.demo_dynamics is fs.demo_transitions and fs.demo_dynamics is dyn
    assert (dense.values(theta) - fs.values(theta)).abs().max() <= 1e-12
    assert isinstance(fs.with_dynamics(False).with_dynamics(True).demo_dynamics, SparseTransitions)
    assert fs.with_dynamics(None).demo_dynamics is dyn
    # moving the tensors (a new transition tensor) refreshes the cache
    moved = fs.to(dtype=torch.float32)
    assert isinstance(moved.demo_dynamics, SparseTransitions) and moved.demo_dynamics.dtype == torch.float32


def test_pdsm_and_pdhg_on_sparse_dynamics_match_the_lp():
    """Both first-order solvers run the sparse path (64 states, 5 successors) and agree with the LP to 0.01 H."""
    from robrel_torch.solvers.lp import lp_bound
    from robrel_torch.solvers.pdhg import pdhg_bounds
    from robrel_torch.solvers.pdsm import pdsm_bounds

    from robrel_torch.testing import random_problem

    H = 3
    pr = random_problem(64, 2, H, seed=5, successors=5, demonstrations=2, trajectory_comparisons=10,
                        policy_comparisons=3)
    fs, c = pr.feasible_set, pr.c
    assert isinstance(fs.demo_dynamics, SparseTransitions)
    m, M = float(lp_bound(fs, c, "min").value), float(lp_bound(fs, c, "max").value)
    for lo, hi in (pdsm_bounds(fs, c), pdhg_bounds(fs, c)):
        assert lo.status == "converged" and hi.status == "converged"
        assert abs(float(lo.value) - m) <= 0.01 * H and abs(float(hi.value) - M) <= 0.01 * H
        assert float(lo.dual_bound) <= m + 1e-9 and float(hi.dual_bound) >= M - 1e-9


@pytest.mark.parametrize("path", ["grad", "dtype", "broadcast"])
def test_the_gather_fallback_matches_the_dense_products(path):
    """``continuation`` and ``propagate`` leave the CSR path for the gather/scatter one when autograd runs through
    them, when the vector's dtype is not the law's, or when the batch shapes only broadcast: each against the dense
    ``sum_s' p(s'|s,a) v(s')`` and ``sum_{s,a} d(s,a) p(.|s,a)`` (einsum), to 1e-12 (float64) or 1e-6 (float32)."""
    m, g = _mdp()
    sp, P = m.sparse(), m.transitions
    v = torch.rand(2, 30, generator=g, dtype=torch.float64)
    d = torch.rand(2, 30, 3, generator=g, dtype=torch.float64)
    tol = 1e-12
    if path == "grad":
        v.requires_grad_(True)
        d.requires_grad_(True)
    elif path == "dtype":
        v, d, tol = v.float(), d.float(), 1e-6
    if path == "broadcast":  # a batch of 2 laws against one vector
        sp = SparseTransitions(sp.index.unsqueeze(0).expand(2, *sp.index.shape),
                                  sp.prob.unsqueeze(0).expand(2, *sp.prob.shape), sp.n_states)
        P = P.unsqueeze(0).expand(2, *P.shape)
        v, d = v[:1], d[:1]
    for h in range(4):
        want_c = torch.einsum("...sat,...t->...sa", P[..., h, :, :, :].to(v.dtype), v)
        want_p = torch.einsum("...sat,...sa->...t", P[..., h, :, :, :].to(d.dtype), d)
        assert float((sp.continuation(h, v) - want_c).detach().abs().max()) <= tol
        assert float((sp.propagate(h, d) - want_p).detach().abs().max()) <= tol
