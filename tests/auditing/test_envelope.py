"""auditing/envelope.py: differentiable_bounds' values against the exact LP (scipy HiGHS) and its envelope gradients
against central finite differences of the LP's m and M; the shape check."""

import pytest
import torch

from robrel_torch import FeasibleSet
from robrel_torch.auditing.envelope import differentiable_bounds
from robrel_torch.errors import InputDataError
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.testing import random_problem


def _mM(fs, c):
    return float(lp_bound(fs, c, "min").value), float(lp_bound(fs, c, "max").value)


def test_gradients_match_finite_differences_of_the_lp():
    pr = random_problem(4, 2, 3, seed=3, demonstrations=1, trajectory_comparisons=3, policy_comparisons=1)
    fs = pr.feasible_set
    g = torch.Generator().manual_seed(0)
    # a generic application (no zero entry of c, where a tabular m has a kink: any r_j minimises there)
    d1 = (pr.d_pi1 + 0.1 * torch.rand(pr.c.shape, generator=g, dtype=torch.float64)).requires_grad_(True)
    d2 = pr.d_pi2.clone().requires_grad_(True)
    c = (d1 - d2).detach()
    m, M = differentiable_bounds(fs, d1, d2, method="lp")
    m_ref, M_ref = _mM(fs, c)
    assert float(m.detach()) == pytest.approx(m_ref, abs=1e-9) and float(M.detach()) == pytest.approx(M_ref, abs=1e-9)
    (2.0 * m - 0.5 * M).backward()
    # m and M are piecewise linear in c: a central difference with eps = 1e-4 is exact off a kink; HiGHS' 1e-9
    # optimum accuracy over 2 eps gives ~1e-5, hence the 1e-4 tolerance
    eps = 1e-4
    for _ in range(3):
        dc = torch.randn(pr.c.shape, generator=g, dtype=torch.float64)
        mp, Mp = _mM(fs, c + eps * dc)
        mn, Mn = _mM(fs, c - eps * dc)
        fd = (2.0 * (mp - mn) - 0.5 * (Mp - Mn)) / (2 * eps)
        assert float((d1.grad * dc).sum()) == pytest.approx(fd, abs=1e-4)
        assert float((d2.grad * dc).sum()) == pytest.approx(-fd, abs=1e-4)


def test_batched_bounds_and_gradients_are_per_problem():
    a = random_problem(3, 2, 2, seed=1, demonstrations=0, trajectory_comparisons=2, policy_comparisons=1)
    b = random_problem(3, 2, 2, seed=2, demonstrations=0, trajectory_comparisons=3, policy_comparisons=0)
    fs = FeasibleSet.stack([a.feasible_set, b.feasible_set])  # different counts: padded
    g = torch.Generator().manual_seed(1)
    d1 = (torch.stack([a.d_pi1, b.d_pi1]) + 0.1 * torch.rand(2, 2, 3, 2, generator=g, dtype=torch.float64))
    d1.requires_grad_(True)
    d2 = torch.stack([a.d_pi2, b.d_pi2])
    cs = (d1 - d2).detach()
    m, M = differentiable_bounds(fs, d1, d2, method="lp")
    assert m.shape == (2,)
    for i, pr in enumerate((a, b)):
        m_ref, M_ref = _mM(pr.feasible_set, cs[i])
        assert float(m[i].detach()) == pytest.approx(m_ref, abs=1e-9) and float(M[i].detach()) == pytest.approx(M_ref, abs=1e-9)
    m[1].backward()
    assert bool((d1.grad[0] == 0).all())  # problem 0's occupancy does not affect m[1]
    r_min = lp_bound(b.feasible_set, cs[1], "min").reward
    # the gradient is the minimiser; it is unique for this generic c, so HiGHS returns the same vertex
    assert torch.allclose(d1.grad[1], r_min, atol=1e-7)


def test_shape_mismatch_raises():
    pr = random_problem(3, 2, 2, seed=0, demonstrations=0, trajectory_comparisons=2, policy_comparisons=0)
    with pytest.raises(InputDataError, match=r"d_pi2: expected shape \(2, 3, 2\), got \(3, 2\)"):
        differentiable_bounds(pr.feasible_set, pr.d_pi1, pr.d_pi2[0])
