"""PDHG's per-audit stopping: the results of audits frozen while the others of a batch go on.

A batched PDHG solve runs ``(n_senses, B)`` problems; within an audit a converged sense is masked (its
candidate frozen, its iterate still moving with its partner's), and once every sense of an audit has
met the stopping rule the audit is *frozen*: its results are written here (:meth:`Outcome.write`) and
the batch compacted to the others (``_ScaledLP.select``, :func:`columns`), so later iterations cost only
the audits still running, each with the arithmetic it has alone.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import Tensor

from .compaction import Members

__all__ = ["Outcome", "columns"]


def columns(obj, local: Tensor, names: tuple[str, ...]):
    """A shallow copy of ``obj`` with the tensors ``names`` (each ``(n, B, ...)``) cut to the audits ``local (b,)``."""
    out = dataclasses.replace(obj) if dataclasses.is_dataclass(obj) else object.__new__(type(obj))
    if not dataclasses.is_dataclass(obj):
        out.__dict__.update(obj.__dict__)
    for name in names:
        setattr(out, name, getattr(obj, name)[:, local])
    return out


class Outcome:
    """Full-batch results ``(n, B, ...)`` of a PDHG solve, written as audits are frozen.

    ``theta (n, B, k)`` the primal candidates, ``value (n, B)`` their objective (of the minimisation),
    ``db (n, B)`` the best dual bounds, ``y (n, B, ny)`` their dual points in the *original* units,
    ``viol``, ``score (n, B)``, ``done_at (n, B)`` (int64) the iterations each problem ran.
    """

    def __init__(self, n: int, B: int, k: int, ny: int, dtype: torch.dtype, device: torch.device | str) -> None:
        self.members = Members(B, device)
        self.theta = torch.zeros(n, B, k, dtype=dtype, device=device)
        self.value = torch.zeros(n, B, dtype=dtype, device=device)
        self.db = torch.full((n, B), -math.inf, dtype=dtype, device=device)
        self.y = torch.zeros(n, B, ny, dtype=dtype, device=device)
        self.viol = torch.full((n, B), math.inf, dtype=dtype, device=device)
        self.score = torch.full((n, B), math.inf, dtype=dtype, device=device)
        self.done_at = torch.zeros(n, B, dtype=torch.int64, device=device)

    def write(self, lp, best, mask: Tensor, iterations: Tensor) -> None:
        """Fix the results of the active audits where ``mask (b,)``; ``iterations (n, b)``: each problem's count
        (the iteration it met the stopping rule at, or the last one for a problem that did not)."""
        pos = self.members.positions(mask)
        if not pos.numel():
            return
        self.theta[:, pos] = best.theta[:, mask]
        self.value[:, pos] = lp.value(best.theta)[:, mask]
        self.db[:, pos] = best.db[:, mask]
        self.y[:, pos] = (best.y * lp.D1)[:, mask]
        self.viol[:, pos] = best.viol[:, mask]
        self.score[:, pos] = best.score[:, mask]
        self.done_at[:, pos] = torch.where(best.done, best.done_at, iterations)[:, mask]

    def fill(self, full: Tensor, part: Tensor) -> Tensor:
        """``full (n, B, ...)`` (the frozen audits' values) with the active audits' ``part (n, b, ...)`` put in."""
        return self.members.scatter(full.clone(), part, dim=1)
