"""solvers/lp_operator.py: the matrix-free K of the value-variable LP.

- its rows mean what the module says: at ``V`` = the optimal values of ``r`` (numpy backward induction here) the
  Bellman rows are ``<= 0`` with a tight action per state, and the demonstration and comparison rows minus their
  thresholds are the feasible set's own constraint values;
- ``K^T`` is the adjoint of ``K`` (dense matrix built column by column); ``"abs"`` / ``"sq"`` are ``|K|`` / ``K∘K``
  (tabular) or upper bounds of them (features);
- :func:`value_box` against a stage-wise loop and against optimal values of random rewards in the box.

The dense-equals-sparse test was moved here from tests/solvers/test_pdhg.py (it is about this module alone)."""

import numpy as np
import pytest
import torch

from robrel_torch.model.sparse_dynamics import SparseTransitions
from robrel_torch.model import stage_product
from robrel_torch.solvers.lp_operator import LPOperator, value_box
from robrel_torch.testing import random_problem


def test_operator_dense_equals_sparse_and_is_adjoint():
    pr = random_problem(S=20, A=3, H=4, seed=1, demonstrations=2, trajectory_comparisons=4, policy_comparisons=2,
                        successors=2)
    fs = pr.feasible_set
    dense = LPOperator(fs, fs.demo_transitions)
    sparse = LPOperator(fs, SparseTransitions.from_dense(fs.demo_transitions))
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 1, dense.nx, generator=g, dtype=torch.float64)
    y = torch.randn(2, 1, dense.ny, generator=g, dtype=torch.float64)
    Kx, KTy = dense.forward(x), dense.transpose(y)
    assert (Kx - sparse.forward(x)).abs().max() <= 1e-12
    assert (KTy - sparse.transpose(y)).abs().max() <= 1e-12
    assert abs(float((Kx * y).sum() - (x * KTy).sum())) <= 1e-10


def _optimal_values(P, r):
    """``V (H, S)`` of backward induction for ``P (H, S, A, S)``, ``r (H, S, A)`` (numpy, ``V_H = 0``)."""
    H, S, A, _ = P.shape
    V = np.zeros((H + 1, S))
    for h in reversed(range(H)):
        V[h] = (r[h] + P[h] @ V[h + 1]).max(-1)
    return V[:H]


def _dense(op):
    eye = torch.eye(op.nx, dtype=torch.float64).reshape(op.nx, 1, op.nx)
    return op.forward(eye).reshape(op.nx, op.ny).T  # column j = K e_j


CASES = [dict(features=None), dict(features=3)]


@pytest.mark.parametrize("case", CASES)
def test_rows_at_the_optimal_values_are_the_feasible_sets_constraints(case):
    pr = random_problem(4, 3, 3, seed=5, demonstrations=2, trajectory_comparisons=4, policy_comparisons=2, **case)
    fs = pr.feasible_set
    H, S, A = fs.space.shape
    op = LPOperator(fs, fs.demo_transitions)
    theta = fs.space.project(torch.rand(fs.space.dim, dtype=torch.float64, generator=torch.Generator().manual_seed(1)))
    r = fs.space.reward(theta).numpy()
    P = fs.demo_transitions.numpy()
    V = np.stack([_optimal_values(P[d], r) for d in range(op.mD)])  # (mD, H, S)
    x = torch.cat([theta, torch.as_tensor(V).reshape(-1)]).view(1, 1, -1)
    y = op.forward(x)[0, 0].numpy()
    bell = y[: op.nB].reshape(op.mD, H, S, A)
    # float64 backward induction on both sides: 1e-12
    assert bell.max() <= 1e-12 and np.abs(bell.max(-1)).max() <= 1e-12
    t = fs.tensors.thresholds().numpy()
    g = fs.values(theta).detach().numpy()
    assert np.allclose(y[op.nB:] - t, g, atol=1e-12)


@pytest.mark.parametrize("case", CASES)
def test_transpose_is_the_adjoint_and_abs_sq_bound_the_entries(case):
    pr = random_problem(3, 2, 3, seed=6, demonstrations=1, trajectory_comparisons=3, policy_comparisons=1, **case)
    fs = pr.feasible_set
    K = _dense(LPOperator(fs, fs.demo_transitions))
    op = LPOperator(fs, fs.demo_transitions)
    y = torch.randn(2, 1, op.ny, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(op.transpose(y), y @ K, atol=1e-12)
    absK = _dense(LPOperator(fs, fs.demo_transitions, mode="abs"))
    sqK = _dense(LPOperator(fs, fs.demo_transitions, mode="sq"))
    if case["features"] is None:  # exact: every entry of K is one coefficient
        assert torch.allclose(absK, K.abs(), atol=1e-14) and torch.allclose(sqK, K * K, atol=1e-14)
    else:  # |sum_x a_x phi_xj| <= sum_x |a_x| |phi_xj| (and the same for squares of single-term entries)
        assert bool((absK >= K.abs() - 1e-14).all())
    op_abs = LPOperator(fs, fs.demo_transitions, mode="abs")
    assert torch.allclose(op_abs.transpose(y), y @ absK, atol=1e-12)


def test_value_box_against_a_loop_and_optimal_values():
    pr = random_problem(4, 2, 3, seed=7, demonstrations=2, trajectory_comparisons=0, policy_comparisons=0, features=2)
    fs = pr.feasible_set
    sp = fs.space
    H, S, A = sp.shape
    lo, hi = value_box(fs, torch.float64)
    phi = sp.features.numpy()
    corners = np.array([[a, b] for a in (sp.lower[0], sp.upper[0]) for b in (sp.lower[1], sp.upper[1])], dtype=float)
    rvals = np.einsum("hsak,ck->chsa", phi, corners)  # rewards at the box corners (extremes of a linear map)
    exp_lo = [sum(rvals[:, h2].min() for h2 in range(h, H)) for h in range(H)]
    exp_hi = [sum(rvals[:, h2].max() for h2 in range(h, H)) for h in range(H)]
    assert np.allclose(lo.numpy(), exp_lo, atol=1e-14) and np.allclose(hi.numpy(), exp_hi, atol=1e-14)
    g = torch.Generator().manual_seed(2)
    P = fs.demo_transitions.numpy()
    for _ in range(20):  # every optimal value of a reward in the box lies in the stage's range
        th = sp.lower + torch.rand(2, generator=g, dtype=torch.float64) * (sp.upper - sp.lower)
        V = _optimal_values(P[0], sp.reward(th).numpy())
        assert bool((V >= lo.numpy()[:, None] - 1e-12).all()) and bool((V <= hi.numpy()[:, None] + 1e-12).all())


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_column_form_gives_the_rows_values(stage_layout, dtype):
    """The operator's two layouts of the continuation (``model/stage_product.py``) are the same product: ``K x``
    equal to rounding (float64 1e-12, float32 1e-4 on entries of size ~10), against the rows' form and against
    numpy's ``P @ V`` stage by stage."""
    pr = random_problem(S=12, A=3, H=5, seed=2, demonstrations=2, trajectory_comparisons=3, policy_comparisons=1)
    fs = pr.feasible_set
    op = LPOperator(fs, fs.demo_transitions, dtype=dtype)
    x = torch.randn(2, 1, op.nx, dtype=torch.float64, generator=torch.Generator().manual_seed(3)).to(dtype)
    stage_layout(True)
    assert stage_product.column_form(op.P, 2)
    cols = op.forward(x)
    H, S, A = fs.space.shape
    V = x[..., op.k:].reshape(2, 1, op.mD, H, S)[..., 1:, :]
    got = op._cont(V).double().numpy()
    stage_layout(False)
    assert not stage_product.column_form(op.P, 2)
    tol = 1e-12 if dtype == torch.float64 else 1e-4
    assert (cols - op.forward(x)).abs().max() <= tol
    P, Vn = fs.demo_transitions[:, : H - 1].to(dtype).double().numpy(), V.double().numpy()
    want = np.einsum("dhsat,nbdht->nbdhsa", P, Vn)  # sum_s' P[d, h, s, a, s'] V[d, h+1, s']
    assert np.abs(got - want).max() <= tol
