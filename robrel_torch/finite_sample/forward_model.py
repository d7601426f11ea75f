"""Forward sampling models (section 5, "Finite data"): simulators one can explore at will.

A forward model is anything with the :class:`ForwardModel` protocol: sizes ``n_states``,
``n_actions``, ``horizon`` and two methods

- ``reset(*, seed) -> s_0``: start an episode (``seed`` makes it reproducible);
- ``step(action) -> s_{h+1}``: play ``action`` at the current stage ``h`` and return the next
  state.  An episode is exactly ``horizon`` calls to ``step`` (the last one returns
  ``s_H``, the paper's ``s_{H+1}``); a further call raises.

Two implementations:

- :class:`TabularSimulator`: samples a :class:`~robrel_torch.model.mdp.TabularMDP` (stage-dependent
  transitions) with a ``torch.Generator`` seeded at every reset; :meth:`TabularSimulator.rollouts`
  collects a whole dataset in a few vectorised calls.
- :class:`GymnasiumModel`: adapts a Gymnasium environment with ``Discrete`` observation and
  action spaces.  Gymnasium is imported lazily inside it (the package never imports it).

**Absorbing-state convention (Gymnasium).** Every episode runs exactly ``H`` steps even if the
environment ends sooner.  With ``absorbing_state=True`` (default) the adapter adds one state,
index ``n_obs`` (so ``n_states = n_obs + 1``): the step on which the environment reports
``terminated`` or ``truncated`` returns the observation it reported (a real state, which is
then visited at the next stage); after it, the environment is not stepped again and every
transition leads to the absorbing state, which loops to itself under every action.
``terminal="absorb"`` instead sends a ``terminated`` step straight to the absorbing state: use it
where termination is a property of the transition rather than of the state entered (Taxi's
drop-off enters a state that moves also enter), since only then is the adapter's process Markov
in the observation (:func:`toy_text_mdp` checks this).  A ``truncated`` step (a ``TimeLimit``)
always returns the real observation: the dynamics before the cut are real, and the cut is a
stage, so the process stays Markov in ``(h, s)``.  The adapter counts the episodes that
ended before ``H`` (``terminated_episodes``, ``truncated_episodes``).  With
``absorbing_state=False`` an episode that ends before ``H`` steps raises
:class:`~robrel_torch.errors.InputDataError`.  Observations are shifted by the space's
``start`` so that states are ``0 .. n_obs - 1`` (likewise actions).

:func:`collect` plays a policy ``(H, S, A)`` on any forward model to build a
:class:`~robrel_torch.finite_sample.estimation.TrajectoryData`.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.tensor_input import as_tensor
from ..model.scalar_input import check_choice, check_flag, check_generator, check_int, check_seed, check_shape
from .estimation import TrajectoryData
from ..model.mdp import TabularMDP, check_distribution

#: ``GymnasiumModel(terminal=...)``: what a terminated step returns (see the module docstring).
TERMINAL_MODES = ("visit", "absorb")

__all__ = ["ForwardModel", "TabularSimulator", "GymnasiumModel", "collect", "check_policy", "model_shape",
           "toy_text_mdp"]


@runtime_checkable
class ForwardModel(Protocol):
    """An episodic simulator of an MDP without reward, stepped one action at a time."""

    @property
    def n_states(self) -> int: ...

    @property
    def n_actions(self) -> int: ...

    @property
    def horizon(self) -> int: ...

    def reset(self, *, seed: int) -> int: ...

    def step(self, action: int) -> int: ...


def model_shape(model: object, name: str = "model") -> tuple[int, int, int]:
    """``(H, S, A)`` of a :class:`ForwardModel`, checked: the protocol's members and three positive integers."""
    if not isinstance(model, ForwardModel):
        raise InputDataError(f"{name}: expected a forward model (horizon, n_states, n_actions, reset(seed=), "
                             f"step(action)), got {type(model).__name__}")
    return check_shape((model.horizon, model.n_states, model.n_actions), f"{name}: (horizon, n_states, n_actions)")


def check_policy(policy: Tensor, shape: tuple[int, int, int], name: str = "policy") -> Tensor:
    """A stochastic ``(H, S, A)`` policy (rows summing to 1), or a deterministic ``(H, S)`` one made one-hot."""
    H, S, A = check_shape(shape)
    p = as_tensor(policy, name)
    if p.is_complex() or p.dtype == torch.bool:
        raise InputDataError(f"{name}: expected action probabilities or action indices, got dtype {p.dtype}")
    if not p.is_floating_point():
        if p.shape != (H, S):
            raise InputDataError(f"{name}: a deterministic policy must have shape {(H, S)}, got {tuple(p.shape)}")
        if ((p < 0) | (p >= A)).any():
            raise InputDataError(f"{name}: action indices must lie in 0..{A - 1}")
        return torch.nn.functional.one_hot(p.to(torch.int64), A).to(torch.float64)
    if p.shape != (H, S, A):
        raise InputDataError(f"{name}: expected shape {(H, S, A)}, got {tuple(p.shape)}")
    return check_distribution(p.to(torch.float64), name, ("h", "s", "a"))  # the first bad row named; renormalised


class TabularSimulator:
    """A :class:`ForwardModel` sampling a known :class:`TabularMDP` (the paper's forward model of ``M_D,i``).

    ``reset(seed=k)`` seeds a private ``torch.Generator`` with ``k``: the same seeds give the
    same episodes.  No state is shared between simulators.
    """

    def __init__(self, mdp: TabularMDP) -> None:
        if not isinstance(mdp, TabularMDP):
            raise InputDataError(f"TabularSimulator: expected a TabularMDP, got {type(mdp).__name__}")
        self.mdp = mdp
        self._p = mdp.transitions.detach().to("cpu", torch.float64)
        self._mu = mdp.initial.detach().to("cpu", torch.float64)
        self._gen = torch.Generator()
        self._h: int | None = None
        self._s = 0

    @property
    def n_states(self) -> int:
        return self.mdp.S

    @property
    def n_actions(self) -> int:
        return self.mdp.A

    @property
    def horizon(self) -> int:
        return self.mdp.H

    def reset(self, *, seed: int) -> int:
        self._gen.manual_seed(check_seed(seed))
        self._s = int(torch.multinomial(self._mu, 1, generator=self._gen))
        self._h = 0
        return self._s

    def step(self, action: int) -> int:
        if self._h is None:
            raise InputDataError("TabularSimulator.step called before reset")
        if self._h >= self.horizon:
            raise InputDataError(f"TabularSimulator.step: the episode already has H={self.horizon} steps")
        a = int(action)
        if not 0 <= a < self.n_actions:
            raise InputDataError(f"TabularSimulator.step: action {a} is outside 0..{self.n_actions - 1}")
        self._s = int(torch.multinomial(self._p[self._h, self._s, a], 1, generator=self._gen))
        self._h += 1
        return self._s

    def rollouts(self, policy: Tensor, n: int, *, generator: torch.Generator, name: str = "dataset") -> TrajectoryData:
        """``n`` episodes of a policy ``(H, S, A)`` (or deterministic ``(H, S)``), vectorised over episodes.

        Returns a :class:`TrajectoryData` with ``states, actions (n, H)`` and ``final_states (n,)``.
        """
        n = check_int(n, f"{name}: the number of rollouts")
        check_generator(generator, f"{name}: generator")
        H, S, A = self.mdp.shape
        pol = check_policy(policy, (H, S, A)).cpu()
        states = torch.empty(n, H, dtype=torch.int64)
        actions = torch.empty(n, H, dtype=torch.int64)
        s = torch.multinomial(self._mu.expand(n, S), 1, replacement=True, generator=generator).squeeze(-1)
        for h in range(H):
            a = torch.multinomial(pol[h, s], 1, generator=generator).squeeze(-1)
            states[:, h], actions[:, h] = s, a
            s = torch.multinomial(self._p[h, s, a], 1, generator=generator).squeeze(-1)
        return TrajectoryData(states, actions, s, name)


def _discrete_size(space: Any, what: str, env: Any) -> tuple[int, int]:
    try:
        import gymnasium
    except ImportError:
        raise ImportError("GymnasiumModel needs gymnasium: pip install 'robrel_torch[gym]'") from None

    if not isinstance(space, gymnasium.spaces.Discrete):
        raise InputDataError(
            f"GymnasiumModel: the {what} space of {type(env).__name__} is {space!r}; only "
            f"gymnasium.spaces.Discrete {what} spaces are supported"
        )
    return int(space.n), int(space.start)


class GymnasiumModel:
    """A :class:`ForwardModel` over a Gymnasium environment with ``Discrete`` spaces.

    Args:
        env: a ``gymnasium.Env`` (``reset(seed=...)`` returns ``(obs, info)``, ``step`` the
            5-tuple ``(obs, reward, terminated, truncated, info)``); rewards are ignored.
        horizon: ``H``, the number of steps of every episode.
        absorbing_state: add the absorbing state ``n_obs`` (see the module docstring); if
            ``False``, an episode ending before ``H`` steps raises.
        terminal: ``"visit"`` (default: the terminal observation is returned and visited once
            more) or ``"absorb"`` (a terminated step returns the absorbing state).

    Raises:
        InputDataError: a non-discrete space, ``horizon < 1``; later, an observation outside
            the observation space or an action outside the action space.
    """

    def __init__(self, env: Any, *, horizon: int, absorbing_state: bool = True, terminal: str = "visit") -> None:
        n_obs, self._obs_start = _discrete_size(getattr(env, "observation_space", None), "observation", env)
        n_act, self._act_start = _discrete_size(getattr(env, "action_space", None), "action", env)
        self._horizon = check_int(horizon, "GymnasiumModel: horizon")
        check_flag(absorbing_state, "GymnasiumModel: absorbing_state")
        check_choice(terminal, "GymnasiumModel: terminal", TERMINAL_MODES)
        self.env = env
        self.n_obs = n_obs
        self._n_actions = n_act
        self.absorbing_state = absorbing_state
        self.terminal = terminal
        self._h: int | None = None
        self._done = False
        self._s = 0
        #: episodes that ended before ``H`` steps because the environment reported ``terminated`` / ``truncated``
        #: (a ``TimeLimit`` shorter than the horizon) since this model was built
        self.terminated_episodes = 0
        self.truncated_episodes = 0

    @property
    def n_states(self) -> int:
        return self.n_obs + (1 if self.absorbing_state else 0)

    @property
    def n_actions(self) -> int:
        return self._n_actions

    @property
    def horizon(self) -> int:
        return self._horizon

    @property
    def absorbing_index(self) -> int | None:
        """Index of the absorbing state (``n_obs``), or ``None`` without one."""
        return self.n_obs if self.absorbing_state else None

    def _state(self, obs: Any, where: str) -> int:
        try:
            o = int(obs)
            ok = o == obs
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InputDataError(f"GymnasiumModel: {where} returned the observation {obs!r}, not an integer state")
        s = o - self._obs_start
        if not 0 <= s < self.n_obs:
            raise InputDataError(
                f"GymnasiumModel: {where} returned the observation {o}, outside the observation space "
                f"Discrete({self.n_obs}, start={self._obs_start})"
            )
        return s

    def reset(self, *, seed: int) -> int:
        out = self.env.reset(seed=int(seed))
        obs = out[0] if isinstance(out, tuple) else out
        self._s = self._state(obs, "reset")
        self._h = 0
        self._done = False
        return self._s

    def step(self, action: int) -> int:
        if self._h is None:
            raise InputDataError("GymnasiumModel.step called before reset")
        if self._h >= self._horizon:
            raise InputDataError(f"GymnasiumModel.step: the episode already has H={self._horizon} steps")
        a = int(action)
        if not 0 <= a < self._n_actions:
            raise InputDataError(f"GymnasiumModel.step: action {a} is outside 0..{self._n_actions - 1}")
        h = self._h
        self._h += 1
        if self._done:
            self._s = self.n_obs  # absorbing state, loops to itself
            return self._s
        out = self.env.step(a + self._act_start)
        if not isinstance(out, tuple) or len(out) != 5:
            raise InputDataError("GymnasiumModel: env.step must return (obs, reward, terminated, truncated, info)")
        obs, _, terminated, truncated, _ = out
        self._s = self._state(obs, f"step {h}")
        if terminated or truncated:
            if not self.absorbing_state and self._h < self._horizon:
                raise InputDataError(
                    f"GymnasiumModel: the episode ended after {self._h} steps, shorter than the horizon "
                    f"H={self._horizon}; pass absorbing_state=True to continue in an absorbing state"
                )
            self._done = True
            if self._h < self._horizon:
                if terminated:
                    self.terminated_episodes += 1
                else:
                    self.truncated_episodes += 1
            if terminated and self.terminal == "absorb" and self.absorbing_state:
                self._s = self.n_obs
        return self._s


def collect(
    model: ForwardModel,
    policy: Tensor,
    n: int,
    *,
    generator: torch.Generator,
    name: str = "dataset",
) -> TrajectoryData:
    """``n`` episodes of ``policy`` (``(H, S, A)`` or deterministic ``(H, S)``) on any forward model.

    Each episode is reset with a seed drawn from ``generator``; actions are drawn from
    ``generator`` too.  Returns ``states, actions (n, H)``, ``final_states (n,)``.
    """
    n = check_int(n, f"{name}: the number of rollouts")
    check_generator(generator, f"{name}: generator")
    H, S, A = model_shape(model)
    pol = check_policy(policy, (H, S, A)).cpu()
    seeds = torch.randint(0, 2**62, (n,), generator=generator).tolist()
    u = torch.rand(n, H, generator=generator, dtype=torch.float64)
    cdf = pol.cumsum(-1)
    states = torch.empty(n, H, dtype=torch.int64)
    actions = torch.empty(n, H, dtype=torch.int64)
    final = torch.empty(n, dtype=torch.int64)
    for j in range(n):
        s = model.reset(seed=seeds[j])
        for h in range(H):
            a = min(int(torch.searchsorted(cdf[h, s], u[j, h])), A - 1)
            states[j, h], actions[j, h] = s, a
            s = model.step(a)
        final[j] = s
    return TrajectoryData(states, actions, final, name)


def toy_text_mdp(env: Any, horizon: int, *, terminal: str = "visit") -> tuple[TabularMDP, Tensor]:
    """The exact tabular model of a Gymnasium toy-text environment, as :class:`GymnasiumModel` sees it.

    Reads the model ``env.unwrapped.P[s][a] = [(prob, next_state, reward, terminated), ...]`` and
    ``initial_state_distrib`` (FrozenLake, CliffWalking, Taxi...) and applies the adapter's
    conventions for ``terminal``: ``"visit"``, a state entered with ``terminated`` is visited once
    more, then every action leads to the absorbing state ``n_obs``, which loops to itself;
    ``"absorb"``, a terminating transition leads to the absorbing state directly.  A
    ``TimeLimit`` of ``T < H`` steps sends every state to the absorbing state from stage ``T`` on.  Returns the MDP ``(H, S, A, S)``
    with ``S = n_obs + 1`` and the expected reward ``(H, S, A)`` (0 in and after the absorbing state,
    and after a terminal state).  The reference for RF-Express on these environments.

    Raises:
        InputDataError: the environment has no tabular model ``P``, or (``"visit"``) a state is entered
            both with and without ``terminated`` (then "terminal" is not a property of the state and
            only ``terminal="absorb"`` is Markov).
    """
    check_choice(terminal, "toy_text_mdp: terminal", TERMINAL_MODES)
    horizon = check_int(horizon, "toy_text_mdp: horizon")
    u = getattr(env, "unwrapped", env)
    P = getattr(u, "P", None)
    if not isinstance(P, dict):
        raise InputDataError(f"toy_text_mdp: {type(u).__name__} has no tabular model P (a toy-text environment has one)")
    n_obs, _ = _discrete_size(env.observation_space, "observation", env)
    n_act, _ = _discrete_size(env.action_space, "action", env)
    H, S = int(horizon), n_obs + 1
    p = torch.zeros(S, n_act, S, dtype=torch.float64)
    r = torch.zeros(S, n_act, dtype=torch.float64)
    entered = torch.zeros(S, 2, dtype=torch.bool)  # entered without / with terminated
    for s in range(n_obs):
        for a in range(n_act):
            for prob, nxt, rew, done in P[s][a]:
                target = n_obs if (done and terminal == "absorb") else int(nxt)
                p[s, a, target] += float(prob)
                r[s, a] += float(prob) * float(rew)
                entered[int(nxt), int(bool(done))] |= float(prob) > 0
    p[n_obs, :, n_obs] = 1.0
    if terminal == "visit":
        both = (entered[:, 0] & entered[:, 1]).nonzero().flatten().tolist()
        if both:
            raise InputDataError(f"toy_text_mdp: states {both[:5]} are entered both with and without 'terminated': "
                                 "the 'visit' convention is not Markov here; use terminal='absorb'")
        ends = entered[:, 1]
        p[ends] = 0.0
        p[ends, :, n_obs] = 1.0
        r[ends] = 0.0
    trans = p.expand(H, S, n_act, S).clone()
    reward = r.expand(H, S, n_act).clone()
    limit = getattr(getattr(env, "spec", None), "max_episode_steps", None)
    if limit is not None and int(limit) < H:
        trans[int(limit):] = 0.0
        trans[int(limit):, :, :, n_obs] = 1.0
        reward[int(limit):] = 0.0
    initial = torch.zeros(S, dtype=torch.float64)
    initial[:n_obs] = torch.as_tensor(u.initial_state_distrib, dtype=torch.float64)
    return TabularMDP(trans, initial), reward
