"""Audit a reward model's verdict on a preference log: is policy P1 really better than P2?

The contextual bandit of the paper with ``H = 1`` and a reward linear in features,
``r(x, y) = <phi(x, y), theta>``: row ``i`` of the log is the comparison
``<phi(x_i, rejected_i) - phi(x_i, chosen_i), theta> <= -margin_i`` (a
:class:`~robrel_torch.model.feedback.LinearFeedback` row over :meth:`RewardSpace.parameters
<robrel_torch.model.rewards.RewardSpace.parameters>`), and the application is
``c = mean phi(P1 samples) - mean phi(P2 samples)``.  :func:`audit_preferences` is a driver over named
steps, per audit of the log (rows sharing an ``audit`` value; empty cells belong to every audit):

1. :func:`log_features`: ``phi`` of every pair (a featurizer through the cache, a table, or precomputed);
2. the feasible set of the audit's rows, and the feasibility step with ``relax``: ``"none"`` (an empty
   set fails, naming conflicting rows), ``"uniform"`` (every threshold raised by the Slater slack's
   ``|xi|``, :func:`~robrel_torch.auditing.feasibility.check_feasibility`) or ``"drop"``
   (:func:`~robrel_torch.auditing.row_conflicts.drop_conflicts`);
3. :func:`~robrel_torch.auditing.pipeline.audit_objective` (``method="auto"``: the exact LP when small,
   constraint generation beyond);
4. the ``robrel-report/1`` entry (:func:`~robrel_torch.io.report_format.audit_entries`) with the keys of a
   preference audit: ``pairs``, ``policies``, ``featurizer``, ``reward``, ``agreement`` (what reward-bench
   reports: the fraction of pairs whose chosen response the reward model scores strictly higher),
   ``relax`` and, for a linear head on the same features, ``head``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from ..auditing.feasibility import EMPTY_SLACK, warn_if_not_strictly_feasible
from ..auditing.pipeline import audit_objective
from ..auditing.row_conflicts import drop_conflicts, row_conflict
from ..errors import InfeasibleFeedbackError, InputDataError, RobrelError, SlaterWarning
from ..model.scalar_input import is_choice
from ..model.feasible_set import FeasibleSet
from ..model.btl import band_labels, btl_thresholds, warn_equalities
from ..model.feedback import LinearFeedback
from ..model.rewards import MAX_REWARD, RewardSpace
from ..solvers.result import ProgressCallback
from ..solvers.table import slack_of
from ..text.cache import EmbeddingCache
from ..text.featurizer import Featurizer, LookupFeaturizer, MissingPair, embed_texts, render_pair
from .policy_samples import PolicySamples, pick_policies
from .preference_log import PreferenceLog
from .report_format import audit_entries, error_entry

__all__ = ["RewardClass", "PairFeatures", "log_features", "audit_preferences", "audit_names", "RELAX_MODES", "DEFAULT_AUDIT",
           "HEAD_TOLERANCE"]

#: ``relax=`` values of :func:`audit_preferences` (``--relax``).
RELAX_MODES = ("none", "uniform", "drop")
#: The audit of a log without an ``audit`` column.
DEFAULT_AUDIT = "default"
#: A head "violates" a preference when its constraint value exceeds this.
HEAD_TOLERANCE = 1e-9
#: At most this many violated preferences are named in an entry's ``head`` (all are counted).
NAMED_VIOLATIONS = 20


@dataclass(frozen=True)
class RewardClass:
    """The set of ``theta``: ``kind="box"`` ``[lower, upper]^k`` or ``kind="l2"`` ``||theta||_2 <= radius``."""

    kind: str = "box"
    lower: float = -1.0
    upper: float = 1.0
    radius: float = 1.0

    def __post_init__(self) -> None:
        if not is_choice(self.kind, ("box", "l2")):
            raise InputDataError(f"--reward must be 'box' or 'l2', got {self.kind!r}")
        if self.kind == "box" and not self.lower < self.upper:
            raise InputDataError(f"--lower {self.lower:g} must be below --upper {self.upper:g}")
        if self.kind == "l2" and not self.radius > 0:
            raise InputDataError(f"--radius must be positive, got {self.radius:g}")
        names = ("radius",) if self.kind == "l2" else ("lower", "upper")
        for name in names:
            if not abs(getattr(self, name)) <= MAX_REWARD:
                raise InputDataError(f"--{name} {getattr(self, name):g}: beyond the largest reward magnitude the "
                                     f"solvers take, {MAX_REWARD:g}; rescale the rewards")

    def space(self, k: int) -> RewardSpace:
        if self.kind == "l2":
            return RewardSpace.parameters(k, radius=self.radius)
        return RewardSpace.parameters(k, lower=self.lower, upper=self.upper)

    def describe(self) -> dict:
        if self.kind == "l2":
            return {"kind": "l2", "radius": self.radius}
        return {"kind": "box", "lower": self.lower, "upper": self.upper}


@dataclass(frozen=True, eq=False)
class PairFeatures:
    """``chosen``, ``rejected`` ``(n, k)`` features of the log's responses, ``samples`` ``(ns, k)``, and ``featurizer``."""

    chosen: Tensor
    rejected: Tensor
    samples: Tensor
    featurizer: str


def _lookup(table: LookupFeaturizer, prompts, responses, labels: Sequence[str], column: str) -> Tensor:
    try:
        return table.pairs(prompts, responses)
    except MissingPair as exc:
        raise InputDataError(f"{labels[exc.index]}, column '{column}': {exc}") from None


def log_features(log: PreferenceLog, samples: PolicySamples, featurizer: Featurizer | None, *,
                 cache: EmbeddingCache | None = None, progress: Callable[[int, int], None] | None = None) -> PairFeatures:
    """``phi`` of every pair: ``featurizer=None`` takes the files' precomputed embeddings; a
    :class:`~robrel_torch.text.featurizer.LookupFeaturizer` looks pairs up; any other featurizer embeds the
    rendered texts (:func:`~robrel_torch.text.featurizer.render_pair`), each distinct text once, through ``cache``."""
    if featurizer is None:
        if log.chosen_embedding is None or samples.embedding is None:
            missing = log.name if log.chosen_embedding is None else samples.name
            raise InputDataError(f"{missing}: no precomputed embeddings (chosen_embedding / rejected_embedding, "
                                 "embedding columns); give --featurizer minilm|table:FILE|callable:MODULE:NAME")
        feats = PairFeatures(log.chosen_embedding, log.rejected_embedding, samples.embedding, "precomputed")
    elif isinstance(featurizer, LookupFeaturizer):
        feats = PairFeatures(_lookup(featurizer, log.prompts, log.chosen, log.labels, "chosen"),
                             _lookup(featurizer, log.prompts, log.rejected, log.labels, "rejected"),
                             _lookup(featurizer, samples.prompts, samples.responses, samples.labels, "response"),
                             featurizer.id)
    else:
        texts = ([render_pair(p, r) for p, r in zip(log.prompts, log.chosen)]
                 + [render_pair(p, r) for p, r in zip(log.prompts, log.rejected)]
                 + [render_pair(p, r) for p, r in zip(samples.prompts, samples.responses)])
        phi = embed_texts(featurizer, texts, cache=cache, progress=progress)
        n = len(log)
        feats = PairFeatures(phi[:n], phi[n:2 * n], phi[2 * n:], featurizer.id)
    k = {int(feats.chosen.shape[-1]), int(feats.samples.shape[-1])}
    if len(k) != 1:
        raise InputDataError(f"features: the log's have {int(feats.chosen.shape[-1])} entries, the samples' "
                             f"{int(feats.samples.shape[-1])}")
    return PairFeatures(*(x.to(torch.float64) for x in (feats.chosen, feats.rejected, feats.samples)), feats.featurizer)


def audit_names(log: PreferenceLog) -> list[str]:
    """The log's audits in order of first appearance (rows with an empty ``audit`` belong to every audit;
    a log without names is the one audit ``default``)."""
    names = [a for a in dict.fromkeys(log.audit) if a != ""]
    return names or [DEFAULT_AUDIT]


def _nodes(log: PreferenceLog) -> tuple[np.ndarray, np.ndarray, int]:
    """Node ids of each row's rejected and chosen response (a response is its prompt and text)."""
    ids: dict[tuple[str, str], int] = {}
    rej = np.array([ids.setdefault((p, r), len(ids)) for p, r in zip(log.prompts, log.rejected)], dtype=np.int64)
    cho = np.array([ids.setdefault((p, c), len(ids)) for p, c in zip(log.prompts, log.chosen)], dtype=np.int64)
    return rej, cho, len(ids)


def _agreement(sc: Tensor, sr: Tensor) -> dict:
    """reward-bench's accuracy: chosen scored strictly higher (a tie counts as a miss)."""
    wins = sc > sr
    return {"accuracy": float(wins.to(torch.float64).mean()), "pairs": int(sc.numel()), "correct": int(wins.sum()),
            "ties": int((sc == sr).sum()), "source": "scores"}


def _rows(log: PreferenceLog, feats: "PairFeatures", rows: np.ndarray, nodes):
    """The linear rows of the log's ``rows`` in parameter space: ``G (m, k)``, ``t (m,)``, labels, and for each row
    the responses it compares (``u[i]`` loses to ``v[i]`` by at least ``-t_i``).

    A hard row is ``<phi(rejected) - phi(chosen), theta> <= -margin``; a soft row (a probability ``q``) the BTL
    band's two rows ``<phi(rejected) - phi(chosen), theta> <= tol - logit(q)`` (``... (BTL lower)``) and
    ``<phi(chosen) - phi(rejected), theta> <= tol + logit(q)`` (``... (BTL upper)``).
    """
    rej, cho, _ = nodes
    idx = torch.as_tensor(rows, dtype=torch.long)
    soft = (torch.zeros(len(rows), dtype=torch.bool) if log.probability is None
            else ~torch.isnan(log.probability[idx]))
    hard_i, soft_i = idx[~soft], idx[soft]
    diff = feats.rejected - feats.chosen
    parts_g, parts_t = [diff[hard_i]], [-log.margin[hard_i]]
    labels = [log.labels[i] for i in hard_i.tolist()]
    u, v = [rej[hard_i.numpy()]], [cho[hard_i.numpy()]]
    if soft_i.numel():
        lower_t, upper_t = btl_thresholds(log.probability[soft_i], 1.0, log.tolerance[soft_i])
        parts_g += [diff[soft_i], -diff[soft_i]]
        parts_t += [lower_t, upper_t]
        for which in (0, 1):
            labels += [band_labels(log.labels[i])[which] for i in soft_i.tolist()]
        u += [rej[soft_i.numpy()], cho[soft_i.numpy()]]
        v += [cho[soft_i.numpy()], rej[soft_i.numpy()]]
        warn_equalities(int((log.tolerance[soft_i] == 0).sum()), log.name)
    return torch.cat(parts_g), torch.cat(parts_t), labels, np.concatenate(u), np.concatenate(v)


def _feasible(fs: FeasibleSet, relax: str, u: np.ndarray, v: np.ndarray, n_nodes: int
              ) -> tuple[FeasibleSet, str, dict]:
    """The set to audit, the audit pipeline's feasibility mode, and the ``relax`` record (step 2); row ``i``
    of ``fs`` compares the responses ``u[i]`` (loses) and ``v[i]`` (wins)."""
    xi = float(slack_of(fs).xi)
    record = {"mode": relax, "empty": xi < EMPTY_SLACK, "slater_slack": xi}
    if xi >= EMPTY_SLACK:
        warn_if_not_strictly_feasible(fs, torch.tensor(xi))
        return fs, "skip", record
    rej, cho = u, v
    if relax == "none":
        conflict = row_conflict(fs, rej, cho, n_nodes)
        names = [fs.labels[i] for i in conflict]
        raise InfeasibleFeedbackError(
            f"the feasible set is empty (Slater slack {xi:.4g} < 0): no reward in the set explains every label; "
            f"conflicting rows: {', '.join(names)}; use --relax uniform or --relax drop", tuple(names))
    if relax == "uniform":
        record["raised_by"] = -xi
        return fs, "relax", record
    drop = drop_conflicts(fs, rej, cho, n_nodes)
    record.update(dropped=[fs.labels[i] for i in drop.dropped], cycles=drop.cycles,
                  slater_slack_after=drop.slack)
    return drop.feasible_set, "skip", record


def _head(report, fs: FeasibleSet) -> dict:
    est = report.reward_estimates[0]
    bad = (est.values > HEAD_TOLERANCE).nonzero().reshape(-1).tolist()
    return {"in_feasible_set": bool(est.in_feasible_set), "max_violation": float(est.max_violation),
            "violated": len(bad), "violated_rows": [fs.labels[i] for i in bad[:NAMED_VIOLATIONS]]}


def _one_audit(name: str, rows: np.ndarray, log: PreferenceLog, feats: PairFeatures, c: Tensor, x: float | None,
               reward: RewardClass, relax: str, head: Tensor | None, method: str,
               callback: ProgressCallback | None, nodes, certify: bool = False) -> dict:
    """Steps 2-4 for the audit ``name`` of the log's ``rows``."""
    idx = torch.as_tensor(rows, dtype=torch.long)
    space = reward.space(int(feats.chosen.shape[-1]))
    G, t, labels, u, v = _rows(log, feats, rows, nodes)
    fs = FeasibleSet(space, labels=labels, linear_feedback=LinearFeedback(G, t))
    fs, mode, record = _feasible(fs, relax, u, v, nodes[2])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SlaterWarning)  # the relaxation is reported in the entry instead
        report = audit_objective(fs, c.reshape(1, 1, -1), [] if x is None else [x],
                                 rewards=[] if head is None else [head], method=method, callback=callback,
                                 feasibility=mode, certify=certify)
    entry = audit_entries(report, [name], space, [] if head is None else ["linear head"])[0]
    for e in entry["estimates"]:
        if e["source"] == "estimate":
            e["source"] = "reward model scores"
    entry["pairs"] = int(len(rows))
    entry["reward"] = reward.describe()
    entry["relax"] = record
    if head is not None:
        entry["head"] = _head(report, fs)
    if log.score_chosen is not None:
        entry["agreement"] = _agreement(log.score_chosen[idx], log.score_rejected[idx])
    elif head is not None:
        entry["agreement"] = {**_agreement(feats.chosen[idx] @ head, feats.rejected[idx] @ head), "source": "linear head"}
    else:
        entry["agreement"] = None
    return entry


def audit_preferences(log: PreferenceLog, samples: PolicySamples, features: PairFeatures, *,
                      policies: tuple[str, str] | None = None, reward: RewardClass = RewardClass(),
                      relax: str = "none", head: Tensor | None = None, method: str = "auto",
                      callback: ProgressCallback | None = None, certify: bool = False,
                      names: Sequence[str] | None = None) -> list[dict]:
    """One ``robrel-report/1`` entry per audit of ``log`` (a failing audit is an error entry; the others go on).

    Args:
        log, samples: the preference log and the policies' samples.
        features: :func:`log_features`.
        policies: ``(P1, P2)``; default the first two policies of ``samples`` in file order.
        reward: the reward class of ``theta``.
        relax: ``"none"``, ``"uniform"`` or ``"drop"`` (what to audit when the feasible set is empty).
        head: ``theta (k,)`` of a reward model that is a linear head on the same features: whether it lies in
            the feasible set and which preferences it violates (``head``), its verdict ``<c, theta>``.
        method: a solver of :data:`~robrel_torch.solvers.table.METHODS`.
        certify: certify every audit (``audit(certify=True)``): each entry gains ``"certificate"``
            (``m_lower <= m <= m_upper``, ``M_lower <= M <= M_upper``, proven) and its estimates'
            ``worst_case_loss`` become the certified (outer) ones.
        names: only these audits of the log (:func:`audit_names`), in this order (a cluster's worker solves a
            chunk of them; every audit is solved alone, so a chunk's entries are those of the whole run).

    Raises:
        InputDataError: bad input (policies, shapes).
    """
    if not is_choice(relax, RELAX_MODES):
        raise InputDataError(f"--relax must be one of {', '.join(RELAX_MODES)}, got {relax!r}")
    p1, p2 = pick_policies(samples, policies)
    s1, s2 = samples.rows_of(p1), samples.rows_of(p2)
    c = features.samples[s1].mean(0) - features.samples[s2].mean(0)
    x = None if samples.score is None else float(samples.score[s1].mean() - samples.score[s2].mean())
    if head is not None:
        head = torch.as_tensor(head, dtype=torch.float64).reshape(-1)
        if head.shape != c.shape:
            raise InputDataError(f"head: expected theta with {c.shape[0]} entries (the features'), got {head.shape[0]}")
    nodes = _nodes(log)
    entries = []
    for name in audit_names(log) if names is None else names:
        rows = np.array([i for i, a in enumerate(log.audit) if a in ("", name)], dtype=np.int64)
        try:
            entry = _one_audit(name, rows, log, features, c, x, reward, relax, head, method, callback, nodes,
                               certify)
        except RobrelError as exc:
            entry = error_entry(name, exc)
        entry.setdefault("pairs", int(len(rows)))
        entry["policies"] = [p1, p2]
        entry["featurizer"] = features.featurizer
        entries.append(entry)
    return entries
