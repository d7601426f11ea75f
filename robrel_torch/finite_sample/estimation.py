"""Estimation from data (section 5, "Estimation"): empirical occupancies (Eq. 7) and transition models.

A dataset of ``n`` trajectories of horizon ``H`` is a :class:`TrajectoryData`: index tensors
``states (*B, n, H)`` and ``actions (*B, n, H)`` and, optionally, the state reached after
the last action, ``final_states (*B, n)`` (the paper's ``s_{H+1}``).  Leading batch
dimensions ``*B`` hold several datasets of the same size, estimated in one call.

- :func:`empirical_occupancy`: ``d_hat_h(s, a) = (1/n) sum_j 1{s_h^j = s, a_h^j = a}`` with
  the counts ``n_h(s, a)``; every stage sums to exactly 1 and ``E[d_hat] = d^pi``.
- :func:`transition_counts` / :func:`estimate_transitions`: ``n_h(s, a, s')`` and
  ``p_hat_h(s'|s, a) = n_h(s, a, s') / n_h(s, a)``.  **Unvisited rule**: where
  ``n_h(s, a) = 0`` the estimate is the uniform law ``1/S`` (the convention of RF-Express,
  Ménard et al. 2021).  Transitions out of stage ``H-1`` are only observed when
  ``final_states`` is given; otherwise stage ``H-1`` is unvisited everywhere, which is
  harmless because the package never uses it (see :mod:`robrel_torch.model.mdp`).

Every function validates its input and raises :class:`~robrel_torch.errors.InputDataError`
naming the dataset, the trajectory and the step at fault.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.device import check_device
from ..model.scalar_input import check_float_dtype, check_int, check_shape
from ..model.mdp import TabularMDP

__all__ = [
    "TrajectoryData",
    "OccupancyEstimate",
    "TransitionEstimate",
    "as_trajectory_data",
    "empirical_occupancy",
    "transition_counts",
    "estimate_transitions",
    "estimate_initial",
    "estimate_mdp",
]


def _index(x: object, name: str, device: torch.device | str | None = None) -> Tensor:
    try:
        t = torch.as_tensor(x, device=device)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise InputDataError(f"{name}: cannot be read as an index tensor ({exc})") from None
    if t.is_floating_point():
        if not torch.isfinite(t).all() or (t != t.round()).any():
            raise InputDataError(f"{name}: expected integer indices, got non-integer values")
    elif t.is_complex() or t.dtype == torch.bool:
        raise InputDataError(f"{name}: expected integer indices, got dtype {t.dtype}")
    return t.to(torch.int64)


@dataclass(frozen=True, eq=False)
class TrajectoryData:
    """A dataset of ``n`` state-action trajectories (or a batch ``*B`` of equally sized ones).

    Attributes:
        states: ``(*B, n, H)`` int64 state indices ``s_0 .. s_{H-1}``.
        actions: ``(*B, n, H)`` int64 action indices ``a_0 .. a_{H-1}``.
        final_states: ``(*B, n)`` int64 ``s_H`` reached after the last action, or ``None``.
        name: how error messages call this dataset (e.g. ``"D1"``).

    Construction checks shapes only; :meth:`check` checks the indices against ``(H, S, A)``.
    """

    states: Tensor
    actions: Tensor
    final_states: Tensor | None = None
    name: str = "dataset"

    def __post_init__(self) -> None:
        s = _index(self.states, f"{self.name} states")
        a = _index(self.actions, f"{self.name} actions")
        if s.dim() < 2:
            raise InputDataError(f"{self.name}: states must have shape (*B, n, H), got {tuple(s.shape)}")
        if a.shape != s.shape:
            raise InputDataError(
                f"{self.name}: states {tuple(s.shape)} and actions {tuple(a.shape)} must have the same shape (*B, n, H)"
            )
        f = None
        if self.final_states is not None:
            f = _index(self.final_states, f"{self.name} final states")
            if f.shape != s.shape[:-1]:
                raise InputDataError(
                    f"{self.name}: final_states must have shape {tuple(s.shape[:-1])}, got {tuple(f.shape)}"
                )
        object.__setattr__(self, "states", s)
        object.__setattr__(self, "actions", a)
        object.__setattr__(self, "final_states", f)

    @property
    def n(self) -> int:
        """Number of trajectories per dataset."""
        return int(self.states.shape[-2])

    @property
    def horizon(self) -> int:
        return int(self.states.shape[-1])

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.states.shape[:-2])

    def check(self, shape: tuple[int, int, int]) -> None:
        """Raise :class:`InputDataError` unless every trajectory has ``H`` steps and in-range indices."""
        H, S, A = shape
        if self.n == 0:
            raise InputDataError(f"{self.name}: the dataset has zero trajectories")
        if self.horizon != H:
            longer = "longer" if self.horizon > H else "shorter"
            raise InputDataError(
                f"{self.name}: trajectories have {self.horizon} steps, {longer} than the horizon H={H}"
            )
        for what, x, size in (("state", self.states, S), ("action", self.actions, A)):
            bad = (x < 0) | (x >= size)
            if bad.any():
                idx = [int(i) for i in bad.nonzero()[0]]
                *b, j, h = idx
                where = f"trajectory {j}" + (f" of batch element {tuple(b)}" if b else "")
                raise InputDataError(
                    f"{self.name}: {what} {int(x[tuple(idx)])} in {where} at step {h} is outside the "
                    f"{what} space 0..{size - 1}"
                )
        if self.final_states is not None:
            bad = (self.final_states < 0) | (self.final_states >= S)
            if bad.any():
                idx = tuple(int(i) for i in bad.nonzero()[0])
                raise InputDataError(
                    f"{self.name}: final state {int(self.final_states[idx])} of trajectory {idx[-1]} is outside "
                    f"the state space 0..{S - 1}"
                )

    def to(self, device: torch.device | str | None) -> "TrajectoryData":
        f = None if self.final_states is None else self.final_states.to(device)
        return TrajectoryData(self.states.to(device), self.actions.to(device), f, self.name)


def as_trajectory_data(data: object, name: str = "dataset") -> TrajectoryData:
    """Accept a :class:`TrajectoryData`, a ``(states, actions)`` pair or a ``(states, actions, final_states)`` triple."""
    if isinstance(data, TrajectoryData):
        return data if data.name != "dataset" or name == "dataset" else TrajectoryData(
            data.states, data.actions, data.final_states, name)
    if isinstance(data, (tuple, list)) and len(data) in (2, 3):
        return TrajectoryData(*data, name=name)  # type: ignore[misc]
    raise InputDataError(
        f"{name}: expected TrajectoryData or a (states, actions) pair of (n, H) index tensors, got {type(data).__name__}"
    )


@dataclass(frozen=True, eq=False)
class OccupancyEstimate:
    """Empirical occupancy of Eq. 7.

    Attributes:
        occupancy: ``(*B, H, S, A)`` ``d_hat``; every stage sums to 1.
        counts: ``(*B, H, S, A)`` int64 visit counts ``n_h(s, a)``.
        n: number of trajectories behind each estimate.
    """

    occupancy: Tensor
    counts: Tensor
    n: int


def _visit_counts(states: Tensor, actions: Tensor, shape: tuple[int, int, int]) -> Tensor:
    """``(*B, n, H)`` indices -> counts ``(*B, H, S, A)`` by one scatter-add."""
    H, S, A = shape
    batch = states.shape[:-2]
    flat = (torch.arange(H, device=states.device) * (S * A) + states * A + actions)  # (*B, n, H)
    flat = flat.reshape(-1, flat.shape[-2] * H)
    counts = torch.zeros(flat.shape[0], H * S * A, dtype=torch.int64, device=states.device)
    counts.scatter_add_(1, flat, torch.ones_like(flat))
    return counts.reshape(*batch, H, S, A)


def empirical_occupancy(
    data: TrajectoryData | tuple[Tensor, Tensor],
    *,
    shape: tuple[int, int, int],
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    name: str = "dataset",
) -> OccupancyEstimate:
    """``d_hat_h(s, a) = n_h(s, a) / n`` (Eq. 7) for a dataset or a batch of datasets.

    Args:
        data: :class:`TrajectoryData` (or ``(states, actions)``), ``(*B, n, H)`` indices.
        shape: ``(H, S, A)`` of the environment.
        dtype, device: of the returned occupancy (counts are int64 on ``device``).
        name: the dataset's name in error messages.

    Returns:
        :class:`OccupancyEstimate` with ``occupancy (*B, H, S, A)`` and ``counts (*B, H, S, A)``.

    Raises:
        InputDataError: zero trajectories, wrong length, indices outside ``S`` or ``A``.
    """
    shape, dtype, device = check_shape(shape), check_float_dtype(dtype), check_device(device)
    d = as_trajectory_data(data, name)
    d.check(shape)
    d = d.to(device)
    counts = _visit_counts(d.states, d.actions, shape)
    return OccupancyEstimate(occupancy=counts.to(dtype) / d.n, counts=counts, n=d.n)


@dataclass(frozen=True, eq=False)
class TransitionEstimate:
    """Transition model estimated from counts.

    Attributes:
        transitions: ``(H, S, A, S)`` ``p_hat``; uniform ``1/S`` where ``visits == 0``.
        counts: ``(H, S, A, S)`` int64 ``n_h(s, a, s')``.
        visits: ``(H, S, A)`` int64 ``n_h(s, a) = sum_s' n_h(s, a, s')``.
    """

    transitions: Tensor
    counts: Tensor
    visits: Tensor

    @property
    def visited(self) -> Tensor:
        """``(H, S, A)`` bool: ``n_h(s, a) > 0``."""
        return self.visits > 0


def transition_counts(
    data: TrajectoryData | tuple[Tensor, Tensor],
    *,
    shape: tuple[int, int, int],
    device: torch.device | str | None = None,
    name: str = "dataset",
) -> Tensor:
    """``n_h(s, a, s')`` ``(H, S, A, S)`` int64 from ``(n, H)`` trajectories (batch dims are summed over).

    Step ``h < H-1`` contributes ``(s_h, a_h, s_{h+1})``; step ``H-1`` contributes
    ``(s_{H-1}, a_{H-1}, s_H)`` only when the dataset has ``final_states``.
    """
    shape, device = check_shape(shape), check_device(device)
    d = as_trajectory_data(data, name)
    d.check(shape)
    d = d.to(device)
    H, S, A = shape
    s = d.states.reshape(-1, H)
    a = d.actions.reshape(-1, H)
    if d.final_states is not None:
        nxt = torch.cat([s[:, 1:], d.final_states.reshape(-1, 1)], dim=1)
        steps = H
    else:
        nxt = s[:, 1:]
        steps = H - 1
    h = torch.arange(steps, device=s.device)
    flat = ((h * S + s[:, :steps]) * A + a[:, :steps]) * S + nxt
    counts = torch.zeros(H * S * A * S, dtype=torch.int64, device=s.device)
    counts.scatter_add_(0, flat.reshape(-1), torch.ones(flat.numel(), dtype=torch.int64, device=s.device))
    return counts.reshape(H, S, A, S)


def estimate_transitions(counts: Tensor, *, dtype: torch.dtype = torch.float64) -> TransitionEstimate:
    """``p_hat = n_h(s, a, s') / n_h(s, a)`` from counts ``(H, S, A, S)``, uniform ``1/S`` where unvisited."""
    dtype = check_float_dtype(dtype)
    c = _index(counts, "transition counts")
    if c.dim() != 4 or c.shape[1] != c.shape[3]:
        raise InputDataError(f"transition counts: expected shape (H, S, A, S), got {tuple(c.shape)}")
    if (c < 0).any():
        raise InputDataError("transition counts: negative count")
    S = int(c.shape[-1])
    visits = c.sum(-1)
    p = c.to(dtype) / visits.clamp_min(1).unsqueeze(-1).to(dtype)
    p = torch.where((visits > 0).unsqueeze(-1), p, torch.full_like(p, 1.0 / S))
    return TransitionEstimate(transitions=p, counts=c, visits=visits)


def estimate_initial(
    data: TrajectoryData | tuple[Tensor, Tensor],
    *,
    n_states: int,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    name: str = "dataset",
) -> Tensor:
    """Empirical law ``(S,)`` of ``s_0`` over the dataset's trajectories (batch dims are pooled)."""
    n_states, dtype, device = check_int(n_states, "n_states"), check_float_dtype(dtype), check_device(device)
    d = as_trajectory_data(data, name)
    if d.n == 0:
        raise InputDataError(f"{name}: the dataset has zero trajectories")
    s0 = d.states[..., 0].reshape(-1).to(device)
    if ((s0 < 0) | (s0 >= n_states)).any():
        bad = int(s0[(s0 < 0) | (s0 >= n_states)][0])
        raise InputDataError(f"{name}: initial state {bad} is outside the state space 0..{n_states - 1}")
    c = torch.bincount(s0, minlength=n_states).to(dtype)
    return c / c.sum()


def estimate_mdp(
    data: TrajectoryData | tuple[Tensor, Tensor],
    *,
    shape: tuple[int, int, int],
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    name: str = "dataset",
) -> TabularMDP:
    """A :class:`TabularMDP` with ``p_hat`` (uniform where unvisited) and the empirical initial law."""
    shape = check_shape(shape)
    counts = transition_counts(data, shape=shape, device=device, name=name)
    p = estimate_transitions(counts, dtype=dtype).transitions
    mu = estimate_initial(data, n_states=shape[1], dtype=dtype, device=device, name=name)
    return TabularMDP(p, mu)
