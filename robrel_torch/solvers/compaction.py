"""Per-member stopping in batched solves: which members still run, and the compaction of their tensors.

A batched first-order solve (the adaptive PDSM over ``N = P * B`` problems, PDHG over ``B`` audits of
``(n_senses, B)`` problems) runs independent members side by side.  When some meet the stopping rule they
are *frozen*: their results are written at their place in the full batch and every per-member tensor of
the solve is cut down to the members still running (:meth:`Members.keep`, then ``index_select`` along the
member axis; a block-diagonal CSR operator by :func:`select_blocks`).  Later iterations then cost only the
active members, and each of them keeps its own arithmetic (its preconditioning, steps, primal weight,
cuts): nothing a member computes depends on the others.
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor

__all__ = ["Members", "select_blocks"]


class Members:
    """The members of a batch still running: ``active (n,)`` their positions in the full batch of ``total``.

    Usage::

        members = Members(total, device)
        ...                                   # solve; ``done (n,)`` bool over the active members
        frozen = members.positions(done)      # full-batch positions of the members to freeze
        local = members.keep(~done)           # local indices to index every per-member tensor with
    """

    def __init__(self, total: int, device: torch.device | str) -> None:
        self.total = int(total)
        self.active = torch.arange(self.total, device=device)

    @property
    def n(self) -> int:
        """Number of active members."""
        return int(self.active.shape[0])

    def positions(self, mask: Tensor) -> Tensor:
        """Full-batch positions ``(q,)`` of the active members where ``mask (n,)``."""
        return self.active[mask]

    def keep(self, mask: Tensor) -> Tensor:
        """Keep the active members where ``mask (n,)``; returns their local indices ``(n',)`` (int64)."""
        local = mask.nonzero().reshape(-1)
        self.active = self.active[local]
        return local

    def scatter(self, full: Tensor, part: Tensor, dim: int = 0) -> Tensor:
        """``full`` with the active members' entries (along ``dim``) replaced by ``part``, in place."""
        return full.index_copy_(dim, self.active, part)


def select_blocks(mat: Tensor, idx: Tensor, rows: int, cols: int) -> Tensor:
    """Blocks ``idx (n,)`` (in that order) of a block-diagonal CSR matrix of ``rows x cols`` blocks.

    ``mat`` is ``(B rows, B cols)`` with block ``b`` in rows ``b rows ..`` and columns ``b cols ..``;
    returns the ``(n rows, n cols)`` block-diagonal CSR matrix of the chosen blocks (``O(nnz)``, in torch,
    the index dtype kept).
    """
    crow, col, val = mat.crow_indices(), mat.col_indices(), mat.values()
    dev, n = crow.device, int(idx.shape[0])
    idx = idx.to(dev)
    row_ids = (idx.view(-1, 1) * rows + torch.arange(rows, device=dev)).reshape(-1)
    c64 = crow.long()
    starts, counts = c64[row_ids], c64[row_ids + 1] - c64[row_ids]
    new_crow = torch.zeros(n * rows + 1, dtype=torch.int64, device=dev)
    new_crow[1:] = torch.cumsum(counts, 0)
    total = int(new_crow[-1])
    within = torch.arange(total, device=dev) - torch.repeat_interleave(new_crow[:-1], counts, output_size=total)
    entry = torch.repeat_interleave(starts, counts, output_size=total) + within
    shift = ((idx - torch.arange(n, device=dev)) * cols).repeat_interleave(rows)  # one per selected row
    new_col = col.long()[entry] - torch.repeat_interleave(shift, counts, output_size=total)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "sparse CSR support is in beta"
        return torch.sparse_csr_tensor(new_crow.to(crow.dtype), new_col.to(col.dtype), val[entry],
                                       (n * rows, n * cols), device=dev, check_invariants=False)
