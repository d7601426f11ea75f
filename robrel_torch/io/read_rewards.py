"""Rewards in a bundle: the manifest's ``[reward]`` table (features CSV and box), and reward-model CSVs."""

from __future__ import annotations

import itertools
import re
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.rewards import RewardSpace
from .bundle_paths import resolve_in_bundle
from .csv_table import Table, read_table
from .manifest import as_number, check_keys, manifest_error

__all__ = ["read_reward_space", "read_features", "read_reward_model"]

_FEATURE_COL = re.compile(r"f(0|[1-9][0-9]*)")
_TABULAR_COLS = ("step", "state", "action", "reward")


def read_reward_space(man: dict, root: Path, H: int, S: int, A: int) -> RewardSpace:
    """``[reward]``: ``features`` (default: tabular rewards), ``lower``, ``upper`` (defaults 0 and 1)."""
    rew = check_keys(man.get("reward", {}), "reward", ("features", "lower", "upper"))
    phi = read_features(root, rew["features"], "reward.features", H, S, A) if "features" in rew else None
    k = None if phi is None else int(phi.shape[-1])
    lower = _bound(rew.get("lower"), "reward.lower", k, 0.0)
    upper = _bound(rew.get("upper"), "reward.upper", k, 1.0)
    lo_t = torch.as_tensor(lower, dtype=torch.float64)
    hi_t = torch.as_tensor(upper, dtype=torch.float64)
    if (lo_t > hi_t).any():
        i = int((lo_t > hi_t).reshape(-1).nonzero()[0])
        lo_i = float(lo_t.reshape(-1)[i] if lo_t.dim() else lo_t)
        hi_i = float(hi_t.reshape(-1)[i] if hi_t.dim() else hi_t)
        raise manifest_error("reward.lower", f"lower {lo_i} exceeds upper {hi_i}" + (f" (feature {i})" if lo_t.dim() else ""))
    try:
        if phi is None:
            return RewardSpace.tabular(H, S, A, lower=lower, upper=upper)
        return RewardSpace.linear(phi, lower=lower, upper=upper)
    except InputDataError as exc:  # e.g. rewards beyond MAX_REWARD: name the table they come from
        raise manifest_error("reward", str(exc).removeprefix("reward space: ")) from None


def _bound(v: Any, key: str, k: int | None, default: float) -> Tensor | float:
    if v is None:
        return default
    if isinstance(v, list):
        if k is None:
            raise manifest_error(key, "a list needs feature rewards (reward.features); tabular bounds are scalars")
        if len(v) != k:
            raise manifest_error(key, f"expected {k} entries (one per feature), got {len(v)}")
        return torch.tensor([as_number(x, f"{key}[{i}]") for i, x in enumerate(v)], dtype=torch.float64)
    return as_number(v, key)


def read_features(root: Path, rel: str, key: str, H: int, S: int, A: int) -> Tensor:
    """A features CSV (``step, state, action, f0..`` or ``state, f0..``) -> ``(H, S, A, k)``."""
    path = resolve_in_bundle(root, rel, key)
    probe = read_table(path, rel, ("state",), ("step", "action"), extra=_FEATURE_COL)
    expected = _feature_columns(probe, rel)
    full = probe.has("step") or probe.has("action")
    if full and not (probe.has("step") and probe.has("action")):
        miss = "step" if not probe.has("step") else "action"
        raise InputDataError(f"{rel} row 1: missing column '{miss}'; expected step, state, action, f0.. "
                             "or state, f0..")
    phi = torch.zeros((H, S, A, len(expected)) if full else (S, len(expected)), dtype=torch.float64)
    seen: dict[tuple, int] = {}
    for row, cells in probe.rows:
        idx = (probe.integer(row, cells, "step", upper=H, what="step"),) if full else ()
        idx += (probe.integer(row, cells, "state", upper=S, what="state"),)
        if full:
            idx += (probe.integer(row, cells, "action", upper=A, what="action"),)
        if idx in seen:
            raise probe.error(row, None, f"duplicate {'(step, state, action)' if full else 'state'} {idx}; "
                                         f"first given in row {seen[idx]}")
        seen[idx] = row
        phi[idx] = torch.tensor([probe.number(row, cells, c, what="a finite feature value") for c in expected],
                                dtype=torch.float64)
    if len(seen) != (H * S * A if full else S):
        space = itertools.product(range(H), range(S), range(A)) if full else ((s,) for s in range(S))
        miss = next(i for i in space if i not in seen)
        raise InputDataError(f"{rel}: no row for {'(step, state, action)' if full else 'state'} "
                             f"{miss if full else miss[0]}; every one must be covered")
    if not full:
        phi = phi[None, :, None, :].expand(H, S, A, len(expected)).contiguous()
    return phi


def _feature_columns(probe: Table, rel: str) -> list[str]:
    """``["f0", ..., "f{k-1}"]``: the feature columns, which must have no gap."""
    fcols = [c for c in probe.columns if _FEATURE_COL.fullmatch(c)]
    k = len(fcols)
    if k == 0:
        raise InputDataError(f"{rel} row 1: no feature columns; expected columns f0, ..., f{{k-1}}")
    expected = [f"f{i}" for i in range(k)]
    if sorted(fcols, key=lambda c: int(c[1:])) != expected:
        missing = [c for c in expected if c not in fcols]
        raise InputDataError(f"{rel} row 1: feature columns must be f0..f{k - 1} without gaps; missing "
                             f"{', '.join(missing)}")
    return expected


def read_reward_model(root: Path, rel: str, key: str, space: RewardSpace) -> Tensor:
    """A reward-model CSV -> theta ``(k,)``: ``feature, weight`` (feature rewards) or a full tabular
    reward ``step, state, action, reward`` (mapped to theta; it must lie in the features' span)."""
    path = resolve_in_bundle(root, rel, key)
    probe = read_table(path, rel, (), ("step", "state", "action", "reward", "feature", "weight"))
    cols = set(probe.columns)
    if cols == {"feature", "weight"}:
        if space.is_tabular:
            raise InputDataError(f"{rel} row 1: columns feature, weight describe a feature reward, but the bundle "
                                 "has tabular rewards; expected columns step, state, action, reward")
        return _theta(probe, rel, space.dim)
    if cols != set(_TABULAR_COLS):
        exp = ", ".join(_TABULAR_COLS) + ("" if space.is_tabular else " or feature, weight")
        missing = [c for c in _TABULAR_COLS if c not in cols]
        extra = sorted(cols - set(_TABULAR_COLS))
        detail = (f"missing column(s) {', '.join(missing)}" if missing else "") + \
                 ("; " if missing and extra else "") + (f"unexpected column(s) {', '.join(extra)}" if extra else "")
        raise InputDataError(f"{rel} row 1: {detail}; expected columns {exp}")
    r = _tabular(probe, rel, space.shape)
    try:
        return space.parameters_of(r)
    except InputDataError as exc:
        raise InputDataError(f"{rel}: {exc}") from None


def _theta(probe: Table, rel: str, k: int) -> Tensor:
    theta, seen = probe.per_feature(k, "weight", "a finite weight")
    if len(seen) != k:
        miss = next(i for i in range(k) if i not in seen)
        raise InputDataError(f"{rel}: no row for feature {miss}; every feature 0..{k - 1} needs a weight")
    return theta


def _tabular(probe: Table, rel: str, shape: tuple[int, int, int]) -> Tensor:
    H, S, A = shape
    r, seen = probe.per_step_state_action(shape, "reward", "a finite reward")
    if len(seen) != H * S * A:
        miss = next(i for i in itertools.product(range(H), range(S), range(A)) if i not in seen)
        raise InputDataError(f"{rel}: no row for (step, state, action) {miss}; every one must be covered")
    return r
