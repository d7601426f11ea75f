"""RF-Express (Ménard et al. 2021): reward-free exploration of a forward model, stage-dependent.

Rob-ReL (Algorithm 1, line "RF-Express") explores each demonstration environment
``M_D,i`` with RF-Express and uses the resulting transition estimate ``p_hat_D,i``.
With stages ``h = 0 .. H-1`` (the paper writes ``1 .. H``):

- counts ``n_h(s, a)`` and ``n_h(s, a, s')``; ``p_hat_h(s'|s, a) = n_h(s, a, s') / n_h(s, a)``,
  ``1/S`` where ``n_h(s, a) = 0``;
- threshold ``beta(n, delta) = log(3 S A H / delta) + S log(8 e (n + 1))``;
- the **clipped** upper bound (the paper's ``W``), ``W_H = 0`` and

      W_h(s, a) = min(H, 15 H^2 beta(n, delta) / n + (1 + 1/H) sum_s' p_hat_h(s'|s, a) max_a' W_{h+1}(s', a')),

  ``W_h(s, a) = H`` where ``n = 0``;
- the **unclipped** bound: the same recursion without ``min(H, .)``, and an unvisited pair
  ``n = 0`` gets the bonus of a pair visited once, ``15 H^2 beta(1, delta)`` (and the
  uniform ``p_hat``).  It is finite everywhere and strictly decreasing in the counts;
- after every episode the exploration policy is recomputed: greedy in the sampling bound,
  ``pi_h(s) in argmax_a W_h(s, a)``, **ties broken uniformly at random** with the seeded
  generator;
- stopping rule (always with the clipped bound): ``3 e sqrt(max_a W_0(s_0, a)) +
  max_a W_0(s_0, a) <= epsilon / 2``, where ``s_0`` ranges over the initial states seen so
  far (the max is taken; with a deterministic start it is the paper's rule), or the episode
  budget ``N`` is spent.

Why two bounds (a known trap): with the clip, every ``W`` equals ``H`` until
``15 H^2 beta(n) / n < H``, that is until each pair has ``n > 15 H beta(n)`` visits
(thousands even on small MDPs).  Until then every action ties; a lowest-index argmax would
play action 0 forever and a random tie-break plays uniformly at random.  The unclipped bound
(``sampling="unclipped"``, the default, as in the authors' experiments) still ranks actions
by their sums of bonuses and drives the agent to rarely visited pairs from the first
episode.  The clipped bound keeps the theoretical stopping rule.  ``sampling="clipped"``
gives the paper's rule verbatim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.device import check_device
from ..model.tensor_input import as_tensor, is_real
from ..model.scalar_input import check_choice, check_flag, check_generator, check_int, check_seed, check_shape
from .estimation import TrajectoryData
from .forward_model import ForwardModel, model_shape
from ..model.mdp import TabularMDP

__all__ = ["SAMPLING_RULES", "ExplorationResult", "beta_threshold", "rf_express_bound", "stopping_value", "rf_express"]

SAMPLING_RULES = ("unclipped", "clipped")


def check_delta(delta: float, name: str = "delta") -> float:
    if not is_real(delta):
        raise InputDataError(f"{name} must be a number in (0, 1), got {delta!r}")
    d = float(delta)
    if not 0.0 < d < 1.0:
        raise InputDataError(f"{name} must lie in (0, 1), got {d}")
    return d


def check_epsilon(epsilon: float, upper: float | None = None, name: str = "epsilon") -> float:
    if not is_real(epsilon):
        raise InputDataError(f"{name} must be a positive number, got {epsilon!r}")
    e = float(epsilon)
    if not (math.isfinite(e) and e > 0):
        raise InputDataError(f"{name} must be a finite number > 0, got {e}")
    if upper is not None and e > upper:
        raise InputDataError(f"{name} must lie in (0, {upper:g}], got {e}")
    return e


def beta_threshold(n: Tensor | float, *, delta: float, shape: tuple[int, int, int]) -> Tensor:
    """``beta(n, delta) = log(3 S A H / delta) + S log(8 e (n + 1))`` elementwise for counts ``n`` (any shape)."""
    H, S, A = check_shape(shape)
    delta = check_delta(delta)
    n = as_tensor(n, "counts n", dtype=torch.float64) if not torch.is_tensor(n) else n.to(torch.float64)
    return math.log(3 * S * A * H / delta) + S * torch.log(8 * math.e * (n + 1))


def rf_express_bound(
    counts: Tensor,
    *,
    delta: float,
    clip: bool = True,
) -> Tensor:
    """The RF-Express upper bound ``W (H, S, A)`` from transition counts ``n_h(s, a, s') (H, S, A, S)``.

    ``clip=True``: the paper's ``W`` (``min(H, .)``, ``H`` where unvisited).  ``clip=False``: the
    unclipped sampling bound (no ``min``, unvisited pairs get the bonus of ``n = 1``).
    """
    c = as_tensor(counts, "transition counts")
    if c.dim() != 4 or c.shape[1] != c.shape[3] or c.is_complex() or c.dtype == torch.bool:
        raise InputDataError(f"transition counts: expected real counts of shape (H, S, A, S), got {c.dtype} "
                             f"{tuple(c.shape)}")
    H, S, A, _ = c.shape
    c = c.to(torch.float64)
    n = c.sum(-1)
    log_term = math.log(3 * S * A * H / check_delta(delta))
    visited = n > 0
    if clip:
        beta = log_term + S * torch.log(8 * math.e * (n + 1))
        bonus = torch.where(visited, 15 * H * H * beta / n.clamp_min(1), torch.full_like(n, math.inf))
    else:
        m = n.clamp_min(1)
        bonus = 15 * H * H * (log_term + S * torch.log(8 * math.e * (m + 1))) / m
    p = torch.where(visited.unsqueeze(-1), c / n.clamp_min(1).unsqueeze(-1), torch.full_like(c, 1.0 / S))
    W = torch.empty_like(n)
    v = torch.zeros(S, dtype=torch.float64, device=c.device)
    grow = 1.0 + 1.0 / H
    for h in range(H - 1, -1, -1):
        w = bonus[h] + grow * (p[h] @ v)
        if clip:
            w = w.clamp(max=float(H))
        W[h] = w
        v = w.max(-1).values
    return W


def stopping_value(W: Tensor, initial_states: Tensor) -> float:
    """``3 e sqrt(w) + w`` with ``w = max_{s_0 seen} max_a W_0(s_0, a)``; ``initial_states`` a bool ``(S,)`` mask."""
    w = float(W[0][initial_states].max())
    return 3 * math.e * math.sqrt(w) + w


@dataclass(frozen=True, eq=False)
class ExplorationResult:
    """Output of :func:`rf_express`.

    Attributes:
        transitions: ``(H, S, A, S)`` ``p_hat`` (uniform ``1/S`` where unvisited).
        counts: ``(H, S, A, S)`` int64 ``n_h(s, a, s')`` (stage ``H-1`` counts ``s_H``).
        visits: ``(H, S, A)`` int64 ``n_h(s, a)``.
        initial: ``(S,)`` empirical law of ``s_0``.
        data: the collected episodes (``states, actions (N, H)``, ``final_states (N,)``).
        episodes: ``N``, episodes played.
        stopped: the stopping rule was met (else the budget ran out).
        stopping_value: final ``3 e sqrt(max_a W_0) + max_a W_0`` with the clipped bound.
        bound: ``(H, S, A)`` final clipped ``W``.
        history: ``(N,)`` stopping value after each episode when ``epsilon`` was given, else ``None``.
        epsilon, delta, sampling: the settings used.
    """

    transitions: Tensor
    counts: Tensor
    visits: Tensor
    initial: Tensor
    data: TrajectoryData
    episodes: int
    stopped: bool
    stopping_value: float
    bound: Tensor
    history: Tensor | None
    epsilon: float | None
    delta: float
    sampling: str

    @property
    def mdp(self) -> TabularMDP:
        """The estimated MDP ``(p_hat, initial)``."""
        return TabularMDP(self.transitions, self.initial)


def _greedy(W: Tensor, generator: torch.Generator) -> list[list[int]]:
    """``argmax_a W (H, S, A)`` per ``(h, s)``, uniform among (relative 1e-12) ties, as nested lists."""
    top = W.max(-1, keepdim=True).values
    ties = W >= top - 1e-12 * top.abs().clamp_min(1.0)
    u = torch.rand(W.shape, generator=generator, dtype=torch.float64).to(W.device)
    return torch.where(ties, u, torch.full_like(u, -1.0)).argmax(-1).tolist()


def rf_express(
    model: ForwardModel,
    *,
    episodes: int | None = None,
    epsilon: float | None = None,
    delta: float = 0.1,
    sampling: str = "unclipped",
    seed: int | None = None,
    generator: torch.Generator | None = None,
    progress: bool = True,
    device: torch.device | str | None = None,
) -> ExplorationResult:
    """Explore ``model`` with RF-Express and estimate its transitions.

    Args:
        model: a :class:`~robrel_torch.finite_sample.forward_model.ForwardModel` (``TabularSimulator``, ``GymnasiumModel``...).
        episodes: budget ``N`` (maximum number of episodes).
        epsilon: accuracy of the stopping rule ``3e sqrt(max_a W_0) + max_a W_0 <= epsilon/2``
            (clipped bound); ``None``: run the whole budget.  At least one of the two is needed.
        delta: confidence in ``(0, 1)``.
        sampling: ``"unclipped"`` (default) or ``"clipped"``: which bound the greedy
            exploration policy maximises (see the module docstring).
        seed / generator: randomness of the tie-breaks and of the per-episode reset seeds
            (``seed`` builds a fresh ``torch.Generator``; default seed 0).
        progress: show a tqdm progress bar over episodes.
        device: where counts and bounds are computed.

    Raises:
        InputDataError: ``epsilon`` not > 0, ``delta`` outside ``(0, 1)``, no budget and no
            ``epsilon``, an unknown ``sampling``, a state returned outside ``0..S-1``.
    """
    from tqdm.auto import tqdm

    H, S, A = model_shape(model, "rf_express: model")
    delta, epsilon, episodes = _check_run(episodes, epsilon, delta, sampling)
    check_flag(progress, "progress")
    if generator is None:
        generator = torch.Generator().manual_seed(0 if seed is None else check_seed(seed))
    else:
        check_generator(generator)
    log = _EpisodeLog(H, S, A, check_device(device) or torch.device("cpu"))
    clip_sampling = sampling == "clipped"
    W_sample = torch.full((H, S, A), float(H), dtype=torch.float64, device=log.counts.device)
    history: list[float] = []
    stopped = False
    bar = tqdm(total=episodes, disable=not progress, desc="RF-Express", unit="ep", leave=False)
    try:
        while episodes is None or log.episodes < episodes:
            log.add(*_episode(model, _greedy(W_sample, generator), generator, H, S))
            bar.update(1)
            W_sample = rf_express_bound(log.counts, delta=delta, clip=clip_sampling)
            if epsilon is not None:
                W_clip = W_sample if clip_sampling else rf_express_bound(log.counts, delta=delta, clip=True)
                history.append(stopping_value(W_clip, log.seen0))
                if history[-1] <= epsilon / 2:
                    stopped = True
                    break
    finally:
        bar.close()
    return log.result(delta=delta, epsilon=epsilon, sampling=sampling, stopped=stopped,
                      history=torch.tensor(history, dtype=torch.float64) if epsilon is not None else None)


def _check_run(episodes: int | None, epsilon: float | None, delta: float, sampling: str
               ) -> tuple[float, float | None, int | None]:
    """Validated ``(delta, epsilon, episodes)``; at least a budget or an accuracy."""
    check_choice(sampling, "sampling", SAMPLING_RULES)
    delta = check_delta(delta)
    if epsilon is not None:
        epsilon = check_epsilon(epsilon)
    if episodes is None and epsilon is None:
        raise InputDataError("rf_express: give an episode budget (episodes=N), an accuracy (epsilon=...), or both")
    if episodes is not None:
        episodes = check_int(episodes, "episodes")
    return delta, epsilon, episodes


def _episode(model: ForwardModel, pol: list[list[int]], generator: torch.Generator, H: int,
             S: int) -> tuple[list[int], list[int], int]:
    """One episode of the greedy policy ``pol[h][s]``: visited states, actions and the final state."""
    s = model.reset(seed=int(torch.randint(0, 2**62, (1,), generator=generator)))
    ss, aa = [], []
    for h in range(H):
        if not 0 <= int(s) < S:
            where = "reset" if h == 0 else f"step {h - 1}"
            raise InputDataError(f"rf_express: the model returned state {s} at {where}, outside 0..{S - 1}")
        a = pol[h][s]
        ss.append(int(s))
        aa.append(a)
        s = model.step(a)
    if not 0 <= int(s) < S:
        raise InputDataError(f"rf_express: the model returned state {s} at step {H - 1}, outside 0..{S - 1}")
    return ss, aa, int(s)


class _EpisodeLog:
    """Transition counts ``(H, S, A, S)`` and the episodes of an exploration run."""

    def __init__(self, H: int, S: int, A: int, device: torch.device) -> None:
        self.counts = torch.zeros(H, S, A, S, dtype=torch.int64, device=device)
        self.seen0 = torch.zeros(S, dtype=torch.bool, device=device)
        self.states: list[list[int]] = []
        self.actions: list[list[int]] = []
        self.final: list[int] = []
        self._hh = torch.arange(H, device=device)

    @property
    def episodes(self) -> int:
        return len(self.states)

    def add(self, ss: list[int], aa: list[int], final: int) -> None:
        dev = self.counts.device
        self.states.append(ss)
        self.actions.append(aa)
        self.final.append(final)
        nxt = torch.tensor(ss[1:] + [final], device=dev)
        self.counts.index_put_((self._hh, torch.tensor(ss, device=dev), torch.tensor(aa, device=dev), nxt),
                               torch.ones(len(ss), dtype=torch.int64, device=dev), accumulate=True)
        self.seen0[ss[0]] = True

    def result(self, *, delta: float, epsilon: float | None, sampling: str, stopped: bool,
               history: Tensor | None) -> ExplorationResult:
        """Empirical transitions (uniform where unvisited), initial distribution and the clipped bound."""
        counts = self.counts
        H, S = counts.shape[0], counts.shape[1]
        dev = counts.device
        W_clip = rf_express_bound(counts, delta=delta, clip=True)
        visits = counts.sum(-1)
        p = torch.where((visits > 0).unsqueeze(-1), counts.to(torch.float64) / visits.clamp_min(1).unsqueeze(-1),
                        torch.full((H, S, counts.shape[2], S), 1.0 / S, dtype=torch.float64, device=dev))
        mu = torch.bincount(torch.tensor([x[0] for x in self.states], device=dev), minlength=S).to(torch.float64)
        data = TrajectoryData(torch.tensor(self.states, dtype=torch.int64), torch.tensor(self.actions, dtype=torch.int64),
                              torch.tensor(self.final, dtype=torch.int64), "RF-Express episodes")
        return ExplorationResult(transitions=p, counts=counts, visits=visits, initial=mu / mu.sum(), data=data,
                                 episodes=self.episodes, stopped=stopped, stopping_value=stopping_value(W_clip, self.seen0),
                                 bound=W_clip, history=history, epsilon=epsilon, delta=delta, sampling=sampling)
