"""The manifest's ``[environment.NAME]`` tables: a transitions CSV and an initial state or law each."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.mdp import PROBABILITY_TOLERANCE, TabularMDP
from .csv_table import Table, read_table
from .manifest import as_int, as_number, check_keys, manifest_error
from .bundle_paths import resolve_in_bundle

__all__ = ["read_environments", "read_transitions", "read_initial"]


def read_environments(man: dict, root: Path, H: int, S: int, A: int) -> dict[str, TabularMDP]:
    """Every ``[environment.NAME]`` table -> ``{NAME: TabularMDP}`` in manifest order."""
    envs_raw = man.get("environment", {})
    if not isinstance(envs_raw, dict):
        raise manifest_error("environment", "expected tables [environment.NAME]")
    environments: dict[str, TabularMDP] = {}
    for name, env in envs_raw.items():
        key = f"environment.{name}"
        check_keys(env, key, ("transitions", "initial_state", "initial"), ("transitions",))
        p = read_transitions(root, env["transitions"], f"{key}.transitions", H, S, A)
        mu = read_initial(env, key, S)
        try:
            environments[name] = TabularMDP(p, mu)
        except InputDataError as exc:
            raise manifest_error(key, str(exc)) from None
    return environments


def read_transitions(root: Path, rel: str, key: str, H: int, S: int, A: int) -> Tensor:
    """A transitions CSV (``[step,] state, action, next_state, prob``) -> ``(H, S, A, S)``.

    Without ``step`` the same law holds at every stage; with it, step ``H - 1`` is optional and
    unused (a placeholder law where no row gives one).
    """
    path = resolve_in_bundle(root, rel, key)
    t = read_table(path, rel, ("state", "action", "next_state", "prob"), ("step",))
    staged = t.has("step")
    p = torch.zeros(H, S, A, S, dtype=torch.float64)
    seen: dict[tuple, int] = {}
    first: dict[tuple, int] = {}
    for row, cells in t.rows:
        h = t.integer(row, cells, "step", upper=H, what="step") if staged else None
        s = t.integer(row, cells, "state", upper=S, what="state")
        a = t.integer(row, cells, "action", upper=A, what="action")
        s2 = t.integer(row, cells, "next_state", upper=S, what="next_state")
        q = t.number(row, cells, "prob", nonnegative=True, what="a probability")
        k = (h, s, a, s2)
        if k in seen:
            raise t.error(row, None, f"duplicate (step, state, action, next_state) = "
                                     f"({h if staged else '*'}, {s}, {a}, {s2}); first given in row {seen[k]}")
        seen[k] = row
        first.setdefault((h, s, a), row)
        if staged:
            p[h, s, a, s2] = q
        else:
            p[:, s, a, s2] = q
    sums = p.sum(-1)
    _check_sums(t, rel, sums, first, staged, H - 1 if staged else 1)
    if staged:
        _last_step(t, p, sums, first)
    return p


def _check_sums(t: Table, rel: str, sums: Tensor, first: dict, staged: bool, nsteps: int) -> None:
    """The first ``(step, state, action)`` of steps ``0..nsteps-1`` whose probabilities do not sum to 1."""
    bad = ((sums[:nsteps] - 1).abs() > PROBABILITY_TOLERANCE).nonzero().tolist()  # vectorised
    for h, s, a in bad[:1]:
        kk = (h if staged else None, s, a)
        where = f"step {h}, " if staged else ""
        if kk not in first:
            raise InputDataError(f"{rel}: no rows for {where}state {s}, action {a}; "
                                 "expected next_state probabilities summing to 1")
        raise t.error(first[kk], "prob", f"probabilities of {where}state {s}, action {a} "
                                         f"sum to {float(sums[h, s, a]):.9g}, expected 1")


def _last_step(t: Table, p: Tensor, sums: Tensor, first: dict) -> None:
    """Step ``H - 1`` is unused: keep the given rows when valid, else a placeholder law (stay put)."""
    H, S, A, _ = p.shape
    last = H - 1
    given = {(s, a) for (h, s, a) in first if h == last}
    missing = torch.ones(S, A, dtype=torch.bool)
    for s, a in given:
        missing[s, a] = False
    ms, ma = missing.nonzero(as_tuple=True)
    p[last, ms, ma] = 0.0
    p[last, ms, ma, ms] = 1.0
    for s, a in sorted(given):
        total = float(sums[last, s, a])
        if abs(total - 1) > PROBABILITY_TOLERANCE:
            raise t.error(first[(last, s, a)], "prob", f"probabilities of step {last}, state {s}, "
                                                       f"action {a} sum to {total:.9g}, expected 1")


def read_initial(env: dict, key: str, S: int) -> Tensor:
    """``initial_state = INT`` or ``initial = [[state, prob], ...]`` -> the initial law ``(S,)``."""
    has_state, has_law = "initial_state" in env, "initial" in env
    if has_state == has_law:
        raise manifest_error(f"{key}.initial_state",
                             "give exactly one of initial_state = INT or initial = [[state, prob], ...]")
    mu = torch.zeros(S, dtype=torch.float64)
    if has_state:
        mu[as_int(env["initial_state"], f"{key}.initial_state", 0, S)] = 1.0
        return mu
    law: Any = env["initial"]
    if not isinstance(law, list) or not law:
        raise manifest_error(f"{key}.initial", "expected a non-empty list of [state, prob] pairs")
    seen = set()
    for i, pair in enumerate(law):
        k = f"{key}.initial[{i}]"
        if not isinstance(pair, list) or len(pair) != 2:
            raise manifest_error(k, f"expected a [state, prob] pair, got {pair!r}")
        s = as_int(pair[0], k, 0, S)
        q = as_number(pair[1], k)
        if q < 0:
            raise manifest_error(k, f"negative probability {q}")
        if s in seen:
            raise manifest_error(k, f"state {s} given twice")
        seen.add(s)
        mu[s] = q
    if abs(float(mu.sum()) - 1) > PROBABILITY_TOLERANCE:
        raise manifest_error(f"{key}.initial", f"probabilities sum to {float(mu.sum()):.9g}, expected 1")
    return mu
