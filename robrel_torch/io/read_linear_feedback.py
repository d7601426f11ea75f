"""General linear feedback in a bundle: the manifest's ``[[linear_feedback]]`` tables and their coefficient CSVs.

Each table is one constraint ``<g, r> <= t`` (``coefficients = "PATH.csv"``, ``t`` default 0),
for judgements no named feedback covers (e.g. "this state-action is worth at most 0.8 of this
trajectory": ``g = e_(h,s,a) - 0.8 d^omega``).  The CSV gives ``g`` either per
``(step, state, action)`` (columns ``step, state, action, coefficient``: ``<g, r> = sum g_h(s, a)
r_h(s, a)``, pulled back through the features for feature rewards) or, for feature rewards, per
feature (columns ``feature, coefficient``: ``<g, theta>``).  Absent rows mean 0; a repeated
``(step, state, action)`` or feature is an error.  Labels: ``linear feedback N`` (1-based,
manifest order).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.feedback import LinearFeedback, feedback_label
from ..model.rewards import RewardSpace
from .bundle_paths import resolve_in_bundle
from .csv_table import Table, read_table
from .manifest import as_number, as_text, check_keys, manifest_error

__all__ = ["LINEAR_FEEDBACK_KEYS", "read_linear_feedback", "read_coefficients"]

#: The keys of a ``[[linear_feedback]]`` table.
LINEAR_FEEDBACK_KEYS = ("coefficients", "t")
_TABULAR = ("step", "state", "action", "coefficient")
_FEATURE = ("feature", "coefficient")


def read_linear_feedback(man: dict, root: Path, space: RewardSpace) -> tuple[LinearFeedback | None, list[str]]:
    """``[[linear_feedback]]`` -> one :class:`LinearFeedback` (``(mL, k)`` theta-space rows; ``None`` without
    any table) and the labels ``linear feedback N``."""
    raw = man.get("linear_feedback", [])
    if not isinstance(raw, list):
        raise manifest_error("linear_feedback", "expected an array of tables [[linear_feedback]]")
    rows, ts, labels = [], [], []
    for i, tab in enumerate(raw):
        key = f"linear_feedback[{i}]"
        check_keys(tab, key, LINEAR_FEEDBACK_KEYS, ("coefficients",))
        rel = as_text(tab["coefficients"], f"{key}.coefficients")
        rows.append(read_coefficients(root, rel, f"{key}.coefficients", space))
        ts.append(as_number(tab.get("t", 0.0), f"{key}.t"))
        labels.append(feedback_label("linear_feedback", i))
    if not rows:
        return None, []
    return LinearFeedback(torch.stack(rows), torch.tensor(ts, dtype=torch.float64)), labels


def read_coefficients(root: Path, rel: str, key: str, space: RewardSpace) -> Tensor:
    """A coefficients CSV -> the theta-space row ``g (k,)`` float64 (see the module docstring)."""
    path = resolve_in_bundle(root, rel, key)
    probe = read_table(path, rel, ("coefficient",), ("step", "state", "action", "feature"))
    cols = set(probe.columns)
    if cols == set(_FEATURE):
        if space.is_tabular:
            raise InputDataError(f"{rel} row 1: columns feature, coefficient give a row per feature, but the bundle "
                                 "has tabular rewards; expected columns step, state, action, coefficient")
        return _per_feature(probe, space.dim)
    if cols != set(_TABULAR):
        exp = ", ".join(_TABULAR) + ("" if space.is_tabular else " or feature, coefficient")
        raise InputDataError(f"{rel} row 1: columns {', '.join(probe.columns)}; expected columns {exp}")
    w = _per_entry(probe, space.shape)
    return LinearFeedback.from_reward_coefficients(space, w.unsqueeze(0), torch.zeros(1)).coefficients[0] \
        .to(torch.float64)


def _per_feature(probe: Table, k: int) -> Tensor:
    return probe.per_feature(k, "coefficient", "a finite coefficient")[0]


def _per_entry(probe: Table, shape: tuple[int, int, int]) -> Tensor:
    return probe.per_step_state_action(shape, "coefficient", "a finite coefficient")[0]
