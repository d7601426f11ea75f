"""Interop with existing PbRL outputs: the ``imitation`` library's preference data and reward modules.

Nothing here imports ``imitation``: its types are read by their fields (duck typing), so
objects from ``imitation.data.types`` (``TrajectoryPair``, ``TrajectoryWithRew``) and
``imitation.algorithms.preference_comparisons.PreferenceDataset`` work, and so do plain
stand-ins with the same fields.

- A fragment has ``obs`` (``T + 1`` observations) and ``acts`` (``T`` actions).  Rewards here
  are defined on ``H`` stages, so a fragment must cover a whole episode (``T == H``, the
  observations ``obs[0..H-1]`` being ``s_0..s_{H-1}``); shorter fragments lose the stage
  index and are rejected with :class:`InputDataError`.
- A preference is imitation's probability that the *first* fragment is preferred: exactly
  1 or 0 is a hard preference; anything strictly between needs the BTL extension and is
  skipped with a warning that counts them.
"""

from __future__ import annotations

import warnings
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.feedback import TrajectoryComparisons

__all__ = ["comparisons_from_imitation", "reward_from_module", "reward_from_imitation_net"]


def _indices(values: Any, n: int, name: str, what: str, index: Callable[[Any], int] | None) -> Tensor:
    arr = np.asarray(values)
    if index is not None:
        out = [int(index(v)) for v in arr]
    elif arr.ndim == 1:
        if not np.issubdtype(arr.dtype, np.integer) and not np.all(np.mod(arr, 1) == 0):
            raise InputDataError(f"{name}: {what} must be integer indices (or give an index function)")
        out = arr.astype(np.int64).tolist()
    elif arr.ndim == 2:  # one-hot rows
        out = arr.argmax(-1).astype(np.int64).tolist()
    else:
        raise InputDataError(f"{name}: cannot read {what} of shape {arr.shape} as discrete indices")
    t = torch.tensor(out, dtype=torch.int64)
    if len(t) and (int(t.min()) < 0 or int(t.max()) >= n):
        raise InputDataError(f"{name}: {what} index out of range 0..{n - 1}")
    return t


def comparisons_from_imitation(
    pairs: Any,
    preferences: Sequence[float] | np.ndarray | None = None,
    *,
    horizon: int,
    states: int,
    actions: int,
    t: float = 0.0,
    state_index: Callable[[Any], int] | None = None,
    action_index: Callable[[Any], int] | None = None,
) -> TrajectoryComparisons:
    """Hard trajectory comparisons from imitation-style preference data.

    Args:
        pairs: a ``PreferenceDataset`` (fields ``fragments1``, ``fragments2``, ``preferences``)
            or a sequence of ``(fragment1, fragment2)`` pairs with ``preferences`` given.
        preferences: probability that the first fragment is preferred, one per pair.
        horizon, states, actions: ``H, S, A`` of the reward domain.
        t: threshold of every comparison (``G(rej) - G(pref) <= t``).
        state_index, action_index: map an observation / action to its index (default:
            integers as they are, one-hot rows by argmax).
    """
    if hasattr(pairs, "fragments1") and hasattr(pairs, "fragments2"):
        frags = list(zip(pairs.fragments1, pairs.fragments2))
        if preferences is None:
            preferences = pairs.preferences
    else:
        frags = list(pairs)
    if preferences is None:
        raise InputDataError("preferences: give one probability per pair (or a PreferenceDataset)")
    prefs = np.asarray(preferences, dtype=np.float64).reshape(-1)
    if len(prefs) != len(frags):
        raise InputDataError(f"preferences: {len(prefs)} values for {len(frags)} pairs")
    ps, pa, rs, ra = [], [], [], []
    soft = 0
    for i, ((f1, f2), q) in enumerate(zip(frags, prefs)):
        if not np.isfinite(q) or q < 0 or q > 1:
            raise InputDataError(f"pair {i}: preference {q} is not a probability")
        if 0.0 < q < 1.0:
            soft += 1
            continue
        trajs = []
        for j, f in enumerate((f1, f2)):
            acts = np.asarray(f.acts)
            obs = np.asarray(f.obs)
            if len(acts) != horizon:
                raise InputDataError(
                    f"pair {i} fragment {j + 1}: {len(acts)} actions, expected a whole episode of H={horizon} "
                    "(stage-indexed rewards need the fragment's start step)")
            if len(obs) < horizon:
                raise InputDataError(f"pair {i} fragment {j + 1}: {len(obs)} observations, expected {horizon + 1}")
            trajs.append((_indices(obs[:horizon], states, f"pair {i} fragment {j + 1}", "observations", state_index),
                          _indices(acts, actions, f"pair {i} fragment {j + 1}", "actions", action_index)))
        (s1, a1), (s2, a2) = trajs
        if q == 1.0:
            ps.append(s1); pa.append(a1); rs.append(s2); ra.append(a2)
        else:
            ps.append(s2); pa.append(a2); rs.append(s1); ra.append(a1)
    if soft:
        warnings.warn(f"skipped {soft} of {len(frags)} pairs with a soft preference strictly between 0 and 1 "
                      "(hard feasible sets need 0 or 1; the BTL extension is not implemented)", stacklevel=2)
    empty = torch.zeros(0, horizon, dtype=torch.int64)
    stack = lambda xs: torch.stack(xs) if xs else empty  # noqa: E731
    return TrajectoryComparisons(stack(ps), stack(pa), stack(rs), stack(ra),
                                 torch.full((len(ps),), float(t), dtype=torch.float64))


def reward_from_module(fn: Callable[[Tensor, Tensor, Tensor], Tensor], horizon: int, states: int, actions: int,
                       *, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> Tensor:
    """Evaluate a reward model on every ``(h, s, a)``: ``fn(steps (N,), states (N,), actions (N,)) -> (N,)``.

    Returns the tabular reward ``(H, S, A)`` (detached), ready for ``audit(..., rewards=[...])``.
    """
    h, s, a = torch.meshgrid(torch.arange(horizon), torch.arange(states), torch.arange(actions), indexing="ij")
    with torch.no_grad():
        out = fn(h.reshape(-1).to(device), s.reshape(-1).to(device), a.reshape(-1).to(device))
    out = torch.as_tensor(out).reshape(-1)
    if out.shape[0] != horizon * states * actions:
        raise InputDataError(f"reward module returned {out.shape[0]} values, expected {horizon * states * actions}")
    if not torch.isfinite(out).all():
        raise InputDataError("reward module returned non-finite values")
    return out.to(dtype).reshape(horizon, states, actions)


def reward_from_imitation_net(net: Any, horizon: int, states: int, actions: int) -> Tensor:
    """A stationary ``(H, S, A)`` table from an imitation ``RewardNet`` on one-hot states and actions.

    The net is called as ``net(state, action, next_state, done)`` with one-hot ``state`` and
    ``action``; ``next_state`` is set to ``state`` and ``done`` to False, so nets that use the
    next state are evaluated at a convention (say so in your audit); stage-independent.
    """
    def fn(h: Tensor, s: Tensor, a: Tensor) -> Tensor:
        so = torch.nn.functional.one_hot(s, states).float()
        ao = torch.nn.functional.one_hot(a, actions).float()
        return net(so, ao, so, torch.zeros(len(s), dtype=torch.bool))

    return reward_from_module(fn, horizon, states, actions)
