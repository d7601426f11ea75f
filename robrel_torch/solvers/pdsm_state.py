"""The adaptive PDSM's warm-start state (:class:`PDSMState`)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import Tensor

__all__ = ["PDSMState"]


@dataclass
class PDSMState:
    """Warm-start state of the adaptive schedule (mutable solver state, not a result).

    Attributes (``N = P * prod(batch)`` problems, ``k`` parameters, ``C`` cuts, ``nL`` comparisons):
        theta: ``(N, k)`` primal iterate to restart from.
        lam: ``(N, C + nL)`` scaled multipliers (cuts first, then comparisons).
        omega: ``(N, 1)`` primal weight.
        cuts, cut_t, cut_demo, cut_norm: the collected subgradient cuts (see :class:`LinearPart`).
        n_tc, n_pc: comparison counts the multipliers refer to (new comparisons are appended).
        objective: ``(N, k)`` the objective the dual bounds refer to.
        dual_best: ``(N,)`` best weak-duality bound so far (valid while the objective is the same
            and constraints are only added).
        iterations: total iterations run from this state's cold start.
    """

    theta: Tensor
    lam: Tensor
    omega: Tensor
    cuts: Tensor
    cut_t: Tensor
    cut_demo: Tensor
    cut_norm: Tensor
    n_tc: int
    n_pc: int
    objective: Tensor
    dual_best: Tensor
    iterations: int = 0

    def to(self, device: torch.device | str) -> "PDSMState":
        moved = {f.name: (getattr(self, f.name).to(device) if torch.is_tensor(getattr(self, f.name))
                          else getattr(self, f.name)) for f in fields(self)}
        return PDSMState(**moved)
