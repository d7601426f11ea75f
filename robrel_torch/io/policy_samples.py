"""Sampled responses of the compared policies: ``policy, prompt, response`` rows, optional ``score`` and ``embedding``.

Columns (:func:`read_policy_samples`; JSONL, Parquet or CSV as :mod:`~robrel_torch.io.record_table` reads them):
``policy`` (a name), ``prompt`` and ``response`` (text or conversational messages), optional ``score`` (the
reward model's score of the sample: every row of a compared policy needs one when the column is there)
and optional ``embedding`` (precomputed features, a list of floats).  :func:`pick_policies` picks the
two compared policies: those named, or the first two in file order.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ..errors import InputDataError
from ..text.featurizer import render_messages
from .record_table import has_value, read_records

__all__ = ["PolicySamples", "read_policy_samples", "pick_policies", "SAMPLE_COLUMNS"]

SAMPLE_COLUMNS = ("policy", "prompt", "response")


@dataclass(frozen=True, eq=False)
class PolicySamples:
    """``n`` samples: ``labels``, ``policy``, ``prompts``, ``responses`` ``(n,)``; ``score (n,)`` float64 with NaN
    where a cell is empty, or ``None``; ``embedding (n, k)`` or ``None``; ``policies`` in file order."""

    name: str
    labels: tuple[str, ...]
    policy: tuple[str, ...]
    prompts: tuple[str, ...]
    responses: tuple[str, ...]
    score: Tensor | None
    embedding: Tensor | None
    policies: tuple[str, ...]
    ignored: tuple[str, ...] = ()

    def rows_of(self, policy: str) -> Tensor:
        """Indices ``(n_p,)`` of the samples of ``policy``."""
        return torch.tensor([i for i, p in enumerate(self.policy) if p == policy], dtype=torch.long)


def read_policy_samples(path: str | Path) -> PolicySamples:
    """Read policy samples; see the module docstring."""
    t = read_records(path, SAMPLE_COLUMNS, ("score", "embedding"), vector_columns=("embedding",))
    n = len(t)
    policy = tuple(t.plain(i, "policy", allow_empty=False) for i in range(n))
    prompts = tuple(t.text(i, "prompt", render_messages) for i in range(n))
    responses = tuple(t.text(i, "response", render_messages) for i in range(n))
    score = None
    if t.has("score") and has_value(t.rows, "score"):
        vals = [t.number(i, "score", what="a finite score", allow_empty=True) for i in range(n)]
        score = torch.tensor([np.nan if v is None else v for v in vals], dtype=torch.float64)
    emb = None
    if t.has("embedding") and has_value(t.rows, "embedding"):
        vecs = [t.vector(i, "embedding") for i in range(n)]
        for i, v in enumerate(vecs):
            if v.shape[0] != vecs[0].shape[0]:
                raise t.error(i, "embedding", f"{v.shape[0]} entries, expected {vecs[0].shape[0]} like the first row")
        emb = torch.as_tensor(np.stack(vecs))
    return PolicySamples(t.name, t.labels, policy, prompts, responses, score, emb,
                         tuple(dict.fromkeys(policy)), t.ignored)


def pick_policies(samples: PolicySamples, names: tuple[str, str] | None) -> tuple[str, str]:
    """The compared policies ``(P1, P2)``: ``names`` (each must have samples), else the first two in file order;
    with scores, every sample of both needs one."""
    if not isinstance(samples, PolicySamples):
        raise InputDataError(f"pick_policies: samples must be PolicySamples (read_policy_samples), got "
                             f"{type(samples).__name__}")
    if names is not None and not (isinstance(names, (tuple, list)) and len(names) == 2
                                  and all(isinstance(n, str) for n in names)):
        raise InputDataError(f"--policies: expected two policy names P1,P2, got {names!r}")
    names = None if names is None else (names[0], names[1])
    if names is None:
        if len(samples.policies) < 2:
            raise InputDataError(f"{samples.name}: samples of {len(samples.policies)} policy "
                                 f"({', '.join(samples.policies)}), expected at least two to compare")
        names = (samples.policies[0], samples.policies[1])
    if names[0] == names[1]:
        raise InputDataError(f"--policies: the two compared policies must differ, got {names[0]!r} twice")
    for p in names:
        if p not in samples.policies:
            raise InputDataError(f"--policies: {samples.name} has no samples of policy {p!r} "
                                 f"(policies: {', '.join(samples.policies)})")
    if samples.score is not None:
        for i, p in enumerate(samples.policy):
            if p in names and bool(torch.isnan(samples.score[i])):
                raise InputDataError(f"{samples.labels[i]}, column 'score': empty cell, expected a finite score "
                                     f"(every sample of policy {p!r} needs one)")
    return names
