"""Preference logs in the TRL convention: ``prompt, chosen, rejected`` rows (JSONL, Parquet or CSV).

Columns (:func:`read_preference_log`):

- ``prompt``, ``chosen``, ``rejected``: text, or TRL's conversational form (lists of ``{"role",
  "content"}`` messages, rendered by :func:`~robrel_torch.text.featurizer.render_messages`);
- ``margin`` (optional, ``>= 0``; empty cells 0): row ``i`` is the comparison
  ``<phi(x, rejected) - phi(x, chosen), theta> <= -margin``;
- ``probability`` (optional, strictly between 0 and 1; empty cells: a hard row): ``q = P(chosen > rejected)``,
  a soft label: the row is the Bradley-Terry band
  ``|<phi(x, chosen) - phi(x, rejected), theta> - logit(q)| <= tolerance`` (two linear rows; a soft row takes
  no margin; 0 or 1 is an error that says to write a hard row);
- ``tolerance`` (optional, ``>= 0``, with ``probability``; empty: 0, an equality): the band's half-width;
- ``audit`` (optional): rows sharing a value form one audit of a batch; an empty cell belongs to every audit;
- ``score_chosen``, ``score_rejected`` (optional, together): the reward model's scores of the two responses;
- ``chosen_embedding``, ``rejected_embedding`` (optional, together): precomputed features (lists of floats).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ..errors import InputDataError
from ..text.featurizer import render_messages
from .record_table import Records, has_value, read_records

__all__ = ["PreferenceLog", "read_preference_log", "PREFERENCE_COLUMNS", "OPTIONAL_PREFERENCE_COLUMNS"]

PREFERENCE_COLUMNS = ("prompt", "chosen", "rejected")
OPTIONAL_PREFERENCE_COLUMNS = ("margin", "probability", "tolerance", "audit", "score_chosen", "score_rejected",
                               "chosen_embedding", "rejected_embedding")


@dataclass(frozen=True, eq=False)
class PreferenceLog:
    """A read preference log of ``n`` rows.

    Attributes:
        name: the path as given.
        labels: ``(n,)`` where each row is (``prefs.jsonl line 7``, ``prefs.csv row 3``).
        prompts, chosen, rejected: ``(n,)`` texts (messages rendered).
        margin: ``(n,)`` float64, ``>= 0``.
        probability: ``(n,)`` float64 soft labels (NaN on a hard row), or ``None`` when no row has one.
        tolerance: ``(n,)`` float64 half-widths of the soft rows' BTL bands (0: an equality), or ``None``.
        audit: ``(n,)`` audit names (``""``: every audit).
        score_chosen, score_rejected: ``(n,)`` float64 reward-model scores, or ``None``.
        chosen_embedding, rejected_embedding: ``(n, k)`` float64 precomputed features, or ``None``.
        ignored: columns of the file this reader does not use.
    """

    name: str
    labels: tuple[str, ...]
    prompts: tuple[str, ...]
    chosen: tuple[str, ...]
    rejected: tuple[str, ...]
    margin: Tensor
    probability: Tensor | None
    tolerance: Tensor | None
    audit: tuple[str, ...]
    score_chosen: Tensor | None
    score_rejected: Tensor | None
    chosen_embedding: Tensor | None
    rejected_embedding: Tensor | None
    ignored: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.labels)


def _pair(t: Records, cols: tuple[str, str], read) -> tuple[list | None, list | None]:
    """Two optional columns that come together (scores, embeddings), read cell by cell."""
    present = [c for c in cols if t.has(c) and has_value(t.rows, c)]
    if not present:
        return None, None
    if len(present) == 1:
        other = cols[1] if present[0] == cols[0] else cols[0]
        raise InputDataError(f"{t.labels[0]}: column '{present[0]}' needs column '{other}' too")
    return [read(i, cols[0]) for i in range(len(t))], [read(i, cols[1]) for i in range(len(t))]


def _embeddings(t: Records) -> tuple[Tensor | None, Tensor | None]:
    """The precomputed ``(n, k)`` features of the chosen and rejected responses, one ``k`` for every cell."""
    a, b = _pair(t, ("chosen_embedding", "rejected_embedding"), t.vector)
    if a is None:
        return None, None
    k = a[0].shape[0]
    for col, vecs in (("chosen_embedding", a), ("rejected_embedding", b)):
        for i, v in enumerate(vecs):
            if v.shape[0] != k:
                raise t.error(i, col, f"{v.shape[0]} entries, expected {k} like the first row")
    return torch.as_tensor(np.stack(a)), torch.as_tensor(np.stack(b))


def _soft_labels(t, n: int) -> tuple[Tensor | None, Tensor | None]:
    """``probability`` (NaN where empty: a hard row) strictly between 0 and 1, and ``tolerance`` (>= 0, 0 where
    empty), or ``(None, None)`` without a filled probability column.  A soft row takes no margin."""
    if not (t.has("probability") and has_value(t.rows, "probability")):
        if t.has("tolerance") and has_value(t.rows, "tolerance"):
            i = next(i for i in range(n) if t.number(i, "tolerance", allow_empty=True) is not None)
            raise t.error(i, "tolerance", "a tolerance needs a probability (it is the BTL band's half-width)")
        return None, None
    prob, tol = [], []
    for i in range(n):
        q = t.number(i, "probability", what="a probability strictly between 0 and 1", minimum=0.0, maximum=1.0,
                     allow_empty=True)
        if q is not None and q in (0.0, 1.0):
            raise t.error(i, "probability", f"{q:g} is a hard label: write the row without a probability (chosen "
                                            "is the preferred response), with a margin if you want one")
        tau = t.number(i, "tolerance", what="a tolerance >= 0", minimum=0.0, allow_empty=True) \
            if t.has("tolerance") else None
        if q is None and tau is not None:
            raise t.error(i, "tolerance", "a tolerance needs a probability (it is the BTL band's half-width)")
        if q is not None and t.has("margin") and t.number(i, "margin", allow_empty=True) not in (None, 0.0):
            raise t.error(i, "margin", "a soft row (with a probability) takes no margin: its band is "
                                       "|G(chosen) - G(rejected) - logit(probability)| <= tolerance")
        prob.append(math.nan if q is None else q)
        tol.append(0.0 if tau is None else tau)
    return torch.tensor(prob, dtype=torch.float64), torch.tensor(tol, dtype=torch.float64)


def read_preference_log(path: str | Path) -> PreferenceLog:
    """Read a preference log (``.jsonl``, ``.parquet`` or ``.csv``); see the module docstring for the columns."""
    t = read_records(path, PREFERENCE_COLUMNS, OPTIONAL_PREFERENCE_COLUMNS,
                     vector_columns=("chosen_embedding", "rejected_embedding"))
    n = len(t)
    texts = {c: tuple(t.text(i, c, render_messages) for i in range(n)) for c in PREFERENCE_COLUMNS}
    margin = torch.tensor([t.number(i, "margin", what="a margin >= 0", minimum=0.0, allow_empty=True) or 0.0
                           for i in range(n)] if t.has("margin") else [0.0] * n, dtype=torch.float64)
    prob, tol = _soft_labels(t, n)
    audit = tuple(t.plain(i, "audit") for i in range(n)) if t.has("audit") else ("",) * n
    sc, sr = _pair(t, ("score_chosen", "score_rejected"), lambda i, c: t.number(i, c, what="a finite score"))
    sc, sr = (None, None) if sc is None else (torch.tensor(sc, dtype=torch.float64), torch.tensor(sr, dtype=torch.float64))
    ce, re_ = _embeddings(t)
    for i in range(n):
        if texts["chosen"][i] == texts["rejected"][i]:
            raise t.error(i, "rejected", "the same response as 'chosen': a pair compares two different responses")
    return PreferenceLog(name=t.name, labels=t.labels, prompts=texts["prompt"], chosen=texts["chosen"],
                         rejected=texts["rejected"], margin=margin, probability=prob, tolerance=tol, audit=audit,
                         score_chosen=sc, score_rejected=sr,
                         chosen_embedding=ce, rejected_embedding=re_, ignored=t.ignored)
