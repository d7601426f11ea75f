"""PDHG on CUDA agrees with PDHG on the CPU (and both with the exact LP); skipped without a CUDA device."""

import pytest
import torch

from robrel_torch.solvers.lp import lp_bounds
from robrel_torch.solvers.lp_operator import LPOperator
from robrel_torch.solvers.pdhg import PDHGConfig, pdhg_bounds
from robrel_torch.model.sparse_dynamics import SparseTransitions
from robrel_torch.testing import family_problem

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")

SIZE = dict(S=20, A=3, H=5)


@pytest.mark.parametrize("sparse", [False, True])
def test_operator_cpu_cuda_agree(sparse):
    fs = family_problem("optimal", **SIZE, seed=1).feasible_set
    P = fs.demo_transitions
    dyn = SparseTransitions.from_dense(P) if sparse else P
    cpu = LPOperator(fs, dyn)
    gpu = LPOperator(fs.to("cuda"), dyn.to("cuda"))
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 1, cpu.nx, generator=g, dtype=torch.float64)
    y = torch.randn(2, 1, cpu.ny, generator=g, dtype=torch.float64)
    assert (cpu.forward(x) - gpu.forward(x.cuda()).cpu()).abs().max() <= 1e-12
    assert (cpu.transpose(y) - gpu.transpose(y.cuda()).cpu()).abs().max() <= 1e-12


@pytest.mark.parametrize("family", ["optimal", "features", "dense_random"])
def test_pdhg_cpu_cuda_agree(family):
    """A fixed run (constant step: no accept/reject decisions that rounding could flip) agrees to 1e-5 H;
    the defaults on each device meet the LP's 0.01 H with a valid certificate."""
    pr = family_problem(family, **SIZE, seed=1)
    fs, c, H = pr.feasible_set, pr.c, SIZE["H"]
    fixed = PDHGConfig(step="constant", iterations=512, tol=1e-9, feasibility_tol=1e-9, warn=False)
    a = pdhg_bounds(fs, c, fixed)
    b = pdhg_bounds(fs.to("cuda"), c.cuda(), fixed)
    for ra, rb in zip(a, b):
        assert abs(float(ra.value) - float(rb.value)) <= 1e-5 * H
        assert abs(float(ra.dual_bound) - float(rb.dual_bound)) <= 1e-5 * H
    m, M = (float(r.value) for r in lp_bounds(fs, c))
    for dtype in (torch.float64, torch.float32):
        lo, hi = pdhg_bounds(fs.to("cuda"), c.cuda(), PDHGConfig(dtype=dtype))
        assert abs(float(lo.value) - m) <= 0.01 * H and abs(float(hi.value) - M) <= 0.01 * H
        assert float(lo.dual_bound) <= m + 1e-6 * H and float(hi.dual_bound) >= M - 1e-6 * H
