"""solvers/shared.py: the input checks, the box minimum, power iteration, the primal weight and the restart test,
each against a closed form, brute force or a dense torch equivalent."""

import itertools
import math

import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.solvers.shared import (RESTART_ARTIFICIAL, RESTART_NECESSARY, RESTART_SUFFICIENT, box_min,
                                         check_objective, check_senses, power_iteration, restart_due, sense_signs,
                                         top_singular_pair, update_primal_weight)
from robrel_torch import FeasibleSet
from robrel_torch.testing import random_problem


def test_check_senses_accepts_min_max_and_rejects_others():
    assert check_senses(["max", "min"]) == ("max", "min")
    assert check_senses(iter(["min"])) == ("min",)
    with pytest.raises(InputDataError, match="at least one"):
        check_senses([])
    with pytest.raises(InputDataError, match="'min' or 'max'.*'mean'"):
        check_senses(["min", "mean"])


def test_sense_signs():
    s = sense_signs(("min", "max", "max"), torch.float32, "cpu")
    assert s.dtype == torch.float32 and s.tolist() == [1.0, -1.0, -1.0]


def test_check_objective_shapes_and_broadcast():
    pr = random_problem(3, 2, 2, seed=0, demonstrations=0, trajectory_comparisons=2, policy_comparisons=0)
    fs = pr.feasible_set
    c = check_objective(fs, pr.c.tolist())  # a nested list is accepted
    assert c.dtype == fs.space.dtype and torch.equal(c, pr.c)
    batch = FeasibleSet.stack([fs, fs, fs])
    one = check_objective(batch, pr.c)  # one application for the whole batch
    assert one.shape == (3, 2, 3, 2) and all(torch.equal(one[b], pr.c) for b in range(3))
    with pytest.raises(InputDataError, match=r"c: expected shape \(3, 2, 3, 2\) or \(2, 3, 2\), got \(2, 3, 3\)"):
        check_objective(batch, torch.zeros(2, 3, 3))
    with pytest.raises(InputDataError, match=r"expected shape \(2, 3, 2\), got"):
        check_objective(fs, torch.zeros(1, 2, 3, 2))
    bad = pr.c.clone()
    bad[0, 1, 1] = float("nan")
    with pytest.raises(InputDataError, match="non-finite"):
        check_objective(fs, bad)


def test_box_min_equals_brute_force_over_the_corners():
    # a linear function's minimum over a box is attained at a corner: enumerate all 2^5 corners
    g = torch.Generator().manual_seed(0)
    grad = torch.randn(4, 5, generator=g, dtype=torch.float64)
    lo = -torch.rand(5, generator=g, dtype=torch.float64)
    hi = torch.rand(5, generator=g, dtype=torch.float64)
    corners = torch.tensor(list(itertools.product([0, 1], repeat=5)), dtype=torch.float64)
    pts = lo + corners * (hi - lo)  # (32, 5)
    brute = (grad @ pts.T).min(-1).values
    # tolerance: float64 sums of 5 terms
    assert torch.allclose(box_min(grad, lo, hi), brute, atol=1e-12)


def test_power_iteration_gives_the_largest_singular_value_per_problem():
    g = torch.Generator().manual_seed(1)
    K = torch.randn(3, 6, 4, generator=g, dtype=torch.float64)  # three independent operators
    v = torch.randn(3, 4, generator=g, dtype=torch.float64)
    v = v / v.norm(dim=-1, keepdim=True)
    sigma = power_iteration(lambda x: torch.einsum("lij,lik,lk->lj", K, K, x), v, 300)
    ref = torch.linalg.svdvals(K)[:, 0]
    # 300 iterations on a generic 4x4 K^T K: the gap ratio^300 is far below 1e-8
    assert sigma.shape == (3, 1) and torch.allclose(sigma[:, 0], ref, rtol=1e-8)


def test_top_singular_pair_warm_started_from_its_vector_needs_one_product():
    """The returned unit vector is the top right singular vector: one more product from it gives the same
    singular value (to 1e-10, what 300 iterations reached), and ``||K v|| = sigma``."""
    g = torch.Generator().manual_seed(4)
    K = torch.randn(3, 6, 4, generator=g, dtype=torch.float64)
    normal = lambda x: torch.einsum("lij,lik,lk->lj", K, K, x)  # noqa: E731
    v0 = torch.randn(3, 4, generator=g, dtype=torch.float64)
    sigma, v = top_singular_pair(normal, v0 / v0.norm(dim=-1, keepdim=True), 300)
    again, _ = top_singular_pair(normal, v, 1)
    assert torch.allclose(again, sigma, rtol=1e-10)
    assert torch.allclose(torch.einsum("lij,lj->li", K, v).norm(dim=-1), sigma[:, 0], rtol=1e-10)
    assert torch.allclose(v.norm(dim=-1), torch.ones(3, dtype=torch.float64), rtol=1e-12)


def test_update_primal_weight_is_pdlp_smoothed_geometric_mean():
    omega = torch.tensor([[1.0], [4.0], [2.0], [3.0]], dtype=torch.float64)
    dp = torch.tensor([[2.0], [1.0], [0.0], [1.0]], dtype=torch.float64)
    dd = torch.tensor([[8.0], [9.0], [5.0], [2.0]], dtype=torch.float64)
    mask = torch.tensor([[True], [True], [True], [False]])
    out = update_primal_weight(omega, dp, dd, mask)
    # s = 0.5: sqrt(omega * dd / dp); problem 2 moved no primal distance, problem 3 is masked: both keep omega
    assert torch.allclose(out[:, 0], torch.tensor([math.sqrt(4.0), math.sqrt(36.0), 2.0, 3.0], dtype=torch.float64),
                          rtol=1e-14)
    s = update_primal_weight(omega[:1], dp[:1], dd[:1], smoothing=0.2)
    assert math.isclose(float(s), 4.0 ** 0.2 * 1.0 ** 0.8, rel_tol=1e-14)


def test_update_primal_weight_bounded_change():
    """``max_change`` bounds the move of one update both ways; a move inside the bound is the unbounded one to the
    bit (so the bound changes no iteration path where it does not bind)."""
    omega = torch.tensor([[1.0], [1.0], [2.0], [3.0]], dtype=torch.float64)
    dp = torch.tensor([[1e-4], [1e4], [1.0], [0.0]], dtype=torch.float64)
    dd = torch.tensor([[1e4], [1e-4], [3.0], [1e6]], dtype=torch.float64)
    free = update_primal_weight(omega, dp, dd, smoothing=0.85)
    out = update_primal_weight(omega, dp, dd, smoothing=0.85, max_change=100.0)
    assert float(free[0]) > 1e6 and float(free[1]) < 1e-6  # 1e8 ** 0.85 either way
    assert out[:2, 0].tolist() == [100.0, 0.01]  # bounded at 100x and 1/100x
    assert torch.equal(out[2:], free[2:])  # a move of (3 / 2) ** 0.85 and a zero primal move: unchanged, bitwise
    assert float(out[3]) == 3.0
    assert update_primal_weight(omega, dp, dd, smoothing=0.85, max_change=1.0).tolist() == omega.tolist()


def test_restart_due_criteria():
    last = torch.tensor([1.0, 1.0, 1.0, 1.0, 1.0])
    error = torch.tensor([0.1, 0.5, 0.5, 0.9, 0.9])
    previous = torch.tensor([1.0, 0.4, 0.6, 0.1, 0.1])
    since = torch.tensor([0, 0, 0, 0, 40])
    got = restart_due(error, last, previous, since, iteration=100)
    # sufficient (0.1 <= 0.2); necessary but still falling (0.5 > 0.4 is rising: restart); necessary and falling
    # (0.5 < 0.6: no); neither (0.9); artificial (40 >= 0.36 * 100)
    assert got.tolist() == [True, True, False, False, True]
    assert (RESTART_SUFFICIENT, RESTART_NECESSARY, RESTART_ARTIFICIAL) == (0.2, 0.8, 0.36)
