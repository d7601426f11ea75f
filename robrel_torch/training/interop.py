"""Interop with existing PbRL outputs: the ``imitation`` library's preference data and reward modules.

The work is done by one module per concept; this one keeps the short entry points:

- :mod:`~robrel_torch.training.imitation_data`: labels (hard, ties, BTL bands; the symmetric
  :data:`HARD_LABEL_CUTOFF`), fragments (segments and their start steps, unequal lengths), terminal
  flags and short episodes (:func:`~robrel_torch.training.imitation_data.feedback_from_imitation`);
- :mod:`~robrel_torch.training.observations`: observation encodings (integer, one-hot checked, a
  matrix such as a seals ``observation_matrix``, a function);
- :mod:`~robrel_torch.training.sampled_labels`: sampled labels that contradict each other, and the
  threshold that keeps the judge's reward feasible;
- :mod:`~robrel_torch.training.reward_nets`: reward networks tabulated without side effects, with
  expectations over ``p(s' | s, a)``, shaped / normalised networks by explicit choice, ensembles;
- :mod:`~robrel_torch.training.ensemble_audit`: an ensemble's mean and each member audited.

Nothing here imports ``imitation``: its types are read by their fields (duck typing), and its
reward-network classes are recognised only when imitation is already imported.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.device import check_device
from ..model.feedback import TrajectoryComparisons
from ..model.tensor_input import as_tensor
from ..model.scalar_input import check_float_dtype, check_shape
from .imitation_data import HARD_LABEL_CUTOFF, feedback_from_imitation
from .observations import ObservationEncoding
from .reward_nets import tabulate_reward_net

__all__ = ["HARD_LABEL_CUTOFF", "comparisons_from_imitation", "reward_from_imitation_net", "reward_from_module"]


def comparisons_from_imitation(
    pairs: Any,
    preferences: Sequence[float] | np.ndarray | None = None,
    *,
    horizon: int,
    states: int,
    actions: int,
    t: float = 0.0,
    temperature: float = 1.0,
    tolerance: float | Sequence[float] | np.ndarray = 0.0,
    starts: Sequence[tuple[int, int]] | np.ndarray | None = None,
    stationary: bool = False,
    state_index: Callable[[Any], int] | None = None,
    action_index: Callable[[Any], int] | None = None,
    observations: ObservationEncoding | None = None,
    trajectories: Sequence[Any] | None = None,
) -> TrajectoryComparisons:
    """The index rows of :func:`~robrel_torch.training.imitation_data.feedback_from_imitation` (same arguments;
    ``state_index``: an observation -> state function, the older spelling of ``observations=``).

    Rows in pair order: one per hard label, two per tie or soft label (``lower`` then ``upper``, see
    :mod:`robrel_torch.model.btl`); segments when some fragment is shorter than ``H``.

    Raises:
        InputDataError: as ``feedback_from_imitation``, and for pairs of unequal lengths (linear rows: use
            ``feedback_from_imitation``).
    """
    if state_index is not None:
        if observations is not None:
            raise InputDataError("give observations= or state_index=, not both")
        observations = ObservationEncoding.from_function(state_index, states)
    fb = feedback_from_imitation(pairs, preferences, horizon=horizon, states=states, actions=actions,
                                 observations=observations, t=t, temperature=temperature, tolerance=tolerance,
                                 starts=starts, trajectories=trajectories, stationary=stationary,
                                 action_index=action_index)
    if fb.linear_t.shape[0]:
        i = int(fb.pairs[len(fb.comparisons)])
        f = pairs.fragments1[i] if hasattr(pairs, "fragments1") else list(pairs)[i][0]
        g = pairs.fragments2[i] if hasattr(pairs, "fragments2") else list(pairs)[i][1]
        raise InputDataError(f"pair {i}: fragments of {len(f.acts)} and {len(g.acts)} actions are no index row "
                             "(equal lengths, at most H); feedback_from_imitation reads them as linear rows")
    return fb.comparisons


def reward_from_module(fn: Callable[[Tensor, Tensor, Tensor], Tensor], horizon: int, states: int, actions: int,
                       *, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> Tensor:
    """Evaluate a reward model on every ``(h, s, a)``: ``fn(steps (N,), states (N,), actions (N,)) -> (N,)``.

    Returns the tabular reward ``(H, S, A)`` (detached), ready for ``audit(..., rewards=[...])``.
    """
    horizon, states, actions = check_shape((horizon, states, actions), "(horizon, states, actions)")
    if not callable(fn):
        raise InputDataError(f"fn: expected a reward model fn(steps, states, actions), got {type(fn).__name__}")
    dtype, device = check_float_dtype(dtype), check_device(device)
    h, s, a = torch.meshgrid(torch.arange(horizon), torch.arange(states), torch.arange(actions), indexing="ij")
    with torch.no_grad():
        out = fn(h.reshape(-1).to(device), s.reshape(-1).to(device), a.reshape(-1).to(device))
    out = as_tensor(out, "the reward module's output").reshape(-1)
    if out.shape[0] != horizon * states * actions:
        raise InputDataError(f"reward module returned {out.shape[0]} values, expected {horizon * states * actions}")
    if not torch.isfinite(out).all():
        raise InputDataError("reward module returned non-finite values")
    return out.to(dtype).reshape(horizon, states, actions)


def reward_from_imitation_net(net: Any, horizon: int, states: int, actions: int, **options: Any) -> Tensor:
    """:func:`~robrel_torch.training.reward_nets.tabulate_reward_net` with positional sizes (``options``: its
    keywords: ``observations``, ``transitions``, ``done``, ``shaping``, ``normalization``...)."""
    return tabulate_reward_net(net, horizon=horizon, states=states, actions=actions, **options)
