"""The continuation ``sum_s' p_h(s'|s,a) v(s')`` of many stages or MDPs at once, in the faster layout of this CPU.

One batched product: ``P (b, S*A, S)`` (a stage of an MDP per batch entry) and ``n`` next-value vectors per
entry ``V (b, n, S)`` give ``(n, b, S*A)``.  Two layouts compute it:

- **rows**: ``V`` times ``P^T`` (a strided view): one pass over ``P`` at its reading speed on the Intel Xeon
  of the earlier benchmarks, where a column form made the whole PDHG iteration 1.4-1.6x slower;
- **columns**: ``P`` times ``V^T`` (a transposed view): on an AMD EPYC 1.8-2.8x faster than the rows once the
  transitions are large, and slower below (``benchmarks/bench_products.py``).

The faster one depends on the CPU's MKL kernels, so the choice is a fact of the machine (its vendor, read
once at import, :mod:`~robrel_torch.model.cpu_vendor`) and of the product's size, never of a timing: a
solve's rounding never depends on the machine's load.  PDHG's matrix-free operator
(:class:`~robrel_torch.solvers.lp_operator.LPOperator`) and backward induction
(:func:`~robrel_torch.model.mdp.backward_induction`) both go through :func:`stage_continuation`.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .cpu_vendor import cpu_vendor

__all__ = ["COLUMN_FORM_FROM_BYTES", "COLUMN_FORM_MAX_COLUMNS", "COLUMN_FORM_VENDORS", "column_form",
           "columns_layout", "distinct_bytes", "rows_layout", "stage_continuation"]

#: CPU vendors where the column form is the faster on large transitions. On the AMD EPYC, (20, 200, 5) with
#: two demonstrations and two columns: 1.2 against 2.4 ms in float32, 2.4 against 5.9 ms in float64; one dense
#: PDHG solve 7.7 -> 5.9 s; backward induction stage by stage at (30, 500, 4) 47 -> 27 ms.
COLUMN_FORM_VENDORS = frozenset({"AuthenticAMD"})
#: The column form only from this many bytes of transitions (the whole tensor the stages come from: a backward
#: induction streams all of it once): below it, the transitions in cache, the rows are as fast or faster on the
#: AMD EPYC too ((20, 100, 5): 0.6-1.0x, one noisy 1.2x).
COLUMN_FORM_FROM_BYTES = 16 << 20
#: ... and for at most this many columns (one audit's two bounds): from 16 the rows are faster everywhere.
COLUMN_FORM_MAX_COLUMNS = 4
#: This machine's CPU vendor (:func:`~robrel_torch.model.cpu_vendor.cpu_vendor`), read once at import.
CPU_VENDOR = cpu_vendor()


def distinct_bytes(t: Tensor) -> int:
    """Bytes of the distinct elements ``t`` addresses: an axis of stride 0 (an expanded stationary stage axis)
    counts once, since every stage then reads the same memory (in cache after the first)."""
    n = 1
    for size, stride in zip(t.shape, t.stride()):
        if stride != 0:
            n *= int(size)
    return n * t.element_size()


def column_form(P: Tensor, columns: int, transitions_bytes: int | None = None) -> bool:
    """Whether :func:`stage_continuation` takes the column form for ``P`` and ``columns`` vectors: on the CPU,
    for a vendor of :data:`COLUMN_FORM_VENDORS`, at most :data:`COLUMN_FORM_MAX_COLUMNS` columns and at least
    :data:`COLUMN_FORM_FROM_BYTES` of transitions (``transitions_bytes``: the whole tensor ``P`` is a stage of;
    ``None``: ``P``'s own, :func:`distinct_bytes`)."""
    size = distinct_bytes(P) if transitions_bytes is None else transitions_bytes
    return (P.device.type == "cpu" and CPU_VENDOR in COLUMN_FORM_VENDORS and columns <= COLUMN_FORM_MAX_COLUMNS
            and size >= COLUMN_FORM_FROM_BYTES)


def rows_layout(P: Tensor, V: Tensor) -> Tensor:
    """:func:`stage_continuation` as ``V`` times ``P^T`` (a strided view): ``(b, n, X)`` made ``(n, b, X)``."""
    return torch.bmm(V, P.transpose(1, 2)).transpose(0, 1).contiguous()


def columns_layout(P: Tensor, V: Tensor) -> Tensor:
    """:func:`stage_continuation` as ``P`` times ``V^T`` (a transposed view): ``(b, X, n)`` made ``(n, b, X)``."""
    return torch.bmm(P, V.transpose(1, 2)).permute(2, 0, 1).contiguous()


def stage_continuation(P: Tensor, V: Tensor, transitions_bytes: int | None = None) -> Tensor:
    """``out[i, j, x] = sum_s P[j, x, s] V[j, i, s]``: ``P (b, X, S)``, ``V (b, n, S)`` -> ``(n, b, X)``
    (contiguous), in the layout :func:`column_form` picks."""
    if column_form(P, int(V.shape[1]), transitions_bytes):
        return columns_layout(P, V)
    return rows_layout(P, V)
