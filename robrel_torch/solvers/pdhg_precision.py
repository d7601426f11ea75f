"""Which precision PDHG iterates in, and the float64 check that decides whether its answer stands.

On the CPU an iteration of PDHG is a few passes over the constraint matrix and the iterates, so it is
bound by memory traffic: float32 halves the bytes of every vector and cuts the explicit CSR matrix
from 12 to 8 bytes a non-zero.  The tolerances are ``2e-3 H`` (violation) and ``5e-3 H`` (gap), some
four orders of magnitude above float32's rounding on values of order ``H``, so float32 iterations
reach them.  What must not be float32 is the answer: :func:`~robrel_torch.solvers.pdhg.pdhg_bounds`
re-evaluates the returned reward's value and exact violation and the dual point's weak-duality bound
in the feasible set's dtype, and :func:`missing_members` checks those float64 figures against the
stopping rule; the members of a converged float32 run that fail it are solved again in float64 (only
those: the others keep their float32 answer).

Measured (``benchmarks/bench_families.py --dtypes auto,float64``: both in the same run, one thread,
this 2-core machine, loaded; ``families_50_auto.json``, ``families_auto.json``): over the seven families
at (50, 4, 10), (100, 5, 20) and (200, 5, 20), float32 iterations reached the tolerances faster in 19 of
21 solves (median 1.26x, 0.82x to 2.86x; dense dynamics gain most).  The two slower ones, ``near_optimal``
and ``tight`` at (100, 5, 20), took 30% more iterations: rounding changes the iterates' path, not
whether they get there.  Every dual bound stayed valid and every error within 4.8e-3 H.  At (25, 4, 10)
the two were within noise of each other (0.6x to 3.3x over 12 solves), so from there down the set's
dtype is kept.
"""

from __future__ import annotations

from typing import Sequence

import torch

from ..model.feasible_set import FeasibleSet
from .result import BoundResult, Status

__all__ = ["FLOAT32_FROM", "iteration_dtype", "missing_members"]

#: ``dtype=None``: float32 iterations from this many Bellman rows per problem (demonstrations x H x S x A;
#: (50, 4, 10) with two demonstrations has 4,000, (25, 4, 10) 2,000), the feasible set's dtype below.  The rows are the
#: same for every member of a batch, so a member iterates in the same precision alone and in a batch.
FLOAT32_FROM = 1 << 11


def iteration_dtype(fs: FeasibleSet, dtype: torch.dtype | None) -> torch.dtype:
    """The dtype PDHG iterates in: ``dtype`` where given, else float32 for a float64 set with at least
    :data:`FLOAT32_FROM` Bellman rows, else the set's dtype."""
    if dtype is not None:
        return dtype
    own = fs.space.dtype
    H, S, A = fs.space.shape
    if own == torch.float64 and fs.n_demonstrations * H * S * A >= FLOAT32_FROM:
        return torch.float32
    return own


def missing_members(results: Sequence[BoundResult], unit: float, tol: float, feasibility_tol: float) -> torch.Tensor:
    """``(*batch,)`` bool: the members where some converged bound's float64 figures miss the stopping rule,
    weak-duality gap ``|value - dual_bound| <= tol unit`` or exact violation ``<= feasibility_tol unit``
    (``unit``: :meth:`~robrel_torch.model.rewards.RewardSpace.tolerance_unit`).

    A bound that did not converge (iteration or time limit) is not missing: solving it again would not
    change the limit it stopped at.
    """
    miss = torch.zeros(results[0].value.shape, dtype=torch.bool, device=results[0].value.device)
    for res in results:
        if res.status != Status.CONVERGED:
            continue
        gap = (res.value - res.dual_bound).abs()
        miss = miss | (gap > tol * unit) | (res.max_violation > feasibility_tol * unit)
    return miss

