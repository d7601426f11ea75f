"""Reward networks (imitation's ``RewardNet`` family, or any callable) tabulated on every ``(h, s, a)``.

:func:`tabulate_reward_net` evaluates a network on every state (through an
:class:`~robrel_torch.training.observations.ObservationEncoding`: integer ``Discrete`` observations,
or a state's observation vector for a ``Box`` space, e.g. a seals ``observation_matrix`` row) and
every action, and returns the ``(H, S, A)`` float64 table an audit takes (``audit(...,
rewards=[table])``).  How:

- **Side effects.**  The network runs in eval mode under ``torch.no_grad``; afterwards every
  submodule's training flag and every buffer (a ``RunningNorm``'s mean, variance and count) is put
  back as it was, so the caller's training run is untouched.  Inputs are cast to the network's
  dtype (float32, float64...) and device; the table is float64.
- **Next state and done.**  ``R(s, a, s', done)`` of a network that reads ``s'`` or ``done`` is no
  ``(h, s, a)`` reward.  Given ``transitions`` ``p_h(s' | s, a)`` (``(H, S, A, S)``, a
  :class:`~robrel_torch.model.mdp.TabularMDP`, or stationary ``(S, A, S)``), the table is the
  expectation ``r_h(s, a) = sum_s' p_h(s' | s, a) R(s, a, s', done_h(s, a, s'))``, with ``done``:
  ``"last-step"`` (True at ``h = H - 1``, as imitation flattens fixed-length episodes), ``"never"``,
  or a bool tensor broadcast to ``(H, S, A, S)`` (e.g. a mask of terminal next states ``(S,)``).
  Without transitions the network is evaluated at ``s' = s`` after checking that its output does
  not depend on the next state (else an error asks for ``transitions``); ``done`` then follows its
  convention (a tensor needs transitions).  A next state without an
  observation (an absorbing state) is evaluated as ``s' = s``.
- **Wrappers, by explicit choice.**  A shaped network (``BasicShapedRewardNet``, ``ShapedRewardNet``)
  needs ``shaping="base"`` (its base network alone) or ``"shaped"`` (base ``+ gamma (1 - done)
  phi(s') - phi(s)``, an expectation over ``transitions``).  A ``NormalizedRewardNet`` needs
  ``normalization="raw"`` (what ``predict`` returns) or ``"normalized"`` (``predict_processed``
  with the current statistics, which are not updated).  Ensembles: :func:`tabulate_ensemble`
  (the member tables and their mean); ``tabulate_reward_net`` on an ensemble (or an
  ``AddSTDRewardWrapper`` of one) gives the member mean, what ``predict`` returns (the wrapper's
  ``alpha * std`` is an exploration bonus, not a reward estimate: the members' spread is audited
  instead, :mod:`robrel_torch.training.ensemble_audit`).
- **States without an observation** (``encoding.n_states > n_observed``) get ``unobserved_reward``
  at every step and action (required when there are any).
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.device import check_device
from ..model.mdp import TabularMDP, check_distribution
from ..model.tensor_input import as_tensor, is_real
from ..model.scalar_input import check_shape, is_choice
from .observations import ObservationEncoding

__all__ = [
    "DONE_MODES",
    "NORMALIZATION",
    "SHAPING",
    "EnsembleTables",
    "evaluation_mode",
    "tabulate_ensemble",
    "tabulate_reward_net",
]

#: ``shaping=`` choices for shaped networks.
SHAPING = ("base", "shaped")
#: ``normalization=`` choices for normalised networks.
NORMALIZATION = ("raw", "normalized")
#: ``done=`` conventions besides a tensor.
DONE_MODES = ("last-step", "never")
#: Transitions evaluated per call of the network.
_BATCH = 65536

#: ``Evaluator(states, actions, next_states, done)`` -> ``(N,)`` float64, all ``(N,)`` (state indices, done bool).
Evaluator = Callable[[Tensor, Tensor, Tensor, Tensor], Tensor]


@dataclass(frozen=True, eq=False)
class EnsembleTables:
    """The tables of an ensemble's members: ``members (K, H, S, A)`` float64 and their ``mean (H, S, A)``."""

    members: Tensor
    mean: Tensor


@contextlib.contextmanager
def evaluation_mode(net: Any) -> Iterator[None]:
    """Run ``net`` in eval mode under ``no_grad``; restore every submodule's training flag and every buffer."""
    if not isinstance(net, torch.nn.Module):
        with torch.no_grad():
            yield
        return
    modes = [(m, m.training) for m in net.modules()]
    buffers = [(b, b.detach().clone()) for b in net.buffers()]
    try:
        net.eval()
        with torch.no_grad():
            yield
    finally:
        for m, mode in modes:
            m.training = mode
        with torch.no_grad():
            for b, saved in buffers:
                b.copy_(saved)


# ---------------------------------------------------------------------------------------- imitation's types
def _imitation_type(net: Any, name: str) -> bool:
    """Whether ``net`` is an instance of ``imitation.rewards.reward_nets.<name>`` (imitation already imported)."""
    mod = sys.modules.get("imitation.rewards.reward_nets")
    cls = getattr(mod, name, None) if mod is not None else None
    return cls is not None and isinstance(net, cls)


def _net_dtype(net: Any) -> torch.dtype:
    if isinstance(net, torch.nn.Module):
        for p in net.parameters():
            if p.is_floating_point():
                return p.dtype
    return torch.float32


def _net_device(net: Any, device: torch.device | str | None) -> torch.device:
    if device is not None:
        return torch.device(device)
    if isinstance(net, torch.nn.Module):
        for p in net.parameters():
            return p.device
    return torch.device("cpu")


def _space_kind(space: Any) -> str | None:
    return None if space is None else type(space).__name__


def _forward_evaluator(net: Any, enc: ObservationEncoding, actions: int, device: torch.device | str | None
                       ) -> Evaluator:
    """Call ``net(state, action, next_state, done)`` on state indices, through ``net.preprocess`` when it has one
    (imitation: one-hot ``Discrete`` inputs, float ``Box`` inputs), cast to the network's dtype and device."""
    dtype, dev = _net_dtype(net), _net_device(net, device)
    obs_space = getattr(net, "observation_space", None)
    act_space = getattr(net, "action_space", None)
    if _space_kind(act_space) not in (None, "Discrete"):
        raise InputDataError(f"reward network: action space {act_space!r} is not Discrete (a tabular reward needs "
                             "finitely many actions)")
    act_start = int(getattr(act_space, "start", 0)) if act_space is not None else 0
    vector = _space_kind(obs_space) not in (None, "Discrete")
    if vector and getattr(obs_space, "shape", None) is not None:
        d = int(np.prod(obs_space.shape))
        got = enc.observation_vectors(torch.zeros(1, dtype=torch.int64)).shape[1]
        if got != d:
            raise InputDataError(f"reward network: its observation space {obs_space!r} has {d} entries, the "
                                 f"encoding's observations {got}: give the encoding of the network's environment")
    if _space_kind(obs_space) == "Discrete" and enc.kind != "integer" and int(obs_space.n) != enc.n_observed:
        raise InputDataError(f"reward network: observation space {obs_space!r} for {enc.n_observed} observed states")

    def obs_of(s: Tensor) -> np.ndarray:
        if _space_kind(obs_space) == "Discrete":
            return s.cpu().numpy().astype(np.int64) + int(getattr(obs_space, "start", 0))
        return enc.observation_vectors(s).reshape((len(s),) + tuple(getattr(obs_space, "shape", None) or (-1,)))

    def ev(s: Tensor, a: Tensor, s2: Tensor, done: Tensor) -> Tensor:
        if hasattr(net, "preprocess"):
            inputs = net.preprocess(obs_of(s), a.cpu().numpy() + act_start, obs_of(s2), done.cpu().numpy())
        else:  # a plain callable: float one-hot / vector inputs
            def vec(x: Tensor) -> Tensor:
                return torch.as_tensor(enc.observation_vectors(x))
            inputs = (vec(s), torch.nn.functional.one_hot(a.cpu(), actions).to(torch.float64), vec(s2), done.cpu())
        cast = [x.to(dev, dtype) if x.is_floating_point() or x.dtype == torch.bool else x.to(dev) for x in inputs]
        out = torch.as_tensor(net(*cast)).reshape(-1)
        if out.shape[0] != s.shape[0]:
            raise InputDataError(f"reward network returned {out.shape[0]} values for {s.shape[0]} transitions")
        return out.detach().to("cpu", torch.float64)

    return ev


def _evaluator(net: Any, enc: ObservationEncoding, actions: int, shaping: str | None, normalization: str | None,
               device: torch.device | str | None) -> Evaluator:
    """The evaluator of ``net`` after the explicit choices for its wrappers (module docstring)."""
    if _imitation_type(net, "RewardEnsemble") or (_imitation_type(net, "AddSTDRewardWrapper")
                                                  and _imitation_type(net.base, "RewardEnsemble")):
        ens = net if _imitation_type(net, "RewardEnsemble") else net.base
        members = [_evaluator(m, enc, actions, shaping, normalization, device) for m in ens.members]
        return lambda *x: torch.stack([ev(*x) for ev in members]).mean(0)
    if _imitation_type(net, "NormalizedRewardNet"):
        if not is_choice(normalization, NORMALIZATION):
            raise InputDataError(f"{type(net).__name__}: choose normalization='raw' (what predict returns, the base "
                                 "network's output) or 'normalized' (predict_processed with the current running "
                                 f"statistics, not updated); got {normalization!r}")
        base = _evaluator(net.base, enc, actions, shaping, normalization, device)
        if normalization == "raw":
            return base
        layer = net.normalize_output_layer
        dev, dtype = _net_device(net, device), _net_dtype(net)

        def normalized(*x: Tensor) -> Tensor:
            r = base(*x).to(dev, dtype)
            return layer(r).reshape(-1).detach().to("cpu", torch.float64)

        return normalized
    if _imitation_type(net, "ShapedRewardNet"):
        if not is_choice(shaping, SHAPING):
            raise InputDataError(f"{type(net).__name__}: choose shaping='base' (the base reward network alone) or "
                                 "'shaped' (base + gamma (1 - done) phi(s') - phi(s), an expectation over "
                                 f"transitions=); got {shaping!r}")
        if shaping == "base":
            return _evaluator(net.base, enc, actions, shaping, normalization, device)
    elif _imitation_type(net, "PredictProcessedWrapper") or _imitation_type(net, "AddSTDRewardWrapper"):
        raise InputDataError(f"{type(net).__name__}: a wrapper of predict_processed this tabulation does not know; "
                             "tabulate its base network")
    return _forward_evaluator(net, enc, actions, device)


# ---------------------------------------------------------------------------------------- tables
def _transitions(transitions: Any, horizon: int, states: int, actions: int) -> Tensor | None:
    if transitions is None:
        return None
    p = transitions.transitions if isinstance(transitions, TabularMDP) else as_tensor(transitions, "transitions")
    p = p.detach().to("cpu", torch.float64)
    if tuple(p.shape) == (states, actions, states):  # stationary: checked as given (its errors name no step)
        return check_distribution(p, "transitions", ("s", "a", "s'")).expand(horizon, states, actions, states)
    if tuple(p.shape) != (horizon, states, actions, states):
        raise InputDataError(f"transitions: expected shape {(horizon, states, actions, states)} or "
                             f"{(states, actions, states)}, got {tuple(p.shape)}")
    return check_distribution(p, "transitions", ("h", "s", "a", "s'"))  # names the first bad law; renormalised


def _done_mask(done: Any, horizon: int, states: int, actions: int) -> Tensor:
    shape = (horizon, states, actions, states)
    if isinstance(done, str):
        if done not in DONE_MODES:
            raise InputDataError(f"done: one of {DONE_MODES} or a bool tensor broadcast to {shape}, got {done!r}")
        m = torch.zeros(shape, dtype=torch.bool)
        if done == "last-step":
            m[-1] = True
        return m
    d = as_tensor(done, "done")
    if d.dtype != torch.bool:
        raise InputDataError(f"done: a bool tensor broadcast to {shape}, got dtype {d.dtype}")
    try:
        return d.cpu().expand(shape)
    except RuntimeError:
        raise InputDataError(f"done: shape {tuple(d.shape)} does not broadcast to {shape}") from None


def _batched(ev: Evaluator, s: Tensor, a: Tensor, s2: Tensor, done: Tensor) -> Tensor:
    return torch.cat([ev(s[i:i + _BATCH], a[i:i + _BATCH], s2[i:i + _BATCH], done[i:i + _BATCH])
                      for i in range(0, max(len(s), 1), _BATCH)]) if len(s) else torch.zeros(0, dtype=torch.float64)


def _table_without_transitions(ev: Evaluator, horizon: int, n_obs: int, actions: int, done: Any, name: str
                               ) -> Tensor:
    """``(H, n_obs, A)`` values at ``s' = s`` after checking that the next state does not matter; ``done`` by its
    convention (``"last-step"``: True at ``h = H - 1``) when it matters, else ``False``."""
    s, a = (x.reshape(-1) for x in torch.meshgrid(torch.arange(n_obs), torch.arange(actions), indexing="ij"))
    no = torch.zeros(len(s), dtype=torch.bool)
    base = _batched(ev, s, a, s, no)
    moved = _batched(ev, s, a, (s + 1) % n_obs, no)
    if not torch.equal(base, moved):
        k = int((base != moved).nonzero()[0])
        raise InputDataError(f"{name}: its output depends on the next state (at state {int(s[k])}, action {int(a[k])}: "
                             f"{float(base[k]):.6g} vs {float(moved[k]):.6g} for another next state); give "
                             "transitions= (p(s' | s, a)) to tabulate its expectation")
    table = base.reshape(1, n_obs, actions).repeat(horizon, 1, 1)
    at_end = _batched(ev, s, a, s, ~no).reshape(n_obs, actions)
    if torch.equal(at_end, table[0]):
        return table
    if not isinstance(done, str):
        raise InputDataError(f"{name}: its output depends on done, and a done tensor depends on the next state: give "
                             "transitions=")
    if not is_choice(done, DONE_MODES):
        raise InputDataError(f"done: one of {DONE_MODES} or a bool tensor, got {done!r}")
    if done == "last-step":
        table[-1] = at_end
    return table


def _expected_table(ev: Evaluator, p: Tensor, done: Tensor, n_obs: int) -> Tensor:
    """``(H, n_obs, A)`` expectations ``sum_s' p R(s, a, s', done)`` over every next state ``s'``."""
    _H, S, A, _ = p.shape
    s, a, s2 = (x.reshape(-1) for x in torch.meshgrid(torch.arange(n_obs), torch.arange(A), torch.arange(S),
                                                      indexing="ij"))
    nxt = torch.where(s2 < n_obs, s2, s)  # a next state without an observation: evaluated as s' = s
    R = [_batched(ev, s, a, nxt, torch.full((len(s),), flag, dtype=torch.bool)).reshape(n_obs, A, S)
         for flag in (False, True)]
    pr = p[:, :n_obs]
    if torch.equal(R[0], R[1]):
        return torch.einsum("hsat,sat->hsa", pr, R[0])
    return (pr * torch.where(done[:, :n_obs], R[1], R[0])).sum(-1)


def tabulate_reward_net(
    net: Any,
    *,
    horizon: int,
    states: int,
    actions: int,
    observations: ObservationEncoding | None = None,
    transitions: Tensor | TabularMDP | None = None,
    done: str | Tensor = "last-step",
    shaping: str | None = None,
    normalization: str | None = None,
    unobserved_reward: float | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """The ``(H, S, A)`` float64 table of a reward network (module docstring).

    Args:
        net: an imitation ``RewardNet`` (any wrapper the module docstring names) or a callable
            ``net(state, action, next_state, done)`` on batches (one-hot / vector floats).
        horizon, states, actions: ``H, S, A``.
        observations: the states' observations (default: integers of the network's ``Discrete``
            observation space; a ``Box`` space needs an encoding, e.g.
            ``ObservationEncoding.from_matrix(env.unwrapped.observation_matrix)``).
        transitions: ``p_h(s' | s, a)`` for networks that read the next state or done.
        done: the ``done`` input of a transition (``"last-step"``, ``"never"`` or a bool tensor).
        shaping, normalization: the explicit choices for shaped / normalised networks.
        unobserved_reward: the value of states without an observation.
        device: where a plain callable runs (a module runs where its parameters are).

    Raises:
        InputDataError: a missing choice, a network that reads ``s'`` / ``done`` without transitions, shapes that
            do not fit, non-finite values.
    """
    horizon, states, actions = check_shape((horizon, states, actions), "(horizon, states, actions)")
    for option, value, allowed in (("shaping", shaping, SHAPING), ("normalization", normalization, NORMALIZATION)):
        if value is not None and not (isinstance(value, str) and value in allowed):
            raise InputDataError(f"{option}: one of {allowed} (or None), got {value!r}")
    if not callable(net):
        raise InputDataError(f"net: expected a reward network or a callable, got {type(net).__name__}")
    if observations is not None and not isinstance(observations, ObservationEncoding):
        raise InputDataError(f"observations: expected an ObservationEncoding, got {type(observations).__name__}")
    if unobserved_reward is not None and not (is_real(unobserved_reward) and math.isfinite(unobserved_reward)):
        raise InputDataError(f"unobserved_reward: expected a finite number or None, got {unobserved_reward!r}")
    device = check_device(device)
    enc = _encoding(net, observations, states)
    n_obs = enc.n_observed
    if n_obs < states and unobserved_reward is None:
        raise InputDataError(f"states {n_obs}..{states - 1} have no observation (an absorbing state?): give "
                             "unobserved_reward= (their reward, e.g. 0.0)")
    name = type(net).__name__
    p = _transitions(transitions, horizon, states, actions)
    with evaluation_mode(net):
        ev = _evaluator(net, enc, actions, shaping, normalization, device)
        if p is None:
            if shaping == "shaped":
                raise InputDataError(f"{name}: shaping='shaped' reads the next state and done; give transitions=")
            body = _table_without_transitions(ev, horizon, n_obs, actions, done, name)
        else:
            body = _expected_table(ev, p, _done_mask(done, horizon, states, actions), n_obs)
    table = torch.full((horizon, states, actions), float(unobserved_reward or 0.0), dtype=torch.float64)
    table[:, :n_obs] = body
    if not bool(torch.isfinite(table).all()):
        raise InputDataError(f"{name}: the reward network returned non-finite values")
    return table


def _encoding(net: Any, observations: ObservationEncoding | None, states: int) -> ObservationEncoding:
    if observations is not None:
        if observations.n_states != states:
            raise InputDataError(f"observations: the encoding has n_states={observations.n_states}, expected {states}")
        return observations
    space = getattr(net, "observation_space", None)
    if _space_kind(space) == "Discrete":
        return ObservationEncoding.integer(int(space.n), n_states=states, start=int(getattr(space, "start", 0)))
    if space is None:
        return ObservationEncoding.integer(states)
    raise InputDataError(f"{type(net).__name__}: observation space {space!r} is not Discrete: give observations="
                         "ObservationEncoding.from_matrix(env.unwrapped.observation_matrix) (a seals tabular POMDP) "
                         "or ObservationEncoding.from_function(..., to_observation=...)")


def tabulate_ensemble(net: Any, **kwargs: Any) -> EnsembleTables:
    """Each member's table ``(K, H, S, A)`` and their mean, of a ``RewardEnsemble`` (or an ``AddSTDRewardWrapper``
    of one); ``kwargs`` as for :func:`tabulate_reward_net` (applied to every member).

    Raises:
        InputDataError: ``net`` is no ensemble.
    """
    ens = net.base if _imitation_type(net, "AddSTDRewardWrapper") else net
    if not _imitation_type(ens, "RewardEnsemble"):
        raise InputDataError(f"tabulate_ensemble: {type(net).__name__} is not a RewardEnsemble (or an "
                             "AddSTDRewardWrapper of one)")
    with evaluation_mode(net):  # the whole ensemble's modes and buffers, restored once
        members = torch.stack([tabulate_reward_net(m, **kwargs) for m in ens.members])
    return EnsembleTables(members=members, mean=members.mean(0))
