"""An ensemble of reward networks audited: the member mean, and each member on its own.

imitation's ``RewardEnsemble`` predicts the mean of its members (``AddSTDRewardWrapper`` adds
``alpha * std`` for exploration).  The audit of the mean is the ensemble's verdict; the audit of
each member says which members the feedback admits (``in_feasible_set``) and how far each
member's verdict ``x_k = <d^pi1 - d^pi2, r_k>`` is from the worst case.  The *spread* of the
members' verdicts, ``max_k x_k - min_k x_k``, is itself a robustness signal: an ensemble whose
members disagree by more than the feasible interval's width ``M - m`` has members the feedback
rules out, and one whose members agree inside a wide interval is confident where the feedback is
not.  Because ``x`` is linear in the reward, the mean's ``x`` is the mean of the members' ``x``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from ..auditing.audit_report import AuditReport, RewardEstimate
from ..auditing.pipeline import audit
from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet, require_feasible_set
from ..model.tensor_input import as_tensor
from .reward_nets import EnsembleTables

__all__ = ["EnsembleAudit", "audit_ensemble"]


@dataclass(frozen=True, eq=False)
class EnsembleAudit:
    """The audit of an ensemble (single feasible set).

    Attributes:
        report: the audit (its ``reward_estimates`` are the mean, then each member).
        mean: the member mean's :class:`~robrel_torch.auditing.audit_report.RewardEstimate`.
        members: each member's, in order.
    """

    report: AuditReport
    mean: RewardEstimate
    members: tuple[RewardEstimate, ...]

    @property
    def member_x(self) -> Tensor:
        """``(K,)`` float64, each member's verdict ``x_k``."""
        return torch.stack([r.x for r in self.members])

    @property
    def spread(self) -> float:
        """``max_k x_k - min_k x_k``."""
        x = self.member_x
        return float(x.max() - x.min())

    @property
    def members_inside(self) -> int:
        """How many members lie in the feasible set."""
        return int(sum(bool(r.in_feasible_set) for r in self.members))

    def __str__(self) -> str:
        r = self.report
        return (f"[m, M] = [{float(r.m):.4g}, {float(r.M):.4g}] (width {float(r.M - r.m):.4g}); ensemble mean x = "
                f"{float(self.mean.x):.4g}, worst-case loss {float(self.mean.worst_case_loss):.4g}, "
                f"{'inside' if bool(self.mean.in_feasible_set) else 'outside'} the feasible set; members: x in "
                f"[{float(self.member_x.min()):.4g}, {float(self.member_x.max()):.4g}] (spread {self.spread:.4g}), "
                f"{self.members_inside} of {len(self.members)} inside, worst-case losses up to "
                f"{float(max(m.worst_case_loss for m in self.members)):.4g}")


def audit_ensemble(feasible_set: FeasibleSet, d_pi1: Tensor, d_pi2: Tensor, tables: EnsembleTables | Tensor,
                   **audit_options: Any) -> EnsembleAudit:
    """Audit an ensemble's member tables ``(K, H, S, A)`` (or :class:`EnsembleTables`) and their mean: one
    :func:`~robrel_torch.auditing.pipeline.audit` of ``feasible_set`` with the rewards ``[mean, member 1, ...]``.

    Raises:
        InputDataError: a batch of feasible sets, or tables that are not ``(K, H, S, A)`` with ``K >= 1``.
    """
    require_feasible_set(feasible_set, "audit_ensemble")
    if feasible_set.batch_shape != ():
        raise InputDataError("audit_ensemble: takes a single feasible set")
    members = tables.members if isinstance(tables, EnsembleTables) else as_tensor(tables, "tables")
    shape = tuple(feasible_set.space.shape)
    if members.dim() != 4 or tuple(members.shape[1:]) != shape or members.shape[0] < 1:
        raise InputDataError(f"audit_ensemble: member tables must have shape (K, {', '.join(map(str, shape))}), "
                             f"got {tuple(members.shape)}")
    mean = members.mean(0)
    report = audit(feasible_set, d_pi1, d_pi2, rewards=[mean, *members], **audit_options)
    return EnsembleAudit(report, report.reward_estimates[0], tuple(report.reward_estimates[1:]))
