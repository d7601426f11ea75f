"""Sampled labels: hard labels drawn at random, which can be wrong and can contradict each other.

imitation's ``SyntheticGatherer(sample=True)`` (its default) labels a pair 1 with probability
``sigma((G1 - G2) / beta)`` and 0 otherwise (the judge's returns ``G``, temperature ``beta``).  Read
as hard rows ``G(rejected) - G(preferred) <= t``, a label that went the wrong way is a row the
judge's reward violates, and nothing looks wrong: the feasible set is not empty (with ``t = 0`` a
constant reward satisfies every row of equal-length fragments), it is only smaller.

**Detection** (:func:`label_conflicts`).  The hard rows contradict each other when no reward
satisfies all of them *strictly*: their Slater slack ``xi`` (the largest margin by which some reward
in the box satisfies every row) is ``<= margin``.  Then some labels can only hold with equality:
every reward of the feasible set gives the pairs of such a *conflict* equal returns, and a reward
that does not (a wrong label, unless the judge's reward ties on them) lies outside.  The conflicts
are named by the diagnosis (:mod:`robrel_torch.auditing.diagnosis`) on the strict rows
``t_i - 2 margin`` (an empty set): a contradictory cycle (``A > B``, ``B > A``; two fragments with
the same steps are a cycle of one), else the rows with a positive multiplier in the exact
Slater-slack LP (an infeasible subset, by LP duality, of at most ``k + 1`` rows), shrunk to an
irreducible one by the deletion filter; the latest row of a conflict is set aside and the search
repeats, so each conflict is named once (up to ``max_conflicts``).

**The relaxation to use** (:func:`sampled_label_threshold`).  A row ``G2 - G1 <= t`` from a label
"1 preferred" is violated by the judge's reward only when ``G2 - G1 > t`` and the label still came
out 1, which happens with probability ``sigma((G1 - G2) / beta) < sigma(-t / beta)``.  By the union
bound over the ``m`` labels (any selection of pairs, adaptive too), every row holds for the judge's
reward with probability at least ``1 - delta`` when ``m sigma(-t / beta) = delta``:

    t = beta * log(m / delta - 1).

That is the threshold for sampled labels; the uniform relaxations of an empty set
(``feasibility="relax"`` / ``"relax-total"``) do not apply, since the set is not empty.  Dropping one
label of each conflict is the other choice, and the audit is then conditional on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..auditing.diagnosis import (
    CONFLICT_LIMIT,
    contradictory_cycles,
    deletion_filter,
    trajectory_nodes,
)
from ..auditing.feasibility import EMPTY_SLACK, strict_slack
from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet
from ..model.rewards import RewardSpace
from ..model.tensor_input import is_integer, is_real
from ..solvers.lp import slater_slack
from ..solvers.table import slack_of
from .imitation_data import ImitationFeedback

__all__ = ["LabelConflicts", "label_conflicts", "sampled_label_threshold"]


def sampled_label_threshold(temperature: float, pairs: int, *, confidence: float = 0.95) -> float:
    """``t = beta log(m / delta - 1)``: with it every hard row of ``m`` labels sampled from a BTL judge of
    temperature ``beta`` holds for the judge's reward with probability ``>= confidence = 1 - delta`` (module
    docstring)."""
    if not (is_real(temperature) and math.isfinite(temperature) and temperature > 0):
        raise InputDataError(f"sampled_label_threshold: temperature must be a positive number, got {temperature!r}")
    if not (is_integer(pairs) and pairs >= 1):
        raise InputDataError(f"sampled_label_threshold: pairs must be an integer >= 1, got {pairs!r}")
    if not (is_real(confidence) and 0.0 < confidence < 1.0):
        raise InputDataError(f"sampled_label_threshold: confidence must be in (0, 1), got {confidence!r}")
    beta, m, conf = float(temperature), int(pairs), float(confidence)
    # log(m / delta - 1) = log((m - 1) + confidence) - log(delta), delta = 1 - confidence: exact where delta rounds
    # to 1 (m = 1 and confidence = 1e-17 had raised "math domain error" from log(0))
    return beta * (math.log((m - 1) + conf) - math.log1p(-conf))


@dataclass(frozen=True)
class LabelConflicts:
    """Hard labels that contradict each other (:func:`label_conflicts`); falsy when there are none.

    Attributes:
        slack: the Slater slack ``xi`` of the hard rows (``<= margin``: they contradict each other).
        conflicts: each conflict as the pairs (dataset indices) of its rows.
        labels: each conflict as its rows' labels.
        hard_labels: the number of hard labels checked.
        threshold: the row threshold :func:`sampled_label_threshold` gives for them (``None`` without a
            temperature).
        confidence: the confidence of ``threshold``.
        complete: ``False`` when ``max_conflicts`` stopped the search.
    """

    slack: float
    conflicts: tuple[tuple[int, ...], ...]
    labels: tuple[tuple[str, ...], ...]
    hard_labels: int
    threshold: float | None
    confidence: float
    complete: bool = True

    def __bool__(self) -> bool:
        return bool(self.conflicts)

    @property
    def pairs(self) -> tuple[int, ...]:
        """Every pair in some conflict, sorted."""
        return tuple(sorted({p for c in self.conflicts for p in c}))

    def __str__(self) -> str:
        if not self.conflicts:
            return (f"the {self.hard_labels} hard labels hold strictly for some reward (Slater slack "
                    f"{self.slack:.3g}): no conflict")
        shown = "; ".join("[" + ", ".join(c) + "]" for c in self.labels[:10])
        more = f" and {len(self.labels) - 10} more" if len(self.labels) > 10 else ""
        more += "" if self.complete else " (search stopped: there may be more)"
        fix = (f"read the hard labels with t = sampled_label_threshold(temperature, {self.hard_labels}, confidence="
               f"{self.confidence:g}) = {self.threshold:.4g} (every row then holds for the judge's reward with "
               f"probability >= {self.confidence:g})" if self.threshold is not None else
               "read the hard labels with t = sampled_label_threshold(temperature, pairs) (give the temperature)")
        return (f"{len(self.conflicts)} conflict(s) among the {self.hard_labels} hard labels: {shown}{more}. No reward "
                f"prefers every preferred fragment strictly (Slater slack {self.slack:.3g}), so every reward of the "
                "feasible set gives the pairs of a conflict equal returns, and one that does not (the judge's, "
                "unless it ties on them) lies outside. Sampled labels are Bernoulli draws and can be wrong: "
                f"{fix}, or drop one label of each conflict (the audit is then conditional on that choice)")


def _one_conflict(fs: FeasibleSet, u: np.ndarray, v: np.ndarray, n: int) -> tuple[int, ...]:
    """Rows of one conflict of a set of rows: a contradictory cycle, else the support of the Slater LP's optimal
    multipliers shrunk by the deletion filter; ``()`` when the set is not empty."""
    t = fs.tensors.thresholds().detach().cpu().to(torch.float64).numpy()
    cycles = contradictory_cycles(u, v, t, n, fs.labels, max_cycles=1)
    if cycles:
        return tuple(sorted(deletion_filter(fs, cycles[0].constraints) or cycles[0].constraints))
    s = slater_slack(fs)
    if s.xi >= EMPTY_SLACK:
        return ()
    lam = s.multipliers
    support = [int(i) for i in torch.nonzero(lam > 1e-12).flatten()] if lam is not None else list(range(len(t)))
    if len(support) <= CONFLICT_LIMIT:
        support = list(deletion_filter(fs, support) or support)
    return tuple(sorted(support))


def _graph(fs, n_index: int, n_linear: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Preference-graph edges of every row: index rows by their trajectories, linear rows on fresh nodes."""
    u, v, n = trajectory_nodes(fs) if n_index else (np.zeros(0, np.int64), np.zeros(0, np.int64), 0)
    fresh = n + 2 * np.arange(n_linear, dtype=np.int64)
    return np.concatenate([u, fresh]), np.concatenate([v, fresh + 1]), n + 2 * n_linear


def label_conflicts(feedback: ImitationFeedback, space: RewardSpace, *, temperature: float | None = None,
                    confidence: float = 0.95, margin: float | None = None, max_conflicts: int = 50) -> LabelConflicts:
    """The conflicts among the hard labels of ``feedback`` over ``space`` (module docstring).

    Args:
        feedback: from :func:`~robrel_torch.training.imitation_data.feedback_from_imitation`.
        space: the reward space of the audit.
        temperature: the judge's BTL temperature (for the suggested threshold).
        confidence: of the suggested threshold.
        margin: slack below which the rows contradict each other (default: the audit's Slater test,
            :func:`~robrel_torch.auditing.feasibility.strict_slack`).
        max_conflicts: stop after naming this many.
    """
    fs = feedback.feasible_set(space).select(feedback.hard)
    m = fs.n_constraints
    thr = sampled_label_threshold(temperature, m, confidence=confidence) if temperature and m else None
    if m == 0:
        return LabelConflicts(float("inf"), (), (), 0, thr, confidence)
    eps = strict_slack(fs) if margin is None else float(margin)
    xi = float(slack_of(fs).xi)
    if xi > eps:
        return LabelConflicts(xi, (), (), m, thr, confidence)
    strict = fs.with_thresholds(torch.full((m,), -2.0 * eps))
    u, v, n = _graph(strict, strict.n_trajectory_comparisons, strict.n_linear_feedback)
    pair_of = feedback.pairs[feedback.hard].tolist()
    keep = np.ones(m, dtype=bool)
    found: list[tuple[int, ...]] = []
    complete = False
    while len(found) < max_conflicts:
        kept = np.flatnonzero(keep)
        rows = _one_conflict(strict.select(torch.as_tensor(keep)), u[kept], v[kept], n)
        if not rows:
            complete = True
            break
        conflict = tuple(sorted(int(kept[i]) for i in rows))
        found.append(conflict)
        keep[conflict[-1]] = False
    return LabelConflicts(xi, tuple(tuple(pair_of[i] for i in c) for c in found),
                          tuple(tuple(fs.labels[i] for i in c) for c in found), m, thr, confidence, complete)
