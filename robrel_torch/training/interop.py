"""Interop with existing PbRL outputs: the ``imitation`` library's preference data and reward modules.

Nothing here imports ``imitation``: its types are read by their fields (duck typing), so
objects from ``imitation.data.types`` (``TrajectoryPair``, ``TrajectoryWithRew``) and
``imitation.algorithms.preference_comparisons.PreferenceDataset`` work, and so do plain
stand-ins with the same fields.

- A fragment has ``obs`` (``T + 1`` observations) and ``acts`` (``T`` actions).  A whole
  episode (``T == H``) is a trajectory from step 0.  A shorter fragment is a *segment*: its
  start step is given by ``starts=`` (imitation's fragmenters do not record it), or, for a
  reward that does not depend on the step, ``stationary=True`` places it at step 0.
- A preference is imitation's probability ``q`` that the *first* fragment is preferred.
  Within :data:`HARD_LABEL_CUTOFF` of 1 (or of 0), it is a hard preference for the first
  (the second) fragment: one row ``G(rejected) - G(preferred) <= t``.  Anything strictly
  between is a Bradley-Terry label (imitation's ``SyntheticGatherer(sample=False)`` computes
  ``q = sigmoid((G1 - G2) / temperature)``): two rows, the band
  ``|G1 - G2 - temperature * logit(q)| <= tolerance`` (:mod:`robrel_torch.model.btl`); ``q = 0.5``
  is a tie.  ``tolerance = 0`` (default) makes it an equality, with a
  :class:`~robrel_torch.errors.SlaterWarning`.  imitation stores ``q`` in float32 (relative
  error up to ``6e-8``, so ``logit(q)`` is off by up to about ``6e-8 / min(q, 1 - q)``): a
  tolerance of ``1e-5 * temperature`` absorbs that for labels away from 0 and 1.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.btl import btl_thresholds, warn_equalities
from ..model.feedback import TrajectoryComparisons

__all__ = ["HARD_LABEL_CUTOFF", "comparisons_from_imitation", "reward_from_module", "reward_from_imitation_net"]

#: A label ``q >= 1 - HARD_LABEL_CUTOFF`` is a hard preference for the first fragment, ``q <= HARD_LABEL_CUTOFF``
#: one for the second (``logit`` beyond ``+-27.6`` says "certain"; float32 rounds ``1 - 1e-12`` to 1 anyway).
HARD_LABEL_CUTOFF = 1e-12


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


def _pairs_and_labels(pairs: Any, preferences: Any) -> tuple[list, np.ndarray]:
    """``[(fragment1, fragment2), ...]`` and the labels ``q (m,)`` float64, checked to be probabilities."""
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
    bad = ~(np.isfinite(prefs) & (prefs >= 0) & (prefs <= 1))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputDataError(f"pair {i}: preference {prefs[i]} is not a probability")
    return frags, prefs


def _fragment(f: Any, name: str, horizon: int, states: int, actions: int, state_index, action_index
              ) -> tuple[Tensor, Tensor]:
    acts = np.asarray(f.acts)
    obs = np.asarray(f.obs)
    if not 1 <= len(acts) <= horizon:
        raise InputDataError(f"{name}: {len(acts)} actions, expected 1..H={horizon} (a whole episode or a "
                             "shorter fragment)")
    if len(obs) < len(acts):
        raise InputDataError(f"{name}: {len(obs)} observations for {len(acts)} actions, expected {len(acts) + 1}")
    return (_indices(obs[: len(acts)], states, name, "observations", state_index),
            _indices(acts, actions, name, "actions", action_index))


def _starts(starts: Any, lengths: list[tuple[int, int]], horizon: int, stationary: bool) -> np.ndarray | None:
    """``(m, 2)`` start steps of the fragments, or ``None`` when every fragment is a whole episode from step 0."""
    m = len(lengths)
    if starts is not None:
        st = np.asarray(starts)
        if st.shape != (m, 2) or not np.issubdtype(st.dtype, np.integer):
            raise InputDataError(f"starts: expected integer start steps of shape ({m}, 2) (one per fragment), "
                                 f"got shape {st.shape} dtype {st.dtype}")
        st = st.astype(np.int64)
    elif all(a == horizon and b == horizon for a, b in lengths):
        return None
    elif not stationary:
        i = next(i for i, (a, b) in enumerate(lengths) if a != horizon or b != horizon)
        raise InputDataError(
            f"pair {i}: fragments of {lengths[i][0]} and {lengths[i][1]} actions are shorter than H={horizon}, and "
            "stage-indexed rewards need each fragment's start step: give starts=[(h1, h2), ...], or "
            "stationary=True when the reward does not depend on the step (fragments then start at step 0)")
    else:
        st = np.zeros((m, 2), dtype=np.int64)
    for i, ((a, b), (h1, h2)) in enumerate(zip(lengths, st.tolist())):
        if a != b:
            raise InputDataError(f"pair {i}: fragments of {a} and {b} actions; a comparison of segments needs equal "
                                 "lengths (write unequal ones with LinearFeedback.from_reward_coefficients)")
        for j, h in ((1, h1), (2, h2)):
            if h < 0 or h + a > horizon:
                raise InputDataError(f"pair {i} fragment {j}: start step {h} with {a} actions does not fit the "
                                     f"horizon H={horizon} (steps {h}..{h + a - 1})")
    return st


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
) -> TrajectoryComparisons:
    """Trajectory comparisons from imitation-style preference data: hard rows and BTL bands.

    Args:
        pairs: a ``PreferenceDataset`` (fields ``fragments1``, ``fragments2``, ``preferences``)
            or a sequence of ``(fragment1, fragment2)`` pairs with ``preferences`` given.
        preferences: probability that the first fragment is preferred, one per pair.
        horizon, states, actions: ``H, S, A`` of the reward domain.
        t: threshold of every hard comparison (``G(rej) - G(pref) <= t``).
        temperature: the BTL temperature ``beta`` of the soft labels (imitation's
            ``SyntheticGatherer(temperature=...)``).
        tolerance: the band half-width ``tau`` of the soft labels (a number, or one per pair;
            0: equalities).  See :func:`~robrel_torch.model.btl.hoeffding_tolerance` for labels
            that are frequencies.
        starts: ``(m, 2)`` start steps of the two fragments of each pair (for fragments shorter
            than ``H`` with a stage-dependent reward).
        stationary: fragments shorter than ``H`` without ``starts`` start at step 0 (right only
            when the reward does not depend on the step).
        state_index, action_index: map an observation / action to its index (default:
            integers as they are, one-hot rows by argmax).

    Returns:
        Rows in pair order: one per hard label, two per soft label (``lower`` then ``upper``,
        see :mod:`robrel_torch.model.btl`).  Segments when some fragment is shorter than ``H``
        or ``starts`` is given, else whole trajectories.
    """
    frags, prefs = _pairs_and_labels(pairs, preferences)
    tau = np.asarray(tolerance, dtype=np.float64).reshape(-1)
    if tau.size == 1:
        tau = np.full(len(frags), float(tau[0]))
    elif tau.shape != (len(frags),):
        raise InputDataError(f"tolerance: a number or one per pair ({len(frags)}), got {tau.size} values")
    read = [tuple(_fragment(f, f"pair {i} fragment {j + 1}", horizon, states, actions, state_index, action_index)
                  for j, f in enumerate(pair)) for i, pair in enumerate(frags)]
    lengths = [(len(a1), len(a2)) for (_, a1), (_, a2) in read]
    st = _starts(starts, lengths, horizon, stationary)
    hard1, hard0 = prefs >= 1 - HARD_LABEL_CUTOFF, prefs <= HARD_LABEL_CUTOFF
    soft = ~(hard1 | hard0)
    lo = hi = np.zeros(0)
    if soft.any():
        lo_t, hi_t = btl_thresholds(torch.as_tensor(prefs[soft]), temperature, torch.as_tensor(tau[soft]))
        lo, hi = lo_t.numpy(), hi_t.numpy()
    rows: list[tuple[int, int, float]] = []  # (pair, which fragment is preferred (0/1), threshold)
    k = 0
    for i in range(len(frags)):
        if soft[i]:
            rows += [(i, 0, float(lo[k])), (i, 1, float(hi[k]))]
            k += 1
        else:
            rows.append((i, 0 if hard1[i] else 1, float(t)))
    warn_equalities(int((tau[soft] == 0).sum()), "comparisons_from_imitation")
    return _stack_rows(read, st, rows, horizon)


def _stack_rows(read: list, st: np.ndarray | None, rows: list[tuple[int, int, float]], horizon: int
                ) -> TrajectoryComparisons:
    """The :class:`TrajectoryComparisons` of ``rows`` (pair, preferred fragment, threshold)."""
    W = max([max(len(a1), len(a2)) for (_, a1), (_, a2) in read], default=horizon)

    def pad(x: Tensor) -> Tensor:
        return torch.nn.functional.pad(x, (0, W - x.shape[0]))

    def side(j: int, field: int) -> Tensor:
        if not rows:
            return torch.zeros(0, W, dtype=torch.int64)
        return torch.stack([pad(read[i][(p + j) % 2][field]) for i, p, _ in rows])

    thr = torch.tensor([r[2] for r in rows], dtype=torch.float64)
    seg = {}
    if st is not None:
        seg = {"preferred_start": torch.tensor([int(st[i, p]) for i, p, _ in rows], dtype=torch.int64),
               "rejected_start": torch.tensor([int(st[i, 1 - p]) for i, p, _ in rows], dtype=torch.int64),
               "length": torch.tensor([len(read[i][0][1]) for i, _, _ in rows], dtype=torch.int64)}
    return TrajectoryComparisons(side(0, 0), side(0, 1), side(1, 0), side(1, 1), thr, **seg)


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
