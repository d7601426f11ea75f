"""Write a bundle (format ``robrel-bundle/1``) from Python objects: :func:`write_bundle` of a :class:`BundleSpec`.

The files are those :func:`~robrel_torch.io.bundle_read.read_bundle` reads back: ``bundle.toml``,
``env_NAME.csv`` per environment (with a ``step`` column), ``policies.csv``, ``trajectories.csv``
(trajectory ``i`` of dataset ``D`` gets the id :func:`trajectory_id` ``(D, i)``), ``preferences.csv``,
``features.csv`` and the reward models.  Floats are written with ``repr`` (they read back exactly).
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.mdp import TabularMDP
from .bundle import FORMAT, MANIFEST, POLICIES, PREFERENCES, TRAJECTORIES
from ..model.path_input import as_path
from .toml_text import toml_key, toml_table, toml_value

__all__ = ["BundleSpec", "write_bundle", "trajectory_id"]


@dataclass(frozen=True, eq=False)
class BundleSpec:
    """Everything :func:`write_bundle` writes.

    Attributes:
        environments: name -> :class:`TabularMDP` (``env_NAME.csv`` with a step column).
        application: the ``[application]`` table: ``policy1``, ``policy2``, optional
            ``environment``, ``estimates``; ``reward_models`` defaults to the keys of ``reward_models``.
        policies: name -> stochastic policy ``(H, S, A)`` (``policies.csv``).
        datasets: name -> ``(states (n, H), actions (n, H))`` (``trajectories.csv``).
        preferences: rows of ``preferences.csv``: ``preferred``, ``rejected`` (trajectory ids),
            optional ``t`` (``None``: an empty cell), ``audit``, ``probability`` and ``tolerance`` (BTL rows).
        demonstrations, policy_comparisons: the ``[[demonstration]]`` / ``[[policy_comparison]]`` tables.
        linear_feedback: the ``[[linear_feedback]]`` rows, each ``{"coefficients": g, "t": t}`` with ``g`` a
            tensor ``(H, S, A)`` (written per step, state, action) or ``(k,)`` (per feature), and an
            optional ``"path"`` (default ``linear_feedback_N.csv``).
        feedback: the ``[feedback]`` table (``temperature``); ``None`` or empty: no table.
        features: ``(H, S, A, k)`` features (``features.csv``) or ``None`` for tabular rewards.
        lower, upper: the box (scalars, or one entry per feature); ``None``: the format's defaults.
        reward_models: manifest path -> theta ``(k,)`` (``feature, weight`` for feature rewards)
            or a tabular reward ``(H, S, A)``.
        solver: the ``[solver]`` table (``None`` or empty: no table).
        shape: ``(H, S, A)``; ``None``: the first environment's.
    """

    environments: Mapping[str, TabularMDP]
    application: Mapping[str, Any]
    policies: Mapping[str, Tensor] = field(default_factory=dict)
    datasets: Mapping[str, tuple[Tensor, Tensor]] = field(default_factory=dict)
    preferences: Sequence[Mapping[str, Any]] = ()
    demonstrations: Sequence[Mapping[str, Any]] = ()
    policy_comparisons: Sequence[Mapping[str, Any]] = ()
    features: Tensor | None = None
    lower: float | Sequence[float] | Tensor | None = None
    upper: float | Sequence[float] | Tensor | None = None
    reward_models: Mapping[str, Tensor] = field(default_factory=dict)
    solver: Mapping[str, Any] | None = None
    shape: tuple[int, int, int] | None = None
    linear_feedback: Sequence[Mapping[str, Any]] = ()
    feedback: Mapping[str, Any] | None = None

    def resolved_shape(self) -> tuple[int, int, int]:
        """``(H, S, A)``: :attr:`shape`, else the first environment's."""
        if self.shape is not None:
            return tuple(self.shape)
        if not self.environments:
            raise InputDataError("write_bundle: give shape=(H, S, A) or at least one environment")
        return next(iter(self.environments.values())).shape


def trajectory_id(dataset: str, i: int) -> str:
    """The id :func:`write_bundle` gives trajectory ``i`` (0-based) of ``dataset``."""
    return f"{dataset}-{i}"


def write_bundle(path: str | os.PathLike, spec: BundleSpec) -> Path:
    """Write the bundle ``spec`` into the directory ``path`` (created if needed); return its path."""
    root = as_path(path, "write_bundle: path")
    if not isinstance(spec, BundleSpec):
        raise InputDataError(f"write_bundle: spec must be a BundleSpec, got {type(spec).__name__}")
    root.mkdir(parents=True, exist_ok=True)
    H, S, A = spec.resolved_shape()
    lines = [f'format = "{FORMAT}"', f"horizon = {H}", f"states = {S}", f"actions = {A}", ""]
    lines += _reward_section(root, spec, (H, S, A))
    for name, mdp in spec.environments.items():
        lines += _environment_section(root, name, mdp)
    lines += _application_section(root, spec, (H, S, A))
    lines += [x for dm in spec.demonstrations for x in toml_table("[[demonstration]]", dm.items())]
    lines += [x for pc in spec.policy_comparisons for x in toml_table("[[policy_comparison]]", pc.items())]
    lines += _linear_feedback_section(root, spec.linear_feedback)
    if spec.feedback:
        lines += toml_table("[feedback]", spec.feedback.items())
    if spec.solver:
        lines += toml_table("[solver]", spec.solver.items())
    (root / MANIFEST).write_text("\n".join(lines), encoding="utf-8")
    if spec.policies:
        _write_policies(root / POLICIES, spec.policies)
    if spec.datasets:
        _write_trajectories(root / TRAJECTORIES, spec.datasets, H)
    if spec.preferences:
        _write_preferences(root / PREFERENCES, spec.preferences)
    return root


def _write_csv(path: Path, header: Sequence[str], rows) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for r in rows:
            w.writerow([repr(x) if isinstance(x, float) else x for x in r])


def _reward_section(root: Path, spec: BundleSpec, shape: tuple[int, int, int]) -> list[str]:
    """``features.csv`` (when features are given) and the ``[reward]`` table (none when it would be empty)."""
    H, S, A = shape
    reward: dict[str, Any] = {}
    if spec.features is not None:
        phi = torch.as_tensor(spec.features, dtype=torch.float64)
        k = phi.shape[-1]
        _write_csv(root / "features.csv", ["step", "state", "action"] + [f"f{i}" for i in range(k)],
                   ([h, s, a] + [float(x) for x in phi[h, s, a]] for h in range(H) for s in range(S) for a in range(A)))
        reward["features"] = "features.csv"
    for key, v in (("lower", spec.lower), ("upper", spec.upper)):
        if v is not None:
            listed = (torch.is_tensor(v) and v.dim() > 0) or isinstance(v, (list, tuple))
            reward[key] = [float(x) for x in torch.as_tensor(v).reshape(-1)] if listed else float(v)
    return toml_table("[reward]", reward.items()) if reward else []


def _environment_section(root: Path, name: str, mdp: TabularMDP) -> list[str]:
    """``env_NAME.csv`` (the non-zero transitions) and the ``[environment.NAME]`` table."""
    fname = f"env_{re.sub(r'[^A-Za-z0-9_-]', '_', name)}.csv"
    p = mdp.transitions
    _write_csv(root / fname, ["step", "state", "action", "next_state", "prob"],
               ([h, s, a, s2, float(p[h, s, a, s2])] for h, s, a, s2 in p.nonzero().tolist()))
    lines = [f"[environment.{toml_key(name)}]", f'transitions = "{fname}"']
    mu = mdp.initial
    if int((mu > 0).sum()) == 1 and float(mu.max()) == 1.0:
        lines.append(f"initial_state = {int(mu.argmax())}")
    else:
        lines.append("initial = " + toml_value([[int(s), float(mu[s])] for s in mu.nonzero().reshape(-1).tolist()]))
    return lines + [""]


def _application_section(root: Path, spec: BundleSpec, shape: tuple[int, int, int]) -> list[str]:
    """The reward-model CSVs and the ``[application]`` table."""
    H, S, A = shape
    app = dict(spec.application)
    if spec.reward_models and "reward_models" not in app:
        app["reward_models"] = list(spec.reward_models)
    for rel, theta in spec.reward_models.items():
        theta = torch.as_tensor(theta, dtype=torch.float64)
        if spec.features is not None and theta.dim() == 1:
            _write_csv(root / rel, ["feature", "weight"], ([i, float(x)] for i, x in enumerate(theta)))
        else:
            r = theta.reshape(H, S, A)
            _write_csv(root / rel, ["step", "state", "action", "reward"],
                       ([h, s, a, float(r[h, s, a])] for h in range(H) for s in range(S) for a in range(A)))
    return toml_table("[application]", app.items())


def _write_policies(path: Path, policies: Mapping[str, Tensor]) -> None:
    rows = []
    for name, pi in policies.items():
        pi = torch.as_tensor(pi, dtype=torch.float64)
        for h, s, a in pi.nonzero().tolist():
            rows.append([name, h, s, a, float(pi[h, s, a])])
    _write_csv(path, ["policy", "step", "state", "action", "prob"], rows)


def _write_trajectories(path: Path, datasets: Mapping[str, tuple[Tensor, Tensor]], H: int) -> None:
    rows = []
    for name, (st, ac) in datasets.items():
        for i in range(st.shape[0]):
            for h in range(H):
                rows.append([name, trajectory_id(name, i), h, int(st[i, h]), int(ac[i, h])])
    _write_csv(path, ["dataset", "trajectory", "step", "state", "action"], rows)


def _linear_feedback_section(root: Path, rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """One coefficients CSV and one ``[[linear_feedback]]`` table per row."""
    lines: list[str] = []
    for i, lf in enumerate(rows):
        rel = lf.get("path", f"linear_feedback_{i + 1}.csv")
        g = torch.as_tensor(lf["coefficients"], dtype=torch.float64)
        if g.dim() == 1:
            _write_csv(root / rel, ["feature", "coefficient"], ([j, float(x)] for j, x in enumerate(g) if x != 0))
        else:
            _write_csv(root / rel, ["step", "state", "action", "coefficient"],
                       ([h, s, a, float(g[h, s, a])] for h, s, a in g.nonzero().tolist()))
        table = {"coefficients": rel, **({"t": float(lf["t"])} if lf.get("t") is not None else {})}
        lines += toml_table("[[linear_feedback]]", table.items())
    return lines


def _write_preferences(path: Path, preferences: Sequence[Mapping[str, Any]]) -> None:
    with_audit = any(p.get("audit") for p in preferences)
    btl = [c for c in ("probability", "tolerance") if any(p.get(c) is not None for p in preferences)]
    header = ["preferred", "rejected", "t"] + (["audit"] if with_audit else []) + btl
    rows = []
    for p in preferences:
        t = p.get("t")
        row = [p["preferred"], p["rejected"], "" if t is None else float(t)]
        if with_audit:
            row.append(p.get("audit") or "")
        row += ["" if p.get(c) is None else float(p[c]) for c in btl]
        rows.append(row)
    _write_csv(path, header, rows)
