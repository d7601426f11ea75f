"""``[application]``: what a bundle's audits are for.

- ``kind = "policy"`` (the default; the table without ``kind`` is read exactly as before):
  ``policy1``, ``policy2``, ``environment``, ``estimates``, ``reward_models``; ``c = d^policy1 - d^policy2``.
- ``kind = "trajectory"``: ``trajectory1``, ``trajectory2`` (ids in ``trajectories.csv``), ``estimates``,
  ``reward_models``; ``c = d^w1 - d^w2``, the indicator occupancies.
- ``kind = "reward"``: ``loss = "linf"`` and ``reward_models``: the Chebyshev centre of each audit's
  feasible set and the worst-case loss of each reward model (no ``estimates``: a number is not a reward).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import torch
from torch import Tensor

from ..model.rewards import RewardSpace
from ..model.trajectory_occupancy import trajectory_occupancy
from .bundle import TRAJECTORIES
from .manifest import as_number, as_text, check_keys, manifest_error
from .read_rewards import read_reward_model
from .read_rollouts import Occupancies

__all__ = ["KINDS", "LOSSES", "Application", "read_application"]

#: The values of ``[application] kind``.
KINDS = ("policy", "trajectory", "reward")
#: The values of ``[application] loss`` (``kind = "reward"``).
LOSSES = ("linf",)
_KEYS = {
    "policy": (("kind", "policy1", "policy2", "environment", "estimates", "reward_models"), ("policy1", "policy2")),
    "trajectory": (("kind", "trajectory1", "trajectory2", "estimates", "reward_models"),
                   ("trajectory1", "trajectory2")),
    "reward": (("kind", "loss", "reward_models"), ("loss",)),
}


@dataclass(frozen=True, eq=False)
class Application:
    """The ``[application]`` table, resolved.

    Attributes:
        kind: ``"policy"``, ``"trajectory"`` or ``"reward"``.
        d1, d2: ``(H, S, A)`` occupancies whose difference is the objective ``c`` (zeros for ``"reward"``).
        estimates: the numbers ``x`` to audit (none for ``"reward"``).
        reward_models: ``(path as written, theta (k,))`` in manifest order.
        loss: ``"linf"`` for ``"reward"``, else ``None``.
    """

    kind: str
    d1: Tensor
    d2: Tensor
    estimates: tuple[float, ...]
    reward_models: tuple[tuple[str, Tensor], ...]
    loss: str | None = None


def read_application(man: dict, root: Path, occ: Occupancies, space: RewardSpace,
                     datasets: Mapping[str, tuple[Tensor, Tensor]],
                     trajectory_index: Mapping[str, tuple[str, int]], has_trajectories: bool) -> Application:
    """``[application]`` -> :class:`Application`; every error names the key (``bundle.toml: application.KEY: ...``)."""
    raw = man["application"]
    kind = _kind(raw)
    if kind == "reward" and isinstance(raw, dict) and "estimates" in raw:
        raise manifest_error("application.estimates", 'kind "reward" audits rewards, not numbers; give the rewards '
                                                      "as reward_models")
    allowed, required = _KEYS[kind]
    app = check_keys(raw, "application", allowed, required)
    models = _reward_models(app, root, space)
    if kind == "reward":
        loss = as_text(app["loss"], "application.loss")
        if loss not in LOSSES:
            raise manifest_error("application.loss", f'expected "linf" (the only loss implemented), got {loss!r}')
        zeros = torch.zeros(space.shape, dtype=torch.float64)
        return Application("reward", zeros, zeros, (), models, loss)
    if kind == "trajectory":
        d1, d2 = (_trajectory(app, f"trajectory{i}", space, datasets, trajectory_index, has_trajectories)
                  for i in (1, 2))
    else:
        env = occ.environment(app, "application", False)
        d1 = occ.of(app["policy1"], "application.policy1", env, "application.environment")
        d2 = occ.of(app["policy2"], "application.policy2", env, "application.environment")
    return Application(kind, d1, d2, _estimates(app), models)


def _kind(raw: object) -> str:
    if not isinstance(raw, dict) or "kind" not in raw:
        return "policy"
    kind = as_text(raw["kind"], "application.kind")
    if kind not in KINDS:
        raise manifest_error("application.kind", f'expected "policy", "trajectory" or "reward", got {kind!r}')
    return kind


def _estimates(app: dict) -> tuple[float, ...]:
    est = app.get("estimates", [])
    if not isinstance(est, list):
        raise manifest_error("application.estimates", "expected a list of numbers")
    return tuple(as_number(x, f"application.estimates[{i}]") for i, x in enumerate(est))


def _reward_models(app: dict, root: Path, space: RewardSpace) -> tuple[tuple[str, Tensor], ...]:
    rms = app.get("reward_models", [])
    if not isinstance(rms, list):
        raise manifest_error("application.reward_models", "expected a list of paths")
    return tuple((as_text(p, f"application.reward_models[{i}]"),
                  read_reward_model(root, p, f"application.reward_models[{i}]", space)) for i, p in enumerate(rms))


def _trajectory(app: dict, key: str, space: RewardSpace, datasets: Mapping[str, tuple[Tensor, Tensor]],
                trajectory_index: Mapping[str, tuple[str, int]], has_trajectories: bool) -> Tensor:
    """The indicator occupancy ``(H, S, A)`` of the trajectory id ``application.KEY``."""
    tid = as_text(app[key], f"application.{key}")
    if tid not in trajectory_index:
        where = f"not in {TRAJECTORIES}" if has_trajectories else f"{TRAJECTORIES} is absent"
        raise manifest_error(f"application.{key}", f"unknown trajectory '{tid}' ({where})")
    ds, i = trajectory_index[tid]
    st, ac = datasets[ds]
    return trajectory_occupancy(st[i], ac[i], space.shape, name=f"application.{key}")
