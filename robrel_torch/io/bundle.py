"""Audit bundles (format ``robrel-bundle/1``): reader :func:`read_bundle` and writer :func:`write_bundle`.

A bundle is a directory holding ``bundle.toml`` and CSV files; see ``docs/bundle-format.md``.
Every malformed input raises :class:`~robrel_torch.errors.InputDataError` whose message names
the file, row (1-based, header = row 1) or manifest key, the column and what was expected.
The reader never writes anything.
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet
from ..model.feedback import Demonstration, PolicyComparison, TrajectoryComparisons
from ..model.mdp import PROBABILITY_TOLERANCE, TabularMDP
from ..model.rewards import RewardSpace
from .csv_table import Table, read_table

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["FORMAT", "MANIFEST", "Bundle", "read_bundle", "write_bundle", "bundle_digest", "trajectory_id"]

FORMAT = "robrel-bundle/1"
MANIFEST = "bundle.toml"
TRAJECTORIES = "trajectories.csv"
POLICIES = "policies.csv"
PREFERENCES = "preferences.csv"
DEFAULT_AUDIT = "default"
_FEATURE_COL = re.compile(r"f(0|[1-9][0-9]*)")
#: Size limits (dense float64 tensors): reward entries H*S*A and transition entries H*S*A*S per environment.
MAX_REWARD_ENTRIES = 2 ** 26
MAX_TRANSITION_ENTRIES = 2 ** 28
_TOP_KEYS = {"format", "horizon", "states", "actions", "reward", "environment", "application", "demonstration",
             "policy_comparison", "solver"}


@dataclass(frozen=True, eq=False)
class Bundle:
    """A bundle read from disk, resolved to tensors.

    Attributes:
        path: the bundle directory (as given).
        H, S, A: horizon, states, actions.
        space: the reward space (tabular box, or features with a box on theta).
        environments: name -> :class:`TabularMDP`.
        datasets: name -> ``(states (n, H), actions (n, H))`` int64 trajectories.
        trajectory_ids: name -> the ids of its trajectories, in file order.
        policies: name -> stochastic policy ``(H, S, A)``.
        audits: audit name -> single :class:`FeasibleSet` (labels name each constraint), in
            order of first appearance.
        d1, d2: application occupancies ``(H, S, A)`` of ``policy1`` and ``policy2``.
        estimates: the manifest's numbers ``x``.
        reward_models: ``(path as written, theta (k,))`` in manifest order.
        solver: the manifest's ``[solver]`` table (validated).
        manifest: the raw manifest.
    """

    path: Path
    H: int
    S: int
    A: int
    space: RewardSpace
    environments: dict[str, TabularMDP]
    datasets: dict[str, tuple[Tensor, Tensor]]
    trajectory_ids: dict[str, tuple[str, ...]]
    policies: dict[str, Tensor]
    audits: dict[str, FeasibleSet]
    d1: Tensor
    d2: Tensor
    estimates: tuple[float, ...]
    reward_models: tuple[tuple[str, Tensor], ...]
    solver: dict[str, Any]
    demonstrations: tuple[Demonstration, ...] = ()
    demonstration_labels: tuple[str, ...] = ()
    policy_comparisons: tuple[PolicyComparison, ...] = ()
    policy_comparison_labels: tuple[str, ...] = ()
    trajectory_index: dict[str, tuple[str, int]] = field(default_factory=dict, repr=False)
    has_trajectories: bool = False
    manifest: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def c(self) -> Tensor:
        """``d1 - d2 (H, S, A)``, the application's objective in reward space."""
        return self.d1 - self.d2

    def digest(self) -> str:
        return bundle_digest(self.path)


# ---------------------------------------------------------------------------------------- helpers
def _err(key: str, message: str) -> InputDataError:
    return InputDataError(f"{MANIFEST}: {key}: {message}")


def _check_keys(table: Any, key: str, allowed: Sequence[str], required: Sequence[str] = ()) -> dict:
    if not isinstance(table, dict):
        raise _err(key, f"expected a table, got {type(table).__name__}")
    for k in table:
        if k not in allowed:
            raise _err(f"{key}.{k}" if key else k, f"unknown key; allowed keys: {', '.join(allowed)}")
    for k in required:
        if k not in table:
            raise _err(f"{key}.{k}" if key else k, "missing required key")
    return table


def _int(v: Any, key: str, lo: int = 0, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _err(key, f"expected an integer, got {v!r}")
    if v < lo or (hi is not None and v >= hi):
        raise _err(key, f"{v} out of range {lo}..{hi - 1}" if hi is not None else f"expected an integer >= {lo}, got {v}")
    return v


def _num(v: Any, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(key, f"expected a number, got {v!r}")
    if not math.isfinite(v):
        raise _err(key, f"expected a finite number, got {v!r}")
    return float(v)


def _str(v: Any, key: str) -> str:
    if not isinstance(v, str) or v.strip() == "":
        raise _err(key, f"expected a non-empty string, got {v!r}")
    return v


def _real(p: Path, what: str) -> Path:
    """``p.resolve()``; a symlink loop, a NUL byte or an over-long name is an :class:`InputDataError`."""
    try:
        return p.resolve()
    except RuntimeError:  # Python < 3.13: symlink loop
        raise InputDataError(f"{what}: symlink loop") from None
    except ValueError as exc:  # embedded NUL byte
        raise InputDataError(f"{what}: invalid path ({exc})") from None
    except OSError as exc:
        raise InputDataError(f"{what}: invalid path ({exc.strerror or exc})") from None


def _is_file(p: Path) -> bool:
    try:
        return p.is_file()
    except (OSError, ValueError):
        return False


def _is_dir(p: Path) -> bool:
    try:
        return p.is_dir()
    except (OSError, ValueError):
        return False


def _resolve(root: Path, rel: Any, key: str) -> Path:
    """``root / rel`` after checking that it stays inside the bundle (symlinks resolved) and exists."""
    rel = _str(rel, key)
    if "\x00" in rel:
        raise _err(key, f"path {rel!r} contains a NUL character")
    if Path(rel).is_absolute():
        raise _err(key, f"path '{rel}' is absolute; expected a path relative to the bundle directory")
    base = _real(root, str(root))
    p = _real(root / rel, f"{MANIFEST}: {key}: path '{rel}'")
    if p != base and base not in p.parents:
        raise _err(key, f"path '{rel}' leaves the bundle directory")
    if not _is_file(p):
        raise _err(key, f"file '{rel}' not found in the bundle" + (" (it is a directory)" if _is_dir(p) else ""))
    return p


def _fixed_file(root: Path, name: str) -> Path | None:
    p = root / name
    if not (p.exists() or p.is_symlink()):
        return None
    base = _real(root, str(root))
    rp = _real(p, name)
    if base not in rp.parents:
        raise InputDataError(f"{name}: the file leaves the bundle directory (symlink to {rp})")
    return rp


def bundle_digest(path: str | os.PathLike) -> str:
    """SHA-256 over every file of the bundle directory (relative paths and contents)."""
    root = Path(path)
    h = hashlib.sha256()
    for p in sorted(q for q in root.rglob("*") if q.is_file()):
        rel = p.relative_to(root).as_posix()
        if "__pycache__" in rel:
            continue
        h.update(rel.encode() + b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


# ---------------------------------------------------------------------------------------- sections
def _read_transitions(root: Path, rel: str, key: str, H: int, S: int, A: int) -> Tensor:
    path = _resolve(root, rel, key)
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
    nsteps = H - 1 if staged else 1
    bad = ((sums[:nsteps] - 1).abs() > PROBABILITY_TOLERANCE).nonzero().tolist()  # vectorised
    for h, s, a in bad[:1]:  # the first offending (step, state, action)
        kk = (h if staged else None, s, a)
        total = float(sums[h, s, a])
        where = f"step {h}, " if staged else ""
        if kk not in first:
            raise InputDataError(f"{rel}: no rows for {where}state {s}, action {a}; "
                                 "expected next_state probabilities summing to 1")
        raise t.error(first[kk], "prob", f"probabilities of {where}state {s}, action {a} "
                                         f"sum to {total:.9g}, expected 1")
    if staged:  # step H-1 is unused: keep given rows when valid, else a placeholder law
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
    return p


def _read_initial(env: dict, key: str, S: int) -> Tensor:
    has_state, has_law = "initial_state" in env, "initial" in env
    if has_state == has_law:
        raise _err(f"{key}.initial_state", "give exactly one of initial_state = INT or initial = [[state, prob], ...]")
    mu = torch.zeros(S, dtype=torch.float64)
    if has_state:
        mu[_int(env["initial_state"], f"{key}.initial_state", 0, S)] = 1.0
        return mu
    law = env["initial"]
    if not isinstance(law, list) or not law:
        raise _err(f"{key}.initial", "expected a non-empty list of [state, prob] pairs")
    seen = set()
    for i, pair in enumerate(law):
        k = f"{key}.initial[{i}]"
        if not isinstance(pair, list) or len(pair) != 2:
            raise _err(k, f"expected a [state, prob] pair, got {pair!r}")
        s = _int(pair[0], k, 0, S)
        q = _num(pair[1], k)
        if q < 0:
            raise _err(k, f"negative probability {q}")
        if s in seen:
            raise _err(k, f"state {s} given twice")
        seen.add(s)
        mu[s] = q
    if abs(float(mu.sum()) - 1) > PROBABILITY_TOLERANCE:
        raise _err(f"{key}.initial", f"probabilities sum to {float(mu.sum()):.9g}, expected 1")
    return mu


def _read_trajectories(path: Path, H: int, S: int, A: int):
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


def _read_policies(path: Path, H: int, S: int, A: int) -> dict[str, Tensor]:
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


def _read_features(root: Path, rel: str, key: str, H: int, S: int, A: int) -> Tensor:
    path = _resolve(root, rel, key)
    probe = read_table(path, rel, ("state",), ("step", "action"), extra=_FEATURE_COL)
    fcols = [c for c in probe.columns if _FEATURE_COL.fullmatch(c)]
    k = len(fcols)
    if k == 0:
        raise InputDataError(f"{rel} row 1: no feature columns; expected columns f0, ..., f{{k-1}}")
    expected = [f"f{i}" for i in range(k)]
    if sorted(fcols, key=lambda c: int(c[1:])) != expected:
        missing = [c for c in expected if c not in fcols]
        raise InputDataError(f"{rel} row 1: feature columns must be f0..f{k - 1} without gaps; missing "
                             f"{', '.join(missing)}")
    full = probe.has("step") or probe.has("action")
    if full and not (probe.has("step") and probe.has("action")):
        miss = "step" if not probe.has("step") else "action"
        raise InputDataError(f"{rel} row 1: missing column '{miss}'; expected step, state, action, f0.. "
                             "or state, f0..")
    phi = torch.zeros((H, S, A, k) if full else (S, k), dtype=torch.float64)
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
    need = H * S * A if full else S
    if len(seen) != need:
        import itertools
        space = itertools.product(range(H), range(S), range(A)) if full else ((s,) for s in range(S))
        miss = next(i for i in space if i not in seen)
        raise InputDataError(f"{rel}: no row for {'(step, state, action)' if full else 'state'} "
                             f"{miss if full else miss[0]}; every one must be covered")
    if not full:
        phi = phi[None, :, None, :].expand(H, S, A, k).contiguous()
    return phi


def _read_reward_model(root: Path, rel: str, key: str, space: RewardSpace) -> Tensor:
    path = _resolve(root, rel, key)
    H, S, A = space.shape
    probe = read_table(path, rel, (), ("step", "state", "action", "reward", "feature", "weight"))
    cols = set(probe.columns)
    if cols == {"feature", "weight"}:
        if space.is_tabular:
            raise InputDataError(f"{rel} row 1: columns feature, weight describe a feature reward, but the bundle "
                                 "has tabular rewards; expected columns step, state, action, reward")
        k = space.dim
        theta = torch.zeros(k, dtype=torch.float64)
        seen: dict[int, int] = {}
        for row, cells in probe.rows:
            i = probe.integer(row, cells, "feature", upper=k, what="feature index")
            if i in seen:
                raise probe.error(row, "feature", f"feature {i} given twice (first in row {seen[i]})")
            seen[i] = row
            theta[i] = probe.number(row, cells, "weight", what="a finite weight")
        if len(seen) != k:
            miss = next(i for i in range(k) if i not in seen)
            raise InputDataError(f"{rel}: no row for feature {miss}; every feature 0..{k - 1} needs a weight")
        return theta
    if cols != {"step", "state", "action", "reward"}:
        exp = "step, state, action, reward" + ("" if space.is_tabular else " or feature, weight")
        missing = [c for c in ("step", "state", "action", "reward") if c not in cols]
        extra = sorted(cols - {"step", "state", "action", "reward"})
        detail = (f"missing column(s) {', '.join(missing)}" if missing else "") + \
                 ("; " if missing and extra else "") + (f"unexpected column(s) {', '.join(extra)}" if extra else "")
        raise InputDataError(f"{rel} row 1: {detail}; expected columns {exp}")
    r = torch.zeros(H, S, A, dtype=torch.float64)
    seen2: dict[tuple, int] = {}
    for row, cells in probe.rows:
        idx = (probe.integer(row, cells, "step", upper=H, what="step"),
               probe.integer(row, cells, "state", upper=S, what="state"),
               probe.integer(row, cells, "action", upper=A, what="action"))
        if idx in seen2:
            raise probe.error(row, None, f"duplicate (step, state, action) {idx}; first given in row {seen2[idx]}")
        seen2[idx] = row
        r[idx] = probe.number(row, cells, "reward", what="a finite reward")
    if len(seen2) != H * S * A:
        import itertools
        miss = next(i for i in itertools.product(range(H), range(S), range(A)) if i not in seen2)
        raise InputDataError(f"{rel}: no row for (step, state, action) {miss}; every one must be covered")
    try:
        return space.parameters_of(r)
    except InputDataError as exc:
        raise InputDataError(f"{rel}: {exc}") from None


def _bound(v: Any, key: str, k: int | None, default: float) -> Tensor | float:
    if v is None:
        return default
    if isinstance(v, list):
        if k is None:
            raise _err(key, "a list needs feature rewards (reward.features); tabular bounds are scalars")
        if len(v) != k:
            raise _err(key, f"expected {k} entries (one per feature), got {len(v)}")
        return torch.tensor([_num(x, f"{key}[{i}]") for i, x in enumerate(v)], dtype=torch.float64)
    return _num(v, key)


# ---------------------------------------------------------------------------------------- reader
SOLVER_KEYS = ("method", "iterations", "step_size", "radius")


def _parse_solver(table: Any) -> dict:
    """The ``[solver]`` table: ``method = "pdsm" | "lp"``, ``iterations``, ``step_size``, ``radius``."""
    solver = dict(_check_keys(table, "solver", SOLVER_KEYS))
    if "method" in solver and solver["method"] not in ("pdsm", "lp"):
        raise _err("solver.method", f"expected \"pdsm\" or \"lp\", got {solver['method']!r}")
    if "iterations" in solver:
        _int(solver["iterations"], "solver.iterations", 1)
    for kk in ("step_size", "radius"):
        if kk in solver and _num(solver[kk], f"solver.{kk}") <= 0:
            raise _err(f"solver.{kk}", f"expected a positive number, got {solver[kk]!r}")
        if kk in solver:
            solver[kk] = float(solver[kk])
    return solver


def read_solver_settings(path: str | os.PathLike) -> dict:
    """A settings file holding only a ``[solver]`` table (the manifest's keys), e.g. ``audits/road_paper_settings.toml``."""
    p = Path(path)
    try:
        table = tomllib.loads(p.read_bytes().decode("utf-8-sig"))
    except FileNotFoundError:
        raise InputDataError(f"{p}: settings file not found") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputDataError(f"{p}: not a UTF-8 TOML file ({exc})") from None
    try:
        unknown = sorted(set(table) - {"solver"})
        if unknown:
            raise _err(unknown[0], "unknown key; a settings file holds only a [solver] table")
        return _parse_solver(table.get("solver", {}))
    except InputDataError as exc:
        raise InputDataError(str(exc).replace(f"{MANIFEST}:", f"{p}:", 1)) from None


def read_bundle(path: str | os.PathLike, *, preferences: bool = True) -> Bundle:
    """Read and validate a bundle directory; raise :class:`InputDataError` when anything is malformed.

    ``preferences=False`` skips ``preferences.csv`` (the one audit ``default`` then has no
    trajectory comparison): used by :mod:`robrel_torch.distributed`, which reads it with dask.
    """
    root = Path(path)
    if not root.exists():
        raise InputDataError(f"{root}: bundle directory not found")
    if not root.is_dir():
        raise InputDataError(f"{root}: not a directory (a bundle is a directory holding {MANIFEST})")
    mpath = root / MANIFEST
    if not mpath.is_file():
        raise InputDataError(f"{MANIFEST}: not found in {root}")
    try:
        text = mpath.read_bytes().decode("utf-8-sig")
        man = tomllib.loads(text)
    except OSError as exc:
        raise InputDataError(f"{MANIFEST}: cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise InputDataError(f"{MANIFEST}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputDataError(f"{MANIFEST}: invalid TOML ({exc})") from None

    _check_keys(man, "", sorted(_TOP_KEYS), ("format", "horizon", "states", "actions", "application"))
    if man["format"] != FORMAT:
        raise _err("format", f"expected \"{FORMAT}\", got {man['format']!r}")
    H = _int(man["horizon"], "horizon", 1)
    S = _int(man["states"], "states", 1)
    A = _int(man["actions"], "actions", 1)
    if H * S * A > MAX_REWARD_ENTRIES:
        raise _err("horizon", f"H*S*A = {H}*{S}*{A} = {H * S * A} reward entries exceed this reader's limit "
                              f"{MAX_REWARD_ENTRIES}")
    if isinstance(man.get("environment"), dict) and man["environment"] and H * S * A * S > MAX_TRANSITION_ENTRIES:
        raise _err("states", f"H*S*A*S = {H * S * A * S} dense transition entries per environment exceed this "
                             f"reader's limit {MAX_TRANSITION_ENTRIES}")

    # reward space
    rew = _check_keys(man.get("reward", {}), "reward", ("features", "lower", "upper"))
    phi = _read_features(root, rew["features"], "reward.features", H, S, A) if "features" in rew else None
    k = None if phi is None else int(phi.shape[-1])
    lower = _bound(rew.get("lower"), "reward.lower", k, 0.0)
    upper = _bound(rew.get("upper"), "reward.upper", k, 1.0)
    lo_t = torch.as_tensor(lower, dtype=torch.float64)
    hi_t = torch.as_tensor(upper, dtype=torch.float64)
    if (lo_t > hi_t).any():
        i = int((lo_t > hi_t).reshape(-1).nonzero()[0])
        raise _err("reward.lower", f"lower {float(lo_t.reshape(-1)[i] if lo_t.dim() else lo_t)} exceeds upper "
                                   f"{float(hi_t.reshape(-1)[i] if hi_t.dim() else hi_t)}" + (f" (feature {i})" if lo_t.dim() else ""))
    space = RewardSpace.tabular(H, S, A, lower=lower, upper=upper) if phi is None else \
        RewardSpace.linear(phi, lower=lower, upper=upper)

    # environments
    envs_raw = man.get("environment", {})
    if not isinstance(envs_raw, dict):
        raise _err("environment", "expected tables [environment.NAME]")
    environments: dict[str, TabularMDP] = {}
    for name, env in envs_raw.items():
        key = f"environment.{name}"
        _check_keys(env, key, ("transitions", "initial_state", "initial"), ("transitions",))
        p = _read_transitions(root, env["transitions"], f"{key}.transitions", H, S, A)
        mu = _read_initial(env, key, S)
        try:
            environments[name] = TabularMDP(p, mu)
        except InputDataError as exc:
            raise _err(key, str(exc)) from None

    # datasets and policies
    tpath = _fixed_file(root, TRAJECTORIES)
    ppath = _fixed_file(root, POLICIES)
    datasets, traj_ids, traj_index = ({}, {}, {}) if tpath is None else _read_trajectories(tpath, H, S, A)
    policies = {} if ppath is None else _read_policies(ppath, H, S, A)
    both = sorted(set(datasets) & set(policies))
    if both:
        raise InputDataError(f"{POLICIES}: policy '{both[0]}' is also a dataset in {TRAJECTORIES}; dataset and "
                             "policy names share one namespace")
    occ_cache: dict[tuple[str, str | None], Tensor] = {}

    def occupancy_of(name: Any, key: str, env_name: str | None, env_key: str) -> Tensor:
        name = _str(name, key)
        if name in datasets:
            if (name, None) not in occ_cache:
                st, ac = datasets[name]
                n = st.shape[0]
                d = torch.zeros(H, S, A, dtype=torch.float64)
                hh = torch.arange(H).expand(n, H)
                d.index_put_((hh.reshape(-1), st.reshape(-1), ac.reshape(-1)),
                             torch.full((n * H,), 1.0 / n, dtype=torch.float64), accumulate=True)
                occ_cache[(name, None)] = d
            return occ_cache[(name, None)]
        if name in policies:
            if env_name is None:
                raise _err(env_key, f"missing required key ('{name}' is a policy, whose occupancy needs an environment)")
            if (name, env_name) not in occ_cache:
                occ_cache[(name, env_name)] = environments[env_name].occupancy(policies[name])
            return occ_cache[(name, env_name)]
        known = sorted(datasets) + sorted(policies)
        files = [f for f, present in ((TRAJECTORIES, tpath), (POLICIES, ppath)) if present is not None]
        raise _err(key, f"unknown dataset or policy '{name}' (known: {', '.join(known) or 'none'}; "
                        f"read from: {', '.join(files) or 'no trajectories.csv or policies.csv in the bundle'})")

    def env_of(tab: dict, key: str, required: bool) -> str | None:
        if "environment" not in tab:
            if required:
                raise _err(f"{key}.environment", "missing required key")
            return None
        e = _str(tab["environment"], f"{key}.environment")
        if e not in environments:
            raise _err(f"{key}.environment", f"unknown environment '{e}' (known: {', '.join(environments) or 'none'})")
        return e

    # application
    app = _check_keys(man["application"], "application",
                      ("policy1", "policy2", "environment", "estimates", "reward_models"), ("policy1", "policy2"))
    app_env = env_of(app, "application", False)
    d1 = occupancy_of(app["policy1"], "application.policy1", app_env, "application.environment")
    d2 = occupancy_of(app["policy2"], "application.policy2", app_env, "application.environment")
    est = app.get("estimates", [])
    if not isinstance(est, list):
        raise _err("application.estimates", "expected a list of numbers")
    estimates = tuple(_num(x, f"application.estimates[{i}]") for i, x in enumerate(est))
    rms = app.get("reward_models", [])
    if not isinstance(rms, list):
        raise _err("application.reward_models", "expected a list of paths")
    reward_models = tuple((_str(p, f"application.reward_models[{i}]"),
                           _read_reward_model(root, p, f"application.reward_models[{i}]", space))
                          for i, p in enumerate(rms))

    # demonstrations
    demos_raw = man.get("demonstration", [])
    if not isinstance(demos_raw, list):
        raise _err("demonstration", "expected an array of tables [[demonstration]]")
    demos, demo_labels = [], []
    for i, dm in enumerate(demos_raw):
        key = f"demonstration[{i}]"
        _check_keys(dm, key, ("expert", "environment", "t"), ("expert", "environment"))
        e = env_of(dm, key, True)
        occ = occupancy_of(dm["expert"], f"{key}.expert", e, f"{key}.environment")
        t = _num(dm.get("t", 0.0), f"{key}.t")
        try:
            demos.append(Demonstration(environments[e], occ, t))
        except InputDataError as exc:
            raise _err(key, str(exc)) from None
        demo_labels.append(f"demonstration {i + 1}")

    # policy comparisons
    pcs_raw = man.get("policy_comparison", [])
    if not isinstance(pcs_raw, list):
        raise _err("policy_comparison", "expected an array of tables [[policy_comparison]]")
    pcs, pc_labels = [], []
    for i, pc in enumerate(pcs_raw):
        key = f"policy_comparison[{i}]"
        _check_keys(pc, key, ("preferred", "rejected", "environment", "t"), ("preferred", "rejected"))
        e = env_of(pc, key, False)
        dp = occupancy_of(pc["preferred"], f"{key}.preferred", e, f"{key}.environment")
        dr = occupancy_of(pc["rejected"], f"{key}.rejected", e, f"{key}.environment")
        pcs.append(PolicyComparison(dp, dr, _num(pc.get("t", 0.0), f"{key}.t")))
        pc_labels.append(f"policy_comparison {i + 1}")

    # solver
    solver = _parse_solver(man.get("solver", {}))

    # preferences -> audits
    traj_present = tpath is not None
    audits_rows: dict[str, list] = {}
    common: list = []
    pref_path = _fixed_file(root, PREFERENCES) if preferences else None
    if pref_path is not None:
        t = read_table(pref_path, PREFERENCES, ("preferred", "rejected"), ("t", "audit"))
        audits_rows, common = parse_preferences(t, traj_index, traj_present)
    audits = build_audits(space, datasets, demos, demo_labels, pcs, pc_labels, audits_rows, common)

    return Bundle(path=root, H=H, S=S, A=A, space=space, environments=environments, datasets=datasets,
                  trajectory_ids=traj_ids, policies=policies, audits=audits, d1=d1, d2=d2, estimates=estimates,
                  reward_models=reward_models, solver=solver, demonstrations=tuple(demos),
                  demonstration_labels=tuple(demo_labels), policy_comparisons=tuple(pcs),
                  policy_comparison_labels=tuple(pc_labels), trajectory_index=traj_index,
                  has_trajectories=traj_present, manifest=man)


def parse_preferences(t: Table, traj_index: Mapping[str, tuple[str, int]], traj_present: bool = True):
    """Rows of a preferences table -> ``(per-audit items in order of first appearance, common items)``;
    an item is ``(preferred (dataset, i), rejected (dataset, i), t, label)``."""
    audits_rows: dict[str, list] = {}
    common: list = []
    for row, cells in t.rows:
        ids = []
        for col in ("preferred", "rejected"):
            tid = t.text(row, cells, col)
            if tid not in traj_index:
                raise t.error(row, col, f"unknown trajectory '{tid}'" + (
                    f" (not in {TRAJECTORIES})" if traj_present else f" ({TRAJECTORIES} is absent)"))
            ids.append(traj_index[tid])
        thr = t.number(row, cells, "t", allow_empty=True, what="a finite threshold t") if t.has("t") else 0.0
        aud = cells.get("audit", "")
        item = (ids[0], ids[1], thr, f"{PREFERENCES} row {row}", row)
        if aud == "":
            common.append(item)
        else:
            audits_rows.setdefault(aud, []).append(item)
    return audits_rows, common


def build_audits(space: RewardSpace, datasets, demos, demo_labels, pcs, pc_labels, audits_rows: Mapping[str, list],
                 common: Sequence) -> dict[str, FeasibleSet]:
    """One single feasible set per audit (``default`` when no row names an audit)."""
    H = space.shape[0]
    names = list(audits_rows) or [DEFAULT_AUDIT]
    audits: dict[str, FeasibleSet] = {}
    for name in names:
        items = sorted(list(common) + list(audits_rows.get(name, [])), key=lambda it: it[4])
        if items:
            ps = torch.stack([datasets[it[0][0]][0][it[0][1]] for it in items])
            pa = torch.stack([datasets[it[0][0]][1][it[0][1]] for it in items])
            rs = torch.stack([datasets[it[1][0]][0][it[1][1]] for it in items])
            ra = torch.stack([datasets[it[1][0]][1][it[1][1]] for it in items])
            tt = torch.tensor([it[2] for it in items], dtype=torch.float64)
        else:
            ps = pa = rs = ra = torch.zeros(0, H, dtype=torch.int64)
            tt = torch.zeros(0, dtype=torch.float64)
        tcs = TrajectoryComparisons(ps, pa, rs, ra, tt)
        labels = list(demo_labels) + [it[3] for it in items] + list(pc_labels)
        audits[name] = FeasibleSet(space, list(demos), tcs, list(pcs), labels=labels)
    return audits


# ---------------------------------------------------------------------------------------- writer
def trajectory_id(dataset: str, i: int) -> str:
    """The id :func:`write_bundle` gives trajectory ``i`` (0-based) of ``dataset``."""
    return f"{dataset}-{i}"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise InputDataError(f"write_bundle: non-finite number {v}")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if torch.is_tensor(v):
        return _toml_value(v.tolist())
    raise InputDataError(f"write_bundle: cannot write {type(v).__name__} to TOML")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_value(k)


def _write_csv(path: Path, header: Sequence[str], rows) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for r in rows:
            w.writerow([repr(x) if isinstance(x, float) else x for x in r])


def write_bundle(
    path: str | os.PathLike,
    *,
    environments: Mapping[str, TabularMDP],
    application: Mapping[str, Any],
    policies: Mapping[str, Tensor] = {},
    datasets: Mapping[str, tuple[Tensor, Tensor]] = {},
    preferences: Sequence[Mapping[str, Any]] = (),
    demonstrations: Sequence[Mapping[str, Any]] = (),
    policy_comparisons: Sequence[Mapping[str, Any]] = (),
    features: Tensor | None = None,
    lower: float | Sequence[float] | Tensor | None = None,
    upper: float | Sequence[float] | Tensor | None = None,
    reward_models: Mapping[str, Tensor] = {},
    solver: Mapping[str, Any] | None = None,
    shape: tuple[int, int, int] | None = None,
) -> Path:
    """Write a bundle directory (created if needed) from Python objects; return its path.

    Args:
        environments: name -> :class:`TabularMDP` (written as ``env_NAME.csv`` with a step column).
        application: the ``[application]`` table: ``policy1``, ``policy2``, optional
            ``environment``, ``estimates``; ``reward_models`` defaults to the keys of ``reward_models``.
        policies: name -> stochastic policy ``(H, S, A)`` (``policies.csv``).
        datasets: name -> ``(states (n, H), actions (n, H))``; trajectory ``i`` gets the id
            :func:`trajectory_id` ``(name, i)`` (``trajectories.csv``).
        preferences: rows of ``preferences.csv``: ``preferred``, ``rejected`` (trajectory ids),
            optional ``t`` and ``audit``.
        demonstrations, policy_comparisons: the ``[[demonstration]]`` / ``[[policy_comparison]]`` tables.
        features: ``(H, S, A, k)`` features (``features.csv``) or ``None`` for tabular rewards.
        lower, upper: the box (scalars, or one entry per feature).
        reward_models: manifest path -> theta ``(k,)`` (``feature, weight`` for feature rewards)
            or a tabular reward ``(H, S, A)``.
        solver: the ``[solver]`` table.
        shape: ``(H, S, A)`` when there is no environment to take it from.
    """
    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    if shape is None:
        if not environments:
            raise InputDataError("write_bundle: give shape=(H, S, A) or at least one environment")
        shape = next(iter(environments.values())).shape
    H, S, A = shape
    lines = [f'format = "{FORMAT}"', f"horizon = {H}", f"states = {S}", f"actions = {A}", ""]
    reward: dict[str, Any] = {}
    if features is not None:
        phi = torch.as_tensor(features, dtype=torch.float64)
        k = phi.shape[-1]
        _write_csv(root / "features.csv", ["step", "state", "action"] + [f"f{i}" for i in range(k)],
                   ([h, s, a] + [float(x) for x in phi[h, s, a]] for h in range(H) for s in range(S) for a in range(A)))
        reward["features"] = "features.csv"
    for key, v in (("lower", lower), ("upper", upper)):
        if v is not None:
            reward[key] = [float(x) for x in torch.as_tensor(v).reshape(-1)] if (
                torch.is_tensor(v) and v.dim() > 0) or isinstance(v, (list, tuple)) else float(v)
    if reward:
        lines.append("[reward]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in reward.items()]
        lines.append("")
    for name, mdp in environments.items():
        fname = f"env_{re.sub(r'[^A-Za-z0-9_-]', '_', name)}.csv"
        p = mdp.transitions
        nz = p.nonzero().tolist()
        _write_csv(root / fname, ["step", "state", "action", "next_state", "prob"],
                   ([h, s, a, s2, float(p[h, s, a, s2])] for h, s, a, s2 in nz))
        lines.append(f"[environment.{_toml_key(name)}]")
        lines.append(f'transitions = "{fname}"')
        mu = mdp.initial
        if int((mu > 0).sum()) == 1 and float(mu.max()) == 1.0:
            lines.append(f"initial_state = {int(mu.argmax())}")
        else:
            lines.append("initial = " + _toml_value([[int(s), float(mu[s])] for s in mu.nonzero().reshape(-1).tolist()]))
        lines.append("")
    app = dict(application)
    if reward_models and "reward_models" not in app:
        app["reward_models"] = list(reward_models)
    for rel, theta in reward_models.items():
        theta = torch.as_tensor(theta, dtype=torch.float64)
        if features is not None and theta.dim() == 1:
            _write_csv(root / rel, ["feature", "weight"], ([i, float(x)] for i, x in enumerate(theta)))
        else:
            r = theta.reshape(H, S, A)
            _write_csv(root / rel, ["step", "state", "action", "reward"],
                       ([h, s, a, float(r[h, s, a])] for h in range(H) for s in range(S) for a in range(A)))
    lines.append("[application]")
    lines += [f"{k} = {_toml_value(v)}" for k, v in app.items()]
    lines.append("")
    for dm in demonstrations:
        lines.append("[[demonstration]]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in dm.items()]
        lines.append("")
    for pc in policy_comparisons:
        lines.append("[[policy_comparison]]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in pc.items()]
        lines.append("")
    if solver:
        lines.append("[solver]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in solver.items()]
        lines.append("")
    (root / MANIFEST).write_text("\n".join(lines), encoding="utf-8")
    if policies:
        rows = []
        for name, pi in policies.items():
            pi = torch.as_tensor(pi, dtype=torch.float64)
            for h, s, a in pi.nonzero().tolist():
                rows.append([name, h, s, a, float(pi[h, s, a])])
        _write_csv(root / POLICIES, ["policy", "step", "state", "action", "prob"], rows)
    if datasets:
        rows = []
        for name, (st, ac) in datasets.items():
            for i in range(st.shape[0]):
                for h in range(H):
                    rows.append([name, trajectory_id(name, i), h, int(st[i, h]), int(ac[i, h])])
        _write_csv(root / TRAJECTORIES, ["dataset", "trajectory", "step", "state", "action"], rows)
    if preferences:
        with_audit = any(p.get("audit") for p in preferences)
        header = ["preferred", "rejected", "t"] + (["audit"] if with_audit else [])
        rows = []
        for p in preferences:
            t = p.get("t")
            row = [p["preferred"], p["rejected"], "" if t is None else float(t)]
            if with_audit:
                row.append(p.get("audit") or "")
            rows.append(row)
        _write_csv(root / PREFERENCES, header, rows)
    return root
