"""The adaptive PDSM's linear part: comparison rows built from their supports, against FeasibleSet.comparison_rows."""

import pytest
import torch

from robrel_torch import FeasibleSet
from robrel_torch.solvers.linear_part import LinearPart
from robrel_torch.testing import random_problem


@pytest.mark.parametrize("S,trajectory_comparisons,policy_comparisons,storage",
                         [(4, 6, 2, "dense"), (4, 0, 3, "dense"), (30, 40, 0, "sparse"), (30, 40, 1, "sparse")])
def test_linear_part_tabular_rows_match_the_dense_rows(S, trajectory_comparisons, policy_comparisons, storage):
    """The adaptive schedule's comparison rows (built from the supports, sparse or dense) equal
    ``FeasibleSet.comparison_rows`` for a batch of two sets and both bounds."""
    from robrel_torch.solvers.pdsm import _without_demonstrations

    sets = [random_problem(S, 2, 3, seed=s, demonstrations=0, trajectory_comparisons=trajectory_comparisons,
                           policy_comparisons=policy_comparisons).feasible_set for s in (0, 1)]
    fs = _without_demonstrations(FeasibleSet.stack(sets))
    B, P, k, nL = 2, 2, fs.space.dim, fs.n_constraints
    N = P * B
    g = torch.Generator().manual_seed(0)
    lscale = torch.rand(N, nL, generator=g, dtype=torch.float64) + 0.5
    part = LinearPart(fs, lscale, N, k, torch.float64, torch.device("cpu"), P)
    assert (part.sparse is not None) == (storage == "sparse") and (part.dense is not None) == (storage == "dense")
    theta = torch.rand(N, k, generator=g, dtype=torch.float64)
    rows, rhs = fs.comparison_rows()  # (B, nL, k), (B, nL)
    ref = (torch.einsum("bik,pbk->pbi", rows, theta.reshape(P, B, k)) - rhs).reshape(N, nL) / lscale
    got, ctx = part.forward(theta, (P, B))
    assert (got - ref).abs().max() <= 1e-12
    lam = torch.rand(N, nL, generator=g, dtype=torch.float64)
    ref_t = torch.einsum("pbi,bik->pbk", (lam / lscale).reshape(P, B, nL), rows).reshape(N, k)
    assert (part.transpose(ctx, lam) - ref_t).abs().max() <= 1e-12
