"""How the observations of a PbRL dataset name the states of the reward domain, and back.

imitation stores what the environment returned: a ``Discrete`` environment's observations are
integers, a seals tabular POMDP's are vectors (rows of its ``observation_matrix``), a wrapper may
give one-hot rows.  An :class:`ObservationEncoding` reads them as state indices ``0 .. S - 1``,
*checked* (a value that is not what the encoding says is an :class:`~robrel_torch.errors.InputDataError`
naming the offending observation and where it is), and gives each state its observation back, so
that a reward network can be evaluated on every state (:mod:`robrel_torch.training.reward_nets`).

Kinds:

- ``"integer"``: observation ``o`` is state ``o - start`` (``Discrete(n, start=...)``); it must be a
  whole number in range.
- ``"one-hot"``: a row of ``n`` entries, exactly one of them 1 and the others 0.
- ``"matrix"``: state ``s`` is observed as row ``s`` of an ``(n, d)`` matrix (a seals env's
  ``observation_matrix``); an observation is the state whose row it equals to within ``atol``
  (max-abs); the rows must be distinct (further apart than ``2 * atol``), or the map is not a map.
- ``"function"``: a user mapping ``observation -> state`` (and, for reward networks,
  ``state -> observation``).

The reward domain may have more states than the environment has observations (``n_states >
n_observed``): :class:`~robrel_torch.finite_sample.forward_model.GymnasiumModel`'s absorbing state
``n_obs`` has none.  Such states never occur in the data; a reward table gives them a value of
the caller's choosing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.tensor_input import as_tensor, is_integer
from ..model.scalar_input import check_choice, check_int, check_real

__all__ = ["ENCODINGS", "ObservationEncoding", "default_encoding"]

#: The kinds of :class:`ObservationEncoding`.
ENCODINGS = ("integer", "one-hot", "matrix", "function")
#: Observations checked per chunk by the matrix encoding (a ``(chunk, n)`` distance table).
_CHUNK = 4096


def _show(obs: Any) -> str:
    """An observation as a message shows it (short)."""
    arr = np.asarray(obs)
    if arr.ndim == 0:
        return repr(arr.item())
    flat = arr.reshape(-1)
    if not np.issubdtype(arr.dtype, np.number):
        return repr(arr.tolist())
    items = [f"{float(x):.6g}" for x in flat[:12]] + (["..."] if flat.size > 12 else [])
    return "[" + ", ".join(items) + "]"


@dataclass(frozen=True, eq=False)
class ObservationEncoding:
    """Observations ``<->`` state indices of the reward domain (see the module docstring).

    Attributes:
        kind: one of :data:`ENCODINGS`.
        n_states: ``S``, the states of the reward domain (at least ``n_observed``).
        n_observed: the states that have an observation (``0 .. n_observed - 1``).
        matrix: ``(n_observed, d)`` float64, the observation of each state (``"one-hot"``: the identity;
            ``"matrix"``: the given one), else ``None``.
        start: the first integer observation (``"integer"``).
        atol: matching tolerance of ``"matrix"`` (max-abs).
        to_state: ``observation -> state`` (``"function"``).
        to_observation: ``state -> observation`` (``"function"``, optional: needed by reward networks).
    """

    kind: str
    n_states: int
    n_observed: int
    matrix: Tensor | None = None
    start: int = 0
    atol: float = 0.0
    to_state: Callable[[Any], int] | None = None
    to_observation: Callable[[int], Any] | None = None

    def __post_init__(self) -> None:
        check_choice(self.kind, "observation encoding: kind", ENCODINGS)
        for name in ("n_observed", "n_states"):
            object.__setattr__(self, name, check_int(getattr(self, name), f"observation encoding: {name}"))
        if not is_integer(self.start):
            raise InputDataError(f"observation encoding: start must be an integer, got {self.start!r}")
        object.__setattr__(self, "start", int(self.start))
        if not 1 <= self.n_observed <= self.n_states:
            raise InputDataError(f"observation encoding: {self.n_observed} observed states for n_states="
                                 f"{self.n_states} (expected 1 <= n_observed <= n_states)")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def integer(cls, n_observed: int, *, n_states: int | None = None, start: int = 0) -> ObservationEncoding:
        """Integer observations ``start .. start + n_observed - 1`` (a ``Discrete`` space) are states ``0 ..``."""
        return cls("integer", n_observed if n_states is None else n_states, n_observed, start=start)

    @classmethod
    def one_hot(cls, n_observed: int, *, n_states: int | None = None) -> ObservationEncoding:
        """One-hot rows of ``n_observed`` entries (checked: one 1, the rest 0)."""
        n = check_int(n_observed, "observation encoding: n_observed")
        return cls("one-hot", n if n_states is None else n_states, n, matrix=torch.eye(n, dtype=torch.float64))

    @classmethod
    def from_matrix(cls, matrix: Any, *, n_states: int | None = None, atol: float = 1e-6) -> ObservationEncoding:
        """State ``s`` is observed as ``matrix[s]`` (``(n, d)``, e.g. a seals ``env.unwrapped.observation_matrix``).

        Raises:
            InputDataError: the matrix is not finite 2-D, or two states' rows are within ``2 * atol``
                (an observation would not name one state).
        """
        m = as_tensor(matrix, "observation matrix")
        if m.is_complex() or m.dtype == torch.bool:
            raise InputDataError(f"observation matrix: expected real numbers, got dtype {m.dtype}")
        m = m.to(torch.float64)
        if m.dim() != 2 or m.shape[0] < 1 or m.shape[1] < 1 or not bool(torch.isfinite(m).all()):
            raise InputDataError(f"observation matrix: expected a finite (states, d) matrix, got {tuple(m.shape)}")
        atol = check_real(atol, "observation matrix: atol", low_open=False)
        gap = torch.cdist(m, m, p=float("inf")) + torch.diag(torch.full((m.shape[0],), float("inf"), dtype=m.dtype))
        if bool((gap <= 2 * float(atol)).any()):
            i, j = (int(v) for v in (gap <= 2 * float(atol)).nonzero()[0])
            raise InputDataError(f"observation matrix: states {i} and {j} have the same observation (max-abs "
                                 f"distance {float(gap[i, j]):.3g} <= 2 atol): an observation would not name one state")
        return cls("matrix", int(m.shape[0]) if n_states is None else n_states, int(m.shape[0]), matrix=m,
                   atol=atol)

    @classmethod
    def from_function(cls, to_state: Callable[[Any], int], n_observed: int, *, n_states: int | None = None,
                      to_observation: Callable[[int], Any] | None = None) -> ObservationEncoding:
        """A user mapping ``to_state(observation) -> state`` (checked to be in range); ``to_observation(state)``
        gives a state's observation (needed to evaluate a reward network on every state)."""
        if not callable(to_state) or (to_observation is not None and not callable(to_observation)):
            raise InputDataError("observation encoding: to_state (and to_observation) must be functions")
        return cls("function", n_observed if n_states is None else n_states, n_observed, to_state=to_state,
                   to_observation=to_observation)

    @classmethod
    def for_env(cls, env: Any, *, n_states: int | None = None) -> ObservationEncoding:
        """The encoding of a Gymnasium environment's observations: ``Discrete`` -> integers; a seals tabular
        POMDP (``env.unwrapped.observation_matrix``) -> its matrix.  ``n_states``: the reward domain's ``S``
        (default: the observed states; more for an absorbing state)."""
        space = getattr(env, "observation_space", None)
        if hasattr(space, "n") and type(space).__name__ == "Discrete":
            return cls.integer(int(space.n), n_states=n_states, start=int(getattr(space, "start", 0)))
        matrix = getattr(getattr(env, "unwrapped", env), "observation_matrix", None)
        if matrix is not None:
            return cls.from_matrix(matrix, n_states=n_states)
        raise InputDataError(f"observation encoding: {type(getattr(env, 'unwrapped', env)).__name__} has observation "
                             f"space {space!r} and no observation_matrix: give ObservationEncoding.from_function(...)")

    # ------------------------------------------------------------------ observation -> state
    def states(self, observations: Any, where: Callable[[int], str] = lambda i: f"at index {i}") -> Tensor:
        """State indices ``(N,)`` int64 of ``N`` observations (``(N,)`` or ``(N, d)``), checked.

        ``where(i)`` names observation ``i`` in messages (e.g. ``"pair 3 fragment 1 step 2"``).

        Raises:
            InputDataError: an observation is not of this encoding, or names no state.
        """
        obs = np.asarray(observations)
        if self.kind == "function":
            out = np.empty(len(obs), dtype=np.int64)
            for i, o in enumerate(obs):
                try:
                    out[i] = int(self.to_state(o))  # type: ignore[misc]
                except (TypeError, ValueError, KeyError, IndexError) as exc:
                    raise InputDataError(f"{where(i)}: the observation mapping failed on {_show(o)} ({exc})") from None
            return self._in_range(out, obs, where)
        if self.kind == "integer":
            return self._integers(obs, where)
        return self._rows(obs, where)

    def _integers(self, obs: np.ndarray, where: Callable[[int], str]) -> Tensor:
        flat = obs.reshape(len(obs), -1) if obs.ndim > 1 else obs.reshape(-1, 1)
        if flat.shape[1] != 1:
            raise InputDataError(f"{where(0)}: observation {_show(obs[0])} of shape {obs.shape[1:]} is not an "
                                 "integer state (give observations=ObservationEncoding.one_hot / from_matrix / "
                                 "from_function)")
        v = flat[:, 0]
        if v.dtype == bool or not np.issubdtype(v.dtype, np.number):
            raise InputDataError(f"{where(0)}: observation {_show(v[0])} ({v.dtype}) is not an integer state")
        if not np.issubdtype(v.dtype, np.integer):
            bad = ~(np.isfinite(v) & (np.mod(v, 1) == 0))
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise InputDataError(f"{where(i)}: observation {_show(v[i])} is not an integer state")
        return self._in_range(v.astype(np.int64) - self.start, obs, where)

    def _in_range(self, s: np.ndarray, obs: np.ndarray, where: Callable[[int], str]) -> Tensor:
        bad = (s < 0) | (s >= self.n_observed)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputDataError(f"{where(i)}: observation {_show(obs[i])} is state {int(s[i])}, out of range "
                                 f"0..{self.n_observed - 1}")
        return torch.as_tensor(s, dtype=torch.int64)

    def _rows(self, obs: np.ndarray, where: Callable[[int], str]) -> Tensor:
        assert self.matrix is not None
        d = self.matrix.shape[1]
        if obs.ndim != 2 or obs.shape[1] != d:
            what = "one-hot rows" if self.kind == "one-hot" else "rows of the observation matrix"
            raise InputDataError(f"{where(0)}: observation {_show(obs[0] if len(obs) else obs)} has shape "
                                 f"{obs.shape[1:]}, expected {what} of {d} entries")
        x = obs.astype(np.float64)
        if not np.isfinite(x).all():
            i = int(np.flatnonzero(~np.isfinite(x).all(1))[0])
            raise InputDataError(f"{where(i)}: observation {_show(obs[i])} is not finite")
        if self.kind == "one-hot":
            bad = ~(((x == 0) | (x == 1)).all(1) & (x.sum(1) == 1))
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise InputDataError(f"{where(i)}: observation {_show(obs[i])} is not one-hot (one entry 1, the "
                                     "others 0); give observations=ObservationEncoding.from_matrix(...) or "
                                     "from_function(...) for other vectors")
            return torch.as_tensor(x.argmax(1), dtype=torch.int64)
        out = torch.empty(len(x), dtype=torch.int64)
        xt = torch.as_tensor(x)
        for lo in range(0, len(x), _CHUNK):
            dist = torch.cdist(xt[lo:lo + _CHUNK], self.matrix, p=float("inf"))
            best, s = dist.min(1)
            bad = best > self.atol
            if bool(bad.any()):
                i = int(bad.nonzero()[0])
                raise InputDataError(f"{where(lo + i)}: observation {_show(obs[lo + i])} is no state's observation "
                                     f"(nearest: state {int(s[i])}, max-abs distance {float(best[i]):.3g} > atol "
                                     f"{self.atol:g})")
            out[lo:lo + _CHUNK] = s
        return out

    # ------------------------------------------------------------------ state -> observation
    def observations(self, states: Tensor) -> np.ndarray:
        """The observation of each state ``(N,)`` (all below ``n_observed``): ``(N,)`` integers or ``(N, d)`` rows.

        Raises:
            InputDataError: a function encoding without ``to_observation``.
        """
        s = torch.as_tensor(states, dtype=torch.int64).cpu()
        if self.kind == "integer":
            return (s.numpy() + self.start).astype(np.int64)
        if self.kind == "function":
            if self.to_observation is None:
                raise InputDataError("observation encoding: a reward network needs each state's observation; give "
                                     "ObservationEncoding.from_function(..., to_observation=state -> observation)")
            return np.stack([np.asarray(self.to_observation(int(v))) for v in s.tolist()])
        assert self.matrix is not None
        return self.matrix[s].numpy()

    def observation_vectors(self, states: Tensor) -> np.ndarray:
        """``(N, d)`` float vectors of the states' observations, for a network over a vector (``Box``) space:
        rows of the matrix, one-hot rows for integers, the mapping's observations flattened."""
        obs = self.observations(states)
        if self.kind == "integer":
            return np.eye(self.n_observed, dtype=np.float64)[obs - self.start]
        return np.asarray(obs, dtype=np.float64).reshape(len(obs), -1)


def default_encoding(observations: np.ndarray, n_states: int) -> ObservationEncoding:
    """The encoding of observations given without one: integers (1-D), or one-hot rows (2-D, width at most ``S``,
    checked when read).

    Raises:
        InputDataError: other shapes (vectors that are not one-hot need an explicit encoding).
    """
    obs = np.asarray(observations)
    if obs.ndim == 1:
        return ObservationEncoding.integer(n_states)
    if obs.ndim == 2 and 1 <= obs.shape[1] <= n_states:
        return ObservationEncoding.one_hot(obs.shape[1], n_states=n_states)
    raise InputDataError(f"observations of shape {obs.shape[1:]} are neither integer states nor one-hot rows of at "
                         f"most S={n_states} entries: give observations=ObservationEncoding.from_matrix("
                         "env.unwrapped.observation_matrix) (a seals tabular POMDP) or ObservationEncoding."
                         "from_function(observation -> state)")
