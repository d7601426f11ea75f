"""The adaptive PDSM's per-problem stopping: the results of problems frozen while the others go on.

A batched solve runs ``N = P * prod(batch)`` problems; each is frozen at the first check where it meets
the stopping rule: its results are written here (:meth:`Outcome.write`) and the batch is compacted to
the others (``pdsm_adaptive._freeze``), so later iterations cost only the problems still running, each
with the arithmetic it has alone.  :meth:`Outcome.state` assembles the warm-start state of the full batch.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .compaction import Members
from .pdsm_state import PDSMState

__all__ = ["Outcome"]


class Outcome:
    """The results of the ``N`` problems of the full batch, filled in as members are frozen.

    ``theta (N, k)``, ``multipliers (N, mD + nL)``, ``dual (N,)``, ``violation (N,)`` (the best
    candidate's exact violation), ``iterations (N,)`` (int64: when each was frozen), and what the warm
    start needs: the final iterate's pieces per problem (``omega``, comparison multipliers, and each
    frozen chunk's cuts, padded to a common number of slots by :meth:`state`).
    """

    def __init__(self, pb) -> None:
        N, k, dt, dev = pb.N, pb.k, pb.objf.dtype, pb.objf.device
        self.members = Members(N, dev)
        self.theta = torch.zeros(N, k, dtype=dt, device=dev)
        self.multipliers = torch.zeros(N, pb.mD + pb.part.nL, dtype=dt, device=dev)
        self.dual = torch.full((N,), -math.inf, dtype=dt, device=dev)
        self.violation = torch.full((N,), math.inf, dtype=dt, device=dev)
        self.iterations = torch.zeros(N, dtype=torch.int64, device=dev)
        self.omega = torch.ones(N, 1, dtype=dt, device=dev)
        self.chunks: list[tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]] = []
        self.nL = pb.part.nL

    def write(self, pb, st, best, multipliers: Tensor, mask: Tensor, it: int) -> None:
        """Fix the results of the active problems where ``mask (n,)`` (their final values; ``multipliers
        (n, mD + nL)`` in the original units) after ``it`` iterations."""
        pos = self.members.positions(mask)
        if not pos.numel():
            return
        part = pb.part
        self.theta[pos], self.dual[pos], self.violation[pos] = best.theta[mask], best.dual[mask], best.violation[mask]
        self.multipliers[pos] = multipliers[mask]
        self.iterations[pos] = it
        self.omega[pos] = st.omega[mask]
        self.chunks.append((pos, best.lam[mask], part.cuts[mask], part.cut_t[mask], part.cut_demo[mask],
                            part.cut_norm[mask], best.dual[mask]))

    def progress(self, theta: Tensor, vio: Tensor, dual: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Full-batch ``(N, k)``, ``(N,)``, ``(N,)`` from the active problems' values and the frozen ones'."""
        m = self.members
        return (m.scatter(self.theta.clone(), theta), m.scatter(self.violation.clone(), vio),
                m.scatter(self.dual.clone(), dual))

    def state(self, objf: Tensor, n_tc: int, n_pc: int, iterations: int, previous: PDSMState | None) -> PDSMState:
        """The warm-start state of the full batch: every chunk's cuts padded to the most slots (zero rows)."""
        N, k = self.theta.shape
        dt, dev = self.theta.dtype, self.theta.device
        Cmax = max((c[2].shape[1] for c in self.chunks), default=0)
        lam = torch.zeros(N, Cmax + self.nL, dtype=dt, device=dev)
        cuts = torch.zeros(N, Cmax, k, dtype=dt, device=dev)
        cut_t = torch.zeros(N, Cmax, dtype=dt, device=dev)
        cut_demo = torch.full((N, Cmax), -1, dtype=torch.int64, device=dev)
        cut_norm = torch.ones(N, Cmax, dtype=dt, device=dev)
        dual = torch.full((N,), -math.inf, dtype=dt, device=dev)
        for pos, lm, ct, tt, dm, nm, db in self.chunks:
            C = ct.shape[1]
            lam[pos, :C], lam[pos, Cmax:] = lm[:, :C], lm[:, C:]
            cuts[pos, :C], cut_t[pos, :C], cut_demo[pos, :C], cut_norm[pos, :C] = ct, tt, dm, nm
            dual[pos] = db
        return PDSMState(theta=self.theta.clone(), lam=lam, omega=self.omega.clone(), cuts=cuts, cut_t=cut_t,
                         cut_demo=cut_demo, cut_norm=cut_norm, n_tc=n_tc, n_pc=n_pc, objective=objf.clone(),
                         dual_best=dual, iterations=(previous.iterations if previous is not None else 0) + iterations)
