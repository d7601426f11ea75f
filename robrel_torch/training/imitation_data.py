"""imitation's preference data as it really comes: labels, fragments, terminal flags and short episodes.

:func:`feedback_from_imitation` reads a ``PreferenceDataset`` (or ``(fragment1, fragment2)`` pairs
with labels) into constraint rows over ``(H, S, A)`` rewards and says what it read
(:class:`FragmentSummary`).  Nothing here imports ``imitation``: its objects are read by their
fields (``obs``, ``acts``, ``terminal``, ``infos``; ``fragments1``, ``fragments2``, ``preferences``).

**Labels.**  A label is imitation's probability ``q`` that the *first* fragment is preferred.

- ``q >= 1 - HARD_LABEL_CUTOFF`` (``q <= HARD_LABEL_CUTOFF``): a hard preference for the first
  (second) fragment, one row ``G(rejected) - G(preferred) <= t``;  the cut-off is symmetric, so a
  tiny temperature's ``1.0`` and its mirror ``1.9e-22`` are both hard.
- ``q == 0.5``: a tie, the two-sided band ``|G1 - G2| <= tolerance`` (an equality at tolerance 0);
  ``SyntheticGatherer(temperature=0)`` labels equal returns so (pass ``temperature=0``: its labels
  are then 0, 0.5 and 1 only).
- anything strictly between: a Bradley-Terry band ``|G1 - G2 - temperature * logit(q)| <= tolerance``
  (:mod:`robrel_torch.model.btl`).

Sampled labels (``SyntheticGatherer(sample=True)``, imitation's default) are hard labels drawn at
random: they can be wrong and contradict each other (:mod:`robrel_torch.training.sampled_labels`).

**Fragments.**  A fragment has ``T + 1`` observations and ``T`` actions; its return is the sum of
``r_h(s, a)`` over its steps.  A fragment of all ``H`` steps is a trajectory from step 0; a shorter
one is a *segment* and needs its start step with a stage-indexed reward: give ``starts=``, or the
``trajectories=`` the fragmenter cut it from (imitation's fragments are slices of them; the start is
recovered exactly from the shared memory, else by matching the content, unambiguously), or, for a
reward that does not depend on the step, ``stationary=True`` (then any fragment of any length is a
comparison of its ``(s, a)`` sums, placed at step 0).  Two fragments of equal length are an index
row (:class:`~robrel_torch.model.feedback.TrajectoryComparisons`); of different lengths, a linear
row of per-``(h, s, a)`` coefficients (:class:`~robrel_torch.model.feedback.LinearFeedback`).
Nothing is dropped: a fragment that fits no row is an error naming it.

**Terminal flags and short episodes.**  imitation sets ``terminal`` on a fragment that ends its
episode, for a ``TimeLimit`` truncation too (its last ``info`` then says
``"TimeLimit.truncated": True``).  A return is the sum over the steps the fragment has, so the flag
changes no row; it matters to reward networks with a ``done`` input
(:mod:`robrel_torch.training.reward_nets`), and it is counted (terminal, of which truncated).
Episodes shorter than the fragment length never reach the dataset (imitation's ``RandomFragmenter``
discards them with a log line): given ``trajectories=``, they are counted and a
:class:`~robrel_torch.errors.DataWarning` says how many, as are episodes shorter than ``H``.

**Next-state rewards.**  Labels computed from realised rewards ``r(s, a, s')`` speak of those; the
``(H, S, A)`` reward of the audit is the expectation ``sum_s' p(s' | s, a) r(s, a, s')``, which need
not satisfy them (a comparison can hold for the realised returns and fail for the expected ones):
read such labels with a threshold ``t > 0`` or as bands with a tolerance.
"""

from __future__ import annotations

import bisect
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import DataWarning, InputDataError
from ..model.btl import band_labels, btl_thresholds, warn_equalities
from ..model.feasible_set import FeasibleSet
from ..model.feedback import LinearFeedback, TrajectoryComparisons, check_threshold
from ..model.rewards import RewardSpace
from ..model.scalar_input import check_flag, check_real, check_shape
from .observations import ObservationEncoding, default_encoding

__all__ = ["HARD_LABEL_CUTOFF", "LABEL_KINDS", "FragmentSummary", "ImitationFeedback", "feedback_from_imitation",
           "fragment_starts", "label_kinds"]

#: A label ``q >= 1 - HARD_LABEL_CUTOFF`` is a hard preference for the first fragment, ``q <= HARD_LABEL_CUTOFF``
#: one for the second (``logit`` beyond ``+-27.6`` says "certain"; float32 rounds ``1 - 1e-12`` to 1 anyway).
HARD_LABEL_CUTOFF = 1e-12
#: What a label is: a hard preference, a tie (exactly 0.5) or a soft (BTL) label.
LABEL_KINDS = ("hard", "tie", "soft")


@dataclass(frozen=True)
class FragmentSummary:
    """What :func:`feedback_from_imitation` read; counts of pairs and fragments (two per pair).

    Attributes:
        pairs: labelled pairs.
        hard, ties, soft: pairs by label kind (:data:`LABEL_KINDS`).
        lengths: ``((T, fragments of T actions), ...)`` by length.
        segments: fragments shorter than ``H``.
        placement: how segments got their start step: ``"none"`` (all whole trajectories),
            ``"starts"``, ``"trajectories"`` (recovered) or ``"stationary"`` (step 0).
        unequal_pairs: pairs whose fragments differ in length (linear rows).
        terminal: fragments flagged ``terminal`` (they end their episode).
        truncated: of those, the ones whose last ``info`` says ``"TimeLimit.truncated"``.
        episodes, short_episodes, too_short: with ``trajectories=``: the episodes, those shorter
            than ``H``, and those shorter than the shortest fragment (a fragmenter cannot cut a
            fragment from them: no label speaks of them); else ``None``.
    """

    pairs: int
    hard: int
    ties: int
    soft: int
    lengths: tuple[tuple[int, int], ...]
    segments: int
    placement: str
    unequal_pairs: int
    terminal: int
    truncated: int
    episodes: int | None = None
    short_episodes: int | None = None
    too_short: int | None = None

    def __str__(self) -> str:
        lens = ", ".join(f"{n} of {T}" for T, n in self.lengths)
        out = [f"{self.pairs} pairs: {self.hard} hard, {self.ties} ties, {self.soft} soft labels",
               (f"{2 * self.pairs} fragments ({lens} actions): {self.segments} segments (start steps: "
               f"{self.placement}), {self.unequal_pairs} pairs of unequal lengths (linear rows)"),
               f"{self.terminal} fragments end their episode (terminal), {self.truncated} of them by a TimeLimit"]
        if self.episodes is not None:
            out.append(f"{self.episodes} episodes: {self.short_episodes} shorter than H, {self.too_short} shorter "
                       "than the fragments (a fragmenter discards them: no label speaks of them)")
        return "\n".join(out)


@dataclass(frozen=True, eq=False)
class ImitationFeedback:
    """Constraint rows read from imitation's preference data (:func:`feedback_from_imitation`).

    Attributes:
        comparisons: index rows of equal-length fragments, ``(mT, W)``.
        linear_coefficients: ``(mL, H, S, A)`` float64 rows of unequal-length fragments,
            ``<w_i, r> <= linear_t[i]`` with ``w_i`` = indicator counts of the rejected fragment minus
            the preferred one's.
        linear_t: ``(mL,)`` float64 thresholds.
        pairs: ``(mT + mL,)`` int64, the pair (dataset index) of every row, in stacking order
            (index rows, then linear rows).
        hard: ``(mT + mL,)`` bool, the rows of hard labels.
        labels: ``mT + mL`` row labels (``"pair 7"``, ``"pair 9 (BTL lower)"``...).
        summary: what was read.
    """

    comparisons: TrajectoryComparisons
    linear_coefficients: Tensor
    linear_t: Tensor
    pairs: Tensor
    hard: Tensor
    labels: tuple[str, ...]
    summary: FragmentSummary

    def __len__(self) -> int:
        return int(self.pairs.shape[0])

    def feasible_set(self, space: RewardSpace) -> FeasibleSet:
        """The feasible set of these rows over ``space`` (of shape ``(H, S, A)``), labelled by pair."""
        shape = tuple(self.linear_coefficients.shape[1:])
        if tuple(space.shape) != shape:
            raise InputDataError(f"feasible_set: the reward space has shape {tuple(space.shape)}, the rows {shape}")
        lf = None
        if self.linear_t.shape[0]:
            lf = LinearFeedback.from_reward_coefficients(space, self.linear_coefficients, self.linear_t)
        return FeasibleSet(space, (), self.comparisons, labels=self.labels, linear_feedback=lf)


# ---------------------------------------------------------------------------------------- labels
def _pairs_and_labels(pairs: Any, preferences: Any) -> tuple[list, np.ndarray]:
    """``[(fragment1, fragment2), ...]`` and the labels ``q (m,)`` float64, checked to be probabilities."""
    if hasattr(pairs, "fragments1") and hasattr(pairs, "fragments2"):
        frags = list(zip(pairs.fragments1, pairs.fragments2))
        if preferences is None:
            preferences = pairs.preferences
    elif isinstance(pairs, Sequence) and not isinstance(pairs, (str, bytes)):
        frags = []
        for i, p in enumerate(pairs):
            if not isinstance(p, Sequence) or isinstance(p, (str, bytes)):
                raise InputDataError(f"pair {i}: expected two fragments, got {type(p).__name__}")
            frags.append(tuple(p))
    else:
        raise InputDataError(f"pairs: expected a PreferenceDataset or a list of (fragment1, fragment2) pairs, got "
                             f"{type(pairs).__name__}")
    if preferences is None:
        raise InputDataError("preferences: give one probability per pair (or a PreferenceDataset)")
    prefs = _floats(preferences, "preferences")
    if len(prefs) != len(frags):
        raise InputDataError(f"preferences: {len(prefs)} values for {len(frags)} pairs")
    for i, p in enumerate(frags):
        if len(p) != 2:
            raise InputDataError(f"pair {i}: expected two fragments, got {len(p)}")
    bad = ~(np.isfinite(prefs) & (prefs >= 0) & (prefs <= 1))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputDataError(f"pair {i}: preference {prefs[i]} is not a probability")
    return frags, prefs


def label_kinds(preferences: np.ndarray, temperature: float) -> np.ndarray:
    """``(m,)`` the kind of each label: 0 hard for the first fragment, 1 hard for the second, 2 tie, 3 soft.

    Raises:
        InputDataError: ``temperature == 0`` with a soft label (imitation's ``temperature=0`` gives 0, 0.5, 1),
            or a negative temperature.
    """
    q = np.asarray(preferences, dtype=np.float64)
    kind = np.full(q.shape, 3, dtype=np.int64)
    kind[q >= 1 - HARD_LABEL_CUTOFF] = 0
    kind[q <= HARD_LABEL_CUTOFF] = 1
    kind[q == 0.5] = 2
    if not (np.isfinite(temperature) and temperature >= 0):
        raise InputDataError(f"temperature must be a finite number >= 0, got {temperature}")
    if temperature == 0 and (kind == 3).any():
        i = int(np.flatnonzero(kind == 3)[0])
        raise InputDataError(f"pair {i}: label {q[i]} with temperature 0 (imitation's SyntheticGatherer("
                             "temperature=0) gives labels 0, 0.5 and 1 only); give the BTL temperature")
    return kind


def _floats(values: Any, name: str) -> np.ndarray:
    """``values`` as a flat float64 array, or an :class:`InputDataError` naming ``name``."""
    if isinstance(values, (str, bytes, dict, bool)):
        raise InputDataError(f"{name}: expected numbers, got {type(values).__name__}")
    try:
        return np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputDataError(f"{name}: expected numbers ({str(exc).splitlines()[0]})") from None


def _tolerances(tolerance: Any, m: int) -> np.ndarray:
    tau = _floats(tolerance, "tolerance")
    if not (np.isfinite(tau).all() and (tau >= 0).all()):
        raise InputDataError("tolerance must be a finite number >= 0 (each of them, one per pair)")
    if tau.size == 1:
        tau = np.full(m, float(tau[0]))
    elif tau.shape != (m,):
        raise InputDataError(f"tolerance: a number or one per pair ({m}), got {tau.size} values")
    return tau


def _label_rows(kind: np.ndarray, prefs: np.ndarray, temperature: float, tau: np.ndarray, t: float
                ) -> list[tuple[int, int, float, str, bool]]:
    """``(pair, preferred fragment 0/1, threshold, label, hard)`` of every row, in pair order."""
    band = kind >= 2
    lo = hi = np.zeros(0)
    if band.any():
        beta = temperature if temperature > 0 else 1.0  # a tie's offset beta * logit(0.5) is 0 for any beta
        lo_t, hi_t = btl_thresholds(torch.as_tensor(prefs[band]), beta, torch.as_tensor(tau[band]))
        lo, hi = lo_t.numpy(), hi_t.numpy()
    rows: list[tuple[int, int, float, str, bool]] = []
    k = 0
    for i in range(len(prefs)):
        if band[i]:
            low, up = band_labels(f"pair {i}")
            rows += [(i, 0, float(lo[k]), low, False), (i, 1, float(hi[k]), up, False)]
            k += 1
        else:
            rows.append((i, int(kind[i]), float(t), f"pair {i}", True))
    return rows


# ---------------------------------------------------------------------------------------- fragments
def _fragment_arrays(frags: list, horizon: int, stationary: bool) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(obs[:T + 1], acts)`` of every fragment, pair-major, with their lengths checked."""
    out = []
    for i, pair in enumerate(frags):
        for j, f in enumerate(pair):
            where = f"pair {i} fragment {j + 1}"
            if not (hasattr(f, "obs") and hasattr(f, "acts")):
                raise InputDataError(f"{where}: expected a fragment with obs and acts (imitation's TrajectoryWithRew)")
            acts, obs = np.asarray(f.acts), np.asarray(f.obs)
            T = len(acts)
            if T < 1 or (T > horizon and not stationary):
                raise InputDataError(f"{where}: {T} actions, expected 1..H={horizon} (a whole episode or a shorter "
                                     "fragment; longer ones only with stationary=True)")
            if len(obs) < T:
                raise InputDataError(f"{where}: {len(obs)} observations for {T} actions, expected {T + 1}")
            out.append((obs[: T + 1] if len(obs) > T else obs[:T], acts))
    return out


def _read_indices(arrays: list[tuple[np.ndarray, np.ndarray]], encoding: ObservationEncoding | None, states: int,
                  actions: int, action_index: Callable[[Any], int] | None) -> list[tuple[Tensor, Tensor]]:
    """``(states (T,), actions (T,))`` int64 of every fragment: all observations encoded at once, checked."""
    if not arrays:
        return []
    lengths = [len(a) for _, a in arrays]
    obs_n = [len(o) for o, _ in arrays]
    shapes = {o.shape[1:] for o, _ in arrays}
    if len(shapes) != 1:
        raise InputDataError(f"observations of different shapes {sorted(shapes)} across fragments")
    all_obs = np.concatenate([o for o, _ in arrays])
    enc = encoding if encoding is not None else default_encoding(all_obs, states)
    if enc.n_states != states:
        raise InputDataError(f"observations: the encoding has n_states={enc.n_states}, the reward domain S={states}")
    offsets = np.cumsum([0] + obs_n)
    frag_of = np.repeat(np.arange(len(arrays)), obs_n)

    def where(k: int) -> str:
        f = int(frag_of[k])
        return f"pair {f // 2} fragment {f % 2 + 1} step {k - int(offsets[f])}"

    s_all = enc.states(all_obs, where)
    act_enc = (ObservationEncoding.from_function(action_index, actions) if action_index is not None
               else default_encoding(np.concatenate([a for _, a in arrays]), actions))
    a_off = np.cumsum([0] + lengths)

    def where_a(k: int) -> str:
        f = int(np.searchsorted(a_off, k, side="right") - 1)
        return f"pair {f // 2} fragment {f % 2 + 1} action {k - int(a_off[f])}"

    a_all = act_enc.states(np.concatenate([a for _, a in arrays]), where_a)
    return [(s_all[int(offsets[f]):int(offsets[f]) + lengths[f]], a_all[int(a_off[f]):int(a_off[f + 1])])
            for f in range(len(arrays))]


def _data_pointer(a: np.ndarray) -> int:
    return int(a.__array_interface__["data"][0])


def fragment_starts(fragments: Sequence[Any], trajectories: Sequence[Any]) -> np.ndarray:
    """``(n, 2)`` int64: for each fragment, the episode it was cut from and its start step there.

    imitation's fragmenters slice the trajectories (``obs[start:end + 1]``, ``acts[start:end]``), so a
    fragment's ``acts`` share memory with its episode's: the offset is exact.  A fragment that is a
    copy is matched by content (observations and actions); every match must give the same start step.

    Raises:
        InputDataError: a fragment found in no trajectory, or at different start steps.
    """
    spans = []
    for e, tr in enumerate(trajectories):
        acts = np.asarray(tr.acts)
        if acts.ndim >= 1 and len(acts):
            p = _data_pointer(acts)
            spans.append((p, p + acts.strides[0] * len(acts), e))
    spans.sort()
    starts_at = [s[0] for s in spans]
    out = np.empty((len(fragments), 2), dtype=np.int64)
    for k, f in enumerate(fragments):
        found = _by_memory(f, trajectories, spans, starts_at)
        out[k] = found if found is not None else _by_content(f, trajectories, k)
    return out


def _by_memory(f: Any, trajectories: Sequence[Any], spans: list, starts_at: list) -> tuple[int, int] | None:
    acts = np.asarray(f.acts)
    if not len(acts):
        return None
    p = _data_pointer(acts)
    j = bisect.bisect_right(starts_at, p) - 1
    if j < 0 or p >= spans[j][1]:
        return None
    e = spans[j][2]
    tr_acts = np.asarray(trajectories[e].acts)
    off, rem = divmod(p - spans[j][0], tr_acts.strides[0])
    if rem or acts.strides[:1] != tr_acts.strides[:1] or off + len(acts) > len(tr_acts):
        return None
    if not (np.array_equal(tr_acts[off:off + len(acts)], acts)
            and np.array_equal(np.asarray(trajectories[e].obs)[off:off + len(acts) + 1], np.asarray(f.obs))):
        return None
    return e, int(off)


def _by_content(f: Any, trajectories: Sequence[Any], k: int) -> tuple[int, int]:
    acts, obs = np.asarray(f.acts), np.asarray(f.obs)
    T = len(acts)
    hits = []
    for e, tr in enumerate(trajectories):
        ta, to = np.asarray(tr.acts), np.asarray(tr.obs)
        if len(ta) < T or ta.shape[1:] != acts.shape[1:] or to.shape[1:] != obs.shape[1:]:
            continue
        win = np.lib.stride_tricks.sliding_window_view(ta, T, axis=0)  # (n - T + 1, *act_shape, T)
        same = (win == np.moveaxis(acts, 0, -1)).reshape(len(win), -1).all(1)
        for h in np.flatnonzero(same).tolist():
            if np.array_equal(to[h:h + len(obs)], obs):
                hits.append((e, h))
    steps = sorted({h for _, h in hits})
    if not steps:
        raise InputDataError(f"fragment {k} (pair {k // 2} fragment {k % 2 + 1}): not found in the given trajectories")
    if len(steps) > 1:
        raise InputDataError(f"fragment {k} (pair {k // 2} fragment {k % 2 + 1}): found at start steps "
                             f"{steps[:6]} of the trajectories, so its start step is ambiguous; give starts=")
    return hits[0]


def _placement(lengths: list[tuple[int, int]], horizon: int, starts: Any, trajectories: Any, frags: list,
               stationary: bool) -> tuple[np.ndarray | None, str]:
    """``(m, 2)`` start steps of the fragments (``None``: whole trajectories from step 0), and how they were found."""
    m = len(lengths)
    if starts is not None:
        if isinstance(starts, (str, bytes, dict)):
            raise InputDataError(f"starts: expected integer start steps of shape ({m}, 2), got {type(starts).__name__}")
        try:
            st = np.asarray(starts)
        except ValueError:
            raise InputDataError(f"starts: expected integer start steps of shape ({m}, 2) (a ragged list?)") from None
        if st.shape != (m, 2) or not np.issubdtype(st.dtype, np.integer):
            raise InputDataError(f"starts: expected integer start steps of shape ({m}, 2) (one per fragment), "
                                 f"got shape {st.shape} dtype {st.dtype}")
        st, how = st.astype(np.int64), "starts"
    elif trajectories is not None and not stationary:
        flat = [f for pair in frags for f in pair]
        st, how = fragment_starts(flat, trajectories)[:, 1].reshape(m, 2), "trajectories"
    elif all(a == horizon and b == horizon for a, b in lengths):
        return None, "none"
    elif not stationary:
        i = next(i for i, (a, b) in enumerate(lengths) if a != horizon or b != horizon)
        raise InputDataError(
            f"pair {i}: fragments of {lengths[i][0]} and {lengths[i][1]} actions are shorter than H={horizon}, and "
            "stage-indexed rewards need each fragment's start step: give starts=[(h1, h2), ...], the trajectories= "
            "the fragments were cut from, or stationary=True when the reward does not depend on the step "
            "(fragments then start at step 0)")
    else:
        return np.zeros((m, 2), dtype=np.int64), "stationary"
    for i, ((a, b), (h1, h2)) in enumerate(zip(lengths, st.tolist())):
        for j, (h, T) in ((1, (h1, a)), (2, (h2, b))):
            if h < 0 or h + T > horizon:
                raise InputDataError(f"pair {i} fragment {j}: start step {h} with {T} actions does not fit the "
                                     f"horizon H={horizon} (steps {h}..{h + T - 1})")
    return st, how


def _terminal_counts(frags: list) -> tuple[int, int]:
    """Fragments flagged ``terminal``, and those of them whose last info says ``TimeLimit.truncated``."""
    terminal = truncated = 0
    for pair in frags:
        for f in pair:
            if bool(getattr(f, "terminal", False)):
                terminal += 1
                infos = getattr(f, "infos", None)
                last = infos[-1] if infos is not None and len(infos) else None
                if isinstance(last, dict) and bool(last.get("TimeLimit.truncated", False)):
                    truncated += 1
    return terminal, truncated


# ---------------------------------------------------------------------------------------- rows
def _index_rows(read: list, st: np.ndarray | None, rows: list, horizon: int) -> TrajectoryComparisons:
    """The :class:`TrajectoryComparisons` of equal-length ``rows`` (pair, preferred fragment, threshold, ...)."""
    W = max([len(read[2 * i][1]) for i, *_ in rows], default=horizon)

    def pad(x: Tensor) -> Tensor:
        return torch.nn.functional.pad(x, (0, W - x.shape[0]))

    def side(j: int, field: int) -> Tensor:
        if not rows:
            return torch.zeros(0, W, dtype=torch.int64)
        return torch.stack([pad(read[2 * i + (p + j) % 2][field]) for i, p, *_ in rows])

    thr = torch.tensor([r[2] for r in rows], dtype=torch.float64)
    seg = {}
    if st is not None:
        seg = {"preferred_start": torch.tensor([int(st[i, p]) for i, p, *_ in rows], dtype=torch.int64),
               "rejected_start": torch.tensor([int(st[i, 1 - p]) for i, p, *_ in rows], dtype=torch.int64),
               "length": torch.tensor([len(read[2 * i][1]) for i, *_ in rows], dtype=torch.int64)}
    return TrajectoryComparisons(side(0, 0), side(0, 1), side(1, 0), side(1, 1), thr, **seg)


def _linear_rows(read: list, st: np.ndarray | None, rows: list, shape: tuple[int, int, int]) -> tuple[Tensor, Tensor]:
    """``(coefficients (mL, H, S, A), t (mL,))`` of ``rows``: counts of the rejected fragment minus the preferred
    one's at their steps (``st``), or all at step 0 when ``st`` is ``None`` (a stationary reward)."""
    H, S, A = shape
    w = torch.zeros(len(rows), H * S * A, dtype=torch.float64)
    for k, (i, p, *_) in enumerate(rows):
        for sign, j in ((1.0, 1 - p), (-1.0, p)):
            s, a = read[2 * i + j]
            h = torch.zeros_like(s) if st is None else torch.arange(len(s)) + int(st[i, j])
            w[k].index_add_(0, (h * S + s) * A + a, torch.full((len(s),), sign, dtype=torch.float64))
    return w.reshape(len(rows), H, S, A), torch.tensor([r[2] for r in rows], dtype=torch.float64)


def _episode_counts(trajectories: Any, horizon: int, shortest: int) -> tuple[int | None, int | None, int | None]:
    if trajectories is None:
        return None, None, None
    lens = np.array([len(np.asarray(tr.acts)) for tr in trajectories], dtype=np.int64)
    too_short = int((lens < shortest).sum())
    if too_short:
        warnings.warn(f"{too_short} of {len(lens)} episodes are shorter than the fragments ({shortest} actions): "
                      "imitation's RandomFragmenter discards them, so no label speaks of them", DataWarning,
                      stacklevel=3)
    return len(lens), int((lens < horizon).sum()), too_short


def feedback_from_imitation(
    pairs: Any,
    preferences: Sequence[float] | np.ndarray | None = None,
    *,
    horizon: int,
    states: int,
    actions: int,
    observations: ObservationEncoding | None = None,
    t: float = 0.0,
    temperature: float = 1.0,
    tolerance: float | Sequence[float] | np.ndarray = 0.0,
    starts: Sequence[tuple[int, int]] | np.ndarray | None = None,
    trajectories: Sequence[Any] | None = None,
    stationary: bool = False,
    action_index: Callable[[Any], int] | None = None,
) -> ImitationFeedback:
    """Constraint rows of imitation's preference data (module docstring), with a summary of what was read.

    Args:
        pairs: a ``PreferenceDataset`` (``fragments1``, ``fragments2``, ``preferences``) or a sequence of
            ``(fragment1, fragment2)`` pairs with ``preferences`` given.  Pair ``i`` is ``dataset[i]``.
        preferences: probability ``q`` that the first fragment is preferred, one per pair.
        horizon, states, actions: ``H, S, A`` of the reward domain.
        observations: how observations name states (:class:`ObservationEncoding`); default: integers,
            or one-hot rows (checked).
        t: threshold of every hard row (``G(rej) - G(pref) <= t``).
        temperature: the BTL temperature of the soft labels (imitation's ``SyntheticGatherer(temperature=)``;
            0: ties only).
        tolerance: band half-width of soft labels and ties (a number, or one per pair; 0: equalities).
        starts: ``(m, 2)`` start steps of the two fragments of each pair.
        trajectories: the episodes the fragments were cut from (recovers the start steps; counts short episodes).
        stationary: the reward does not depend on the step: fragments without ``starts`` start at step 0
            (any length; the episodes are only counted).
        action_index: map an action to its index (default: integers, or one-hot rows).

    Returns:
        :class:`ImitationFeedback`: rows in pair order, one per hard label, two per tie or soft label
        (``lower`` then ``upper``); equal lengths as index rows, unequal ones as linear rows.

    Raises:
        InputDataError: a label that is no probability, a fragment or observation that fits nothing (the
            message names the pair, fragment and step), missing start steps.
    """
    horizon, states, actions = check_shape((horizon, states, actions), "(horizon, states, actions)")
    t = check_threshold(t, "t")
    temperature = check_real(temperature, "temperature", low_open=False)
    check_flag(stationary, "stationary")
    if trajectories is not None and not isinstance(trajectories, Sequence):
        raise InputDataError(f"trajectories: expected a list of episodes, got {type(trajectories).__name__}")
    frags, prefs = _pairs_and_labels(pairs, preferences)
    kind = label_kinds(prefs, temperature)
    tau = _tolerances(tolerance, len(frags))
    read = _read_indices(_fragment_arrays(frags, horizon, stationary), observations, states, actions, action_index)
    lengths = [(len(read[2 * i][1]), len(read[2 * i + 1][1])) for i in range(len(frags))]
    st, how = _placement(lengths, horizon, starts, trajectories, frags, stationary)
    rows = _label_rows(kind, prefs, float(temperature), tau, float(t))
    fits = [lengths[r[0]][0] == lengths[r[0]][1] <= horizon for r in rows]  # else a linear row
    index = [r for r, f in zip(rows, fits) if f]
    linear = [r for r, f in zip(rows, fits) if not f]
    tc = _index_rows(read, st, index, horizon)
    w, lt = _linear_rows(read, None if how == "stationary" else st, linear, (horizon, states, actions))
    warn_equalities(int((tau[kind >= 2] == 0).sum()), "feedback_from_imitation")
    all_rows = index + linear
    flat_lengths = [T for pair in lengths for T in pair]
    terminal, truncated = _terminal_counts(frags)
    summary = FragmentSummary(
        pairs=len(frags), hard=int((kind <= 1).sum()), ties=int((kind == 2).sum()), soft=int((kind == 3).sum()),
        lengths=tuple((int(T), int(n)) for T, n in zip(*np.unique(np.array(flat_lengths, dtype=np.int64),
                                                                    return_counts=True))),
        segments=sum(T < horizon for T in flat_lengths), placement=how,
        unequal_pairs=sum(a != b for a, b in lengths), terminal=terminal, truncated=truncated,
        **dict(zip(("episodes", "short_episodes", "too_short"),
                   _episode_counts(trajectories, horizon, min(flat_lengths, default=1)))))
    return ImitationFeedback(
        comparisons=tc, linear_coefficients=w, linear_t=lt,
        pairs=torch.tensor([r[0] for r in all_rows], dtype=torch.int64),
        hard=torch.tensor([r[4] for r in all_rows], dtype=torch.bool),
        labels=tuple(r[3] for r in all_rows), summary=summary)
