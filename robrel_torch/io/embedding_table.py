"""``--featurizer table:FILE``: vectors per ``(prompt, response)`` pair, from a Parquet or JSONL file.

Columns ``prompt``, ``response`` (text, or conversational messages rendered as the readers do) and
``embedding`` (a list of ``k`` floats, the same ``k`` on every row).  A pair is looked up exactly; a
pair given twice must have the same vector.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..errors import InputDataError
from ..text.featurizer import LookupFeaturizer, render_messages
from .record_table import read_records

__all__ = ["read_embedding_table"]


def read_embedding_table(path: str | Path) -> LookupFeaturizer:
    """The :class:`~robrel_torch.text.featurizer.LookupFeaturizer` of the table at ``path`` (``.parquet`` / ``.jsonl``)."""
    if Path(path).suffix.lower() not in (".parquet", ".jsonl", ".json"):
        raise InputDataError(f"table:{path}: expected a .parquet or .jsonl file")
    t = read_records(path, ("prompt", "response", "embedding"), vector_columns=("embedding",))
    pairs, rows, seen = [], [], {}
    k = None
    for i in range(len(t)):
        pair = (t.text(i, "prompt", render_messages), t.text(i, "response", render_messages))
        vec = t.vector(i, "embedding")
        if k is None:
            k = vec.shape[0]
        elif vec.shape[0] != k:
            raise t.error(i, "embedding", f"{vec.shape[0]} entries, expected {k} like the first row")
        if pair in seen:
            if not np.array_equal(rows[seen[pair]], vec):
                raise t.error(i, "embedding", f"pair given twice with different vectors (first at {t.labels[seen[pair]]})")
            continue
        seen[pair] = len(pairs)
        pairs.append(pair)
        rows.append(vec)
    return LookupFeaturizer(pairs, torch.as_tensor(np.stack(rows)), f"table:{path}")
