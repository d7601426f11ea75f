"""Behaviour in a bundle: ``trajectories.csv`` (datasets of rollouts), ``policies.csv`` (stochastic
policies), and :class:`Occupancies`, which turns a dataset or policy name of the manifest into an
occupancy measure ``(H, S, A)``."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.mdp import PROBABILITY_TOLERANCE, TabularMDP
from .bundle import POLICIES, TRAJECTORIES
from .csv_table import read_table
from .manifest import as_text, manifest_error

__all__ = ["read_trajectories", "read_policies", "Occupancies"]


def read_trajectories(path: Path, H: int, S: int, A: int):
    """``trajectories.csv`` -> ``(datasets, trajectory_ids, trajectory_index)``.

    ``datasets``: name -> ``(states (n, H), actions (n, H))`` int64 in file order;
    ``trajectory_ids``: name -> its ids; ``trajectory_index``: id -> ``(dataset, i)``.
    """
    t = read_table(path, TRAJECTORIES, ("dataset", "trajectory", "step", "state", "action"))
    info: dict[str, dict] = {}
    order: dict[str, list[str]] = {}
    for row, cells in t.rows:
        ds = t.text(row, cells, "dataset")
        tid = t.text(row, cells, "trajectory")
        h = t.integer(row, cells, "step", upper=H, what="step")
        s = t.integer(row, cells, "state", upper=S, what="state")
        a = t.integer(row, cells, "action", upper=A, what="action")
        rec = info.get(tid)
        if rec is None:
            rec = info[tid] = {"dataset": ds, "row": row, "steps": {}}
            order.setdefault(ds, []).append(tid)
        elif rec["dataset"] != ds:
            raise t.error(row, "trajectory", f"trajectory id '{tid}' is already used in dataset '{rec['dataset']}' "
                                             f"(row {rec['row']}); trajectory ids must be unique across the file")
        if h in rec["steps"]:
            raise t.error(row, "step", f"trajectory '{tid}' has step {h} twice (first in row {rec['steps'][h][0]})")
        rec["steps"][h] = (row, s, a)
    datasets: dict[str, tuple[Tensor, Tensor]] = {}
    for ds, tids in order.items():
        st = torch.empty(len(tids), H, dtype=torch.int64)
        ac = torch.empty(len(tids), H, dtype=torch.int64)
        for i, tid in enumerate(tids):
            rec = info[tid]
            if len(rec["steps"]) != H:
                miss = [h for h in range(H) if h not in rec["steps"]]
                raise t.error(rec["row"], "step", f"trajectory '{tid}' lacks step(s) {', '.join(map(str, miss))}; "
                                                  f"expected exactly {H} rows with steps 0..{H - 1}")
            for h, (_, s, a) in rec["steps"].items():
                st[i, h], ac[i, h] = s, a
        datasets[ds] = (st, ac)
    traj = {tid: (ds, i) for ds, tids in order.items() for i, tid in enumerate(tids)}
    return datasets, {k: tuple(v) for k, v in order.items()}, traj


def read_policies(path: Path, H: int, S: int, A: int) -> dict[str, Tensor]:
    """``policies.csv`` -> name -> ``(H, S, A)`` action probabilities (absent rows are 0)."""
    t = read_table(path, POLICIES, ("policy", "step", "state", "action", "prob"))
    pols: dict[str, Tensor] = {}
    seen: dict[tuple, int] = {}
    first: dict[tuple, int] = {}
    first_row: dict[str, int] = {}
    for row, cells in t.rows:
        name = t.text(row, cells, "policy")
        h = t.integer(row, cells, "step", upper=H, what="step")
        s = t.integer(row, cells, "state", upper=S, what="state")
        a = t.integer(row, cells, "action", upper=A, what="action")
        q = t.number(row, cells, "prob", nonnegative=True, what="a probability")
        k = (name, h, s, a)
        if k in seen:
            raise t.error(row, None, f"duplicate (policy, step, state, action) = ('{name}', {h}, {s}, {a}); "
                                     f"first given in row {seen[k]}")
        seen[k] = row
        first.setdefault((name, h, s), row)
        first_row.setdefault(name, row)
        if name not in pols:
            pols[name] = torch.zeros(H, S, A, dtype=torch.float64)
        pols[name][h, s, a] = q
    for name, pi in pols.items():
        sums = pi.sum(-1)
        bad = ((sums - 1).abs() > PROBABILITY_TOLERANCE).nonzero().tolist()  # vectorised: S may be large
        for h, s in bad[:1]:  # the first offending (step, state)
            total = float(sums[h, s])
            r = first.get((name, h, s), first_row[name])
            what = "no rows" if (name, h, s) not in first else f"probabilities sum to {total:.9g}"
            raise t.error(r, "prob", f"policy '{name}', step {h}, state {s}: {what}, expected action "
                                     "probabilities summing to 1")
    return pols


class Occupancies:
    """Manifest names -> occupancies ``(H, S, A)``: a dataset's empirical one (``count / n``), a
    policy's exact one in the named environment; each computed once.

    ``shape``: ``(H, S, A)``; ``files`` names the files the names were read from (for the
    unknown-name error).
    """

    def __init__(self, shape: tuple[int, int, int], datasets: Mapping[str, tuple[Tensor, Tensor]],
                 policies: Mapping[str, Tensor], environments: Mapping[str, TabularMDP],
                 files: tuple[str, ...]) -> None:
        both = sorted(set(datasets) & set(policies))
        if both:
            raise InputDataError(f"{POLICIES}: policy '{both[0]}' is also a dataset in {TRAJECTORIES}; dataset and "
                                 "policy names share one namespace")
        self.shape = shape
        self.datasets, self.policies, self.environments = datasets, policies, environments
        self.files = files
        self._cache: dict[tuple[str, str | None], Tensor] = {}

    def environment(self, table: dict, key: str, required: bool) -> str | None:
        """The table's ``environment`` (checked to exist); ``None`` when absent and not required."""
        if "environment" not in table:
            if required:
                raise manifest_error(f"{key}.environment", "missing required key")
            return None
        e = as_text(table["environment"], f"{key}.environment")
        if e not in self.environments:
            raise manifest_error(f"{key}.environment",
                                 f"unknown environment '{e}' (known: {', '.join(self.environments) or 'none'})")
        return e

    def of(self, name: Any, key: str, env_name: str | None, env_key: str) -> Tensor:
        """The occupancy of dataset or policy ``name`` (manifest key ``key``), in ``env_name`` for a policy."""
        name = as_text(name, key)
        if name in self.datasets:
            if (name, None) not in self._cache:
                self._cache[(name, None)] = _empirical(*self.datasets[name], self.shape)
            return self._cache[(name, None)]
        if name in self.policies:
            if env_name is None:
                raise manifest_error(env_key, f"missing required key ('{name}' is a policy, whose occupancy "
                                              "needs an environment)")
            if (name, env_name) not in self._cache:
                self._cache[(name, env_name)] = self.environments[env_name].occupancy(self.policies[name])
            return self._cache[(name, env_name)]
        known = sorted(self.datasets) + sorted(self.policies)
        raise manifest_error(key, f"unknown dataset or policy '{name}' (known: {', '.join(known) or 'none'}; "
                                  f"read from: {', '.join(self.files) or 'no trajectories.csv or policies.csv in the bundle'})")


def _empirical(st: Tensor, ac: Tensor, shape: tuple[int, int, int]) -> Tensor:
    """The empirical occupancy ``(H, S, A)`` of trajectories ``(n, H)``: ``count / n`` (the paper's Eq. 7)."""
    H, S, A = shape
    n = st.shape[0]
    d = torch.zeros(H, S, A, dtype=torch.float64)
    hh = torch.arange(H).expand(n, H)
    d.index_put_((hh.reshape(-1), st.reshape(-1), ac.reshape(-1)),
                 torch.full((n * H,), 1.0 / n, dtype=torch.float64), accumulate=True)
    return d
