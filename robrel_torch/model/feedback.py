"""Feedback on the target reward, each with a threshold ``t`` (section 3.1 and 5.1 of the paper).

Every feedback is the constraint ``g(r) <= t`` on the reward ``r (H, S, A)``:

- :class:`Demonstration` (``t``-suboptimal expert in its own MDP):
  ``J*(r; p_D, mu_D) - <d^E, r> <= t`` (:meth:`Demonstration.optimal`: ``t = 0``); a *bad*
  demonstration (:meth:`Demonstration.bad`, ``sign = -1``): ``<d^E, r> - min_pi J^pi(r) <= t``.
  Both are ``J*(sign r) - <d^E, sign r> <= t``.  Convex in ``r``.
- :class:`TrajectoryComparison`: ``G(rejected; r) - G(preferred; r) <= t`` with
  ``G(omega; r) = sum_h r_h(s_h, a_h)``.  Linear.  ``t`` may be negative (a margin).  The
  trajectories may be *segments* (``Trajectory(..., start=h)``, imitation's fragments).
- :class:`PolicyComparison`: ``alpha <d^rejected, r> - <d^preferred, r> <= t`` (``alpha = 1``: a
  hard preference; ``alpha in (0, 1)``: the paper's fractional comparison
  ``J^preferred >= alpha J^rejected``).  Linear.
- :class:`LinearFeedback`: ``<g_i, theta> <= t_i`` with coefficients ``g_i`` given directly in
  parameter space (per feature), for judgements no named type covers; ``m`` rows as one
  ``(m, k)`` tensor, so ``10^5`` rows cost ``O(m k)`` memory and one matrix product.

A trajectory is a pair of index tensors ``states (H,)`` and ``actions (H,)``, never a dense
``(H, S, A)`` vector; :class:`TrajectoryComparisons` holds ``m`` comparisons as ``(m, H)``
index tensors so that thousands of them cost ``O(m H)`` memory.

Bradley-Terry (BTL) feedback with a preference probability becomes two rows of these blocks
(:mod:`robrel_torch.model.btl`).

Constraints are labelled ``demonstration 1``, ``trajectory comparison 1``, ``policy comparison 1``
(1-based, per kind) unless given labels: :func:`feedback_label` is that one spelling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from ..errors import InputDataError
from .scalar_input import is_choice
from .mdp import PROBABILITY_TOLERANCE, TabularMDP
from .rewards import RewardSpace
from .tensor_input import as_tensor, is_real

__all__ = [
    "Trajectory",
    "TrajectoryComparison",
    "TrajectoryComparisons",
    "Demonstration",
    "PolicyComparison",
    "LinearFeedback",
    "check_threshold",
    "check_occupancy",
    "trajectory_occupancy",
    "FEEDBACK_NAMES",
    "feedback_label",
]

#: How each kind of feedback is named in default labels and messages.
FEEDBACK_NAMES = {"demonstration": "demonstration", "trajectory_comparison": "trajectory comparison",
                  "policy_comparison": "policy comparison", "linear_feedback": "linear feedback"}


def feedback_label(kind: str, index: int) -> str:
    """The default label of the constraint ``index`` (0-based) of a kind: ``feedback_label("policy_comparison", 0)``
    is ``"policy comparison 1"``."""
    if not is_choice(kind, FEEDBACK_NAMES):
        raise InputDataError(f"feedback kind must be one of {tuple(FEEDBACK_NAMES)}, got {kind!r}")
    return f"{FEEDBACK_NAMES[kind]} {int(index) + 1}"


def check_threshold(t: object, name: str) -> float:
    """A finite float threshold, else :class:`InputDataError`."""
    if isinstance(t, (bool, str, bytes)):
        raise InputDataError(f"{name}: threshold t must be a number, got {t!r}")
    try:
        value = float(t)  # type: ignore[arg-type]
    except (TypeError, ValueError, RuntimeError):
        raise InputDataError(f"{name}: threshold t must be a number, got {t!r}") from None
    if not math.isfinite(value):
        raise InputDataError(f"{name}: threshold t must be finite, got {value}")
    return value


def check_occupancy(d: object, name: str, shape: tuple[int, int, int] | None = None) -> Tensor:
    """Validate an occupancy ``(H, S, A)``: finite, non-negative, every stage sums to 1 (tolerance 1e-6)."""
    t = as_tensor(d, name)
    if not t.is_floating_point():
        t = t.to(torch.float64)
    if t.dim() != 3:
        raise InputDataError(f"{name}: expected an occupancy of shape (H, S, A), got {tuple(t.shape)}")
    if shape is not None and tuple(t.shape) != tuple(shape):
        raise InputDataError(f"{name}: expected shape {tuple(shape)}, got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        idx = tuple(int(i) for i in (~torch.isfinite(t)).nonzero()[0])
        raise InputDataError(f"{name}: non-finite value at (h, s, a)={idx}")
    if (t < 0).any():
        idx = tuple(int(i) for i in (t < 0).nonzero()[0])
        raise InputDataError(f"{name}: negative occupancy {t[idx].item():.6g} at (h, s, a)={idx}")
    mass = t.sum((-2, -1))
    bad = (mass - 1).abs() > PROBABILITY_TOLERANCE
    if bad.any():
        h = int(bad.nonzero()[0])
        raise InputDataError(f"{name}: occupancy of stage h={h} sums to {mass[h].item():.9g}, expected 1")
    return t


def _index_tensor(x: object, name: str) -> Tensor:
    t = as_tensor(x, name)
    if t.is_floating_point() or t.is_complex() or t.dtype == torch.bool:
        raise InputDataError(f"{name}: expected integer indices, got dtype {t.dtype}")
    return t.to(torch.int64)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A state-action trajectory ``(s_0, a_0, ..., s_{H-1}, a_{H-1})``, or a segment of one.

    Attributes:
        states: ``(L,)`` int64 state indices.
        actions: ``(L,)`` int64 action indices.
        start: ``None`` (default): a whole trajectory, ``L = H``, from step 0.  An integer
            ``h0 >= 0``: a *segment* (imitation's fragment) at steps ``h0 .. h0 + L - 1``
            (``h0 + L <= H``).  With stage-dependent rewards (tabular) the start step is
            needed to know which ``r_h`` the segment collects; with a stationary reward any
            start gives the same return (``start=0`` is then a fine choice).
    """

    states: Tensor
    actions: Tensor
    start: int | None = None

    def __post_init__(self) -> None:
        s = _index_tensor(self.states, "trajectory states")
        a = _index_tensor(self.actions, "trajectory actions")
        if s.dim() != 1 or a.shape != s.shape:
            raise InputDataError(
                f"trajectory: states and actions must both have shape (H,), got {tuple(s.shape)} and {tuple(a.shape)}"
            )
        if s.shape[0] == 0:
            raise InputDataError("trajectory: no step (a trajectory or segment has at least one state-action pair)")
        if self.start is not None:
            if isinstance(self.start, bool) or not isinstance(self.start, int) or self.start < 0:
                raise InputDataError(f"trajectory: start must be a step >= 0 (an integer) or None, got {self.start!r}")
        object.__setattr__(self, "states", s)
        object.__setattr__(self, "actions", a)

    @property
    def horizon(self) -> int:
        """The number of steps ``L`` (``H`` for a whole trajectory)."""
        return int(self.states.shape[0])

    @property
    def first_step(self) -> int:
        """The step of ``states[0]``: ``start``, or 0 for a whole trajectory."""
        return 0 if self.start is None else int(self.start)

    def ret(self, reward: Tensor) -> Tensor:
        """``G(omega; r) = sum_h r_h(s_h, a_h)`` (over the segment's steps) for ``reward (*B, H, S, A)`` -> ``(*B,)``."""
        h = torch.arange(self.horizon, device=reward.device) + self.first_step
        if int(h[-1]) >= reward.shape[-3]:
            raise InputDataError(f"trajectory: steps {self.first_step}..{int(h[-1])} do not fit the horizon "
                                 f"H={reward.shape[-3]}")
        return reward[..., h, self.states.to(reward.device), self.actions.to(reward.device)].sum(-1)


def trajectory_occupancy(trajectory: Trajectory, shape: tuple[int, int, int],
                         dtype: torch.dtype = torch.float64) -> Tensor:
    """The indicator occupancy ``d^omega (H, S, A)`` of a whole trajectory: ``d_h(s, a) = 1{s_h = s, a_h = a}``.

    ``G(omega; r) = <d^omega, r>``, so a :class:`PolicyComparison` of two such occupancies is a
    trajectory comparison with dense rows (the way to a fractional comparison of trajectories).
    """
    H, S, A = shape
    if trajectory.start is not None or trajectory.horizon != H:
        raise InputDataError(f"trajectory occupancy: needs a whole trajectory of H={H} steps (a segment's "
                             "indicator is no occupancy; use LinearFeedback.from_reward_coefficients)")
    s, a = trajectory.states, trajectory.actions
    if bool(((s < 0) | (s >= S)).any()) or bool(((a < 0) | (a >= A)).any()):
        raise InputDataError(f"trajectory occupancy: a state or action is out of range for (S, A)=({S}, {A})")
    d = torch.zeros(H, S, A, dtype=dtype)
    d[torch.arange(H), s, a] = 1.0
    return d


@dataclass(frozen=True, eq=False)
class TrajectoryComparison:
    """``preferred`` is at least as good as ``rejected`` up to ``t``: ``G(rejected) - G(preferred) <= t``.

    Whole trajectories, or segments (:class:`Trajectory` with a ``start``) of the same length;
    segments may start at different steps (a whole trajectory is the segment from step 0).
    """

    preferred: Trajectory
    rejected: Trajectory
    t: float = 0.0

    def __post_init__(self) -> None:
        for side in ("preferred", "rejected"):
            if not isinstance(getattr(self, side), Trajectory):
                raise InputDataError(f"trajectory comparison: {side} must be a Trajectory, "
                                     f"got {type(getattr(self, side)).__name__}")
        object.__setattr__(self, "t", check_threshold(self.t, "trajectory comparison"))
        if self.preferred.horizon != self.rejected.horizon:
            raise InputDataError(
                f"trajectory comparison: preferred and rejected trajectories have different lengths "
                f"({self.preferred.horizon} and {self.rejected.horizon}); segments of different lengths are no "
                "index rows: write the row with LinearFeedback.from_reward_coefficients")


@dataclass(frozen=True, eq=False)
class TrajectoryComparisons:
    """``m`` trajectory comparisons stored as index tensors.

    Attributes:
        preferred_states, preferred_actions, rejected_states, rejected_actions: ``(m, W)`` int64,
            ``W = H`` for whole trajectories.
        t: ``(m,)`` thresholds; constraint ``i`` is ``G(rejected_i) - G(preferred_i) <= t_i``.
        preferred_start, rejected_start: ``None`` (whole trajectories: column ``j`` is step ``j``),
            or ``(m,)`` int64 start steps of *segments*: column ``j`` of row ``i`` is step
            ``preferred_start[i] + j`` (``rejected_start[i] + j``); both or neither.
        length: ``(m,)`` int64 segment lengths ``1 <= L_i <= W`` (default ``W``; segments only):
            columns ``j >= L_i`` are unused (their indices are ignored).

    In the feasible set a segment row is laid out on ``H`` columns of flat reward indices; the
    unused columns hold the same index on both sides (``pref = rej``), so they cancel exactly
    in ``G(rejected) - G(preferred)``, in every solver.
    """

    preferred_states: Tensor
    preferred_actions: Tensor
    rejected_states: Tensor
    rejected_actions: Tensor
    t: Tensor
    preferred_start: Tensor | None = None
    rejected_start: Tensor | None = None
    length: Tensor | None = None

    def __post_init__(self) -> None:
        names = ("preferred_states", "preferred_actions", "rejected_states", "rejected_actions")
        tensors = [_index_tensor(getattr(self, n), n) for n in names]
        shape = tensors[0].shape
        if len(shape) != 2 or any(x.shape != shape for x in tensors):
            raise InputDataError(
                "trajectory comparisons: index tensors must all have shape (m, H), got "
                + ", ".join(f"{n}={tuple(x.shape)}" for n, x in zip(names, tensors))
            )
        t = as_tensor(self.t, "trajectory comparisons: t", torch.float64).reshape(-1)
        if t.shape != (shape[0],):
            raise InputDataError(f"trajectory comparisons: t must have shape ({shape[0]},), got {tuple(t.shape)}")
        if not torch.isfinite(t).all():
            i = int((~torch.isfinite(t)).nonzero()[0])
            raise InputDataError(f"trajectory comparison {i + 1}: threshold t must be finite, got {t[i].item()}")
        for n, x in zip(names, tensors):
            object.__setattr__(self, n, x)
        object.__setattr__(self, "t", t)
        self._check_segments(shape[0], shape[1])

    def _check_segments(self, m: int, W: int) -> None:
        """Validate (and store as ``(m,)`` int64) the segment starts and lengths."""
        if (self.preferred_start is None) != (self.rejected_start is None):
            raise InputDataError("trajectory comparisons: give both preferred_start and rejected_start, or neither")
        if self.preferred_start is None:
            if self.length is not None:
                raise InputDataError("trajectory comparisons: length is for segments; give their start steps too")
            return
        for name in ("preferred_start", "rejected_start", "length"):
            v = getattr(self, name)
            if v is None:
                v = torch.full((m,), W, dtype=torch.int64)
            v = _index_tensor(v, name).reshape(-1)
            if v.shape != (m,):
                raise InputDataError(f"trajectory comparisons: {name} must have shape ({m},), got {tuple(v.shape)}")
            low = 1 if name == "length" else 0
            bad = (v < low) | (v > W) if name == "length" else v < 0
            if bool(bad.any()):
                i = int(bad.nonzero()[0])
                rule = f"in 1..{W} (the index tensors' width)" if name == "length" else ">= 0"
                raise InputDataError(f"trajectory comparison {i + 1}: {name} {int(v[i])} must be {rule}")
            object.__setattr__(self, name, v)

    @property
    def is_segments(self) -> bool:
        """Whether the rows are segments with start steps (else whole trajectories)."""
        return self.preferred_start is not None

    @classmethod
    def from_list(cls, comparisons: Sequence[TrajectoryComparison], horizon: int | None = None) -> "TrajectoryComparisons":
        """Stack comparisons: whole trajectories as ``(m, H)``; when some are segments, as ``(m, W)`` with ``W``
        the longest (shorter ones padded, their ``length`` recorded; a whole trajectory, which must then have
        ``horizon`` steps, is the segment from step 0)."""
        if not comparisons:
            H = horizon or 1
            empty = torch.zeros(0, H, dtype=torch.int64)
            return cls(empty, empty, empty, empty, torch.zeros(0, dtype=torch.float64))
        t = torch.tensor([c.t for c in comparisons], dtype=torch.float64)
        if all(c.preferred.start is None and c.rejected.start is None for c in comparisons):
            lengths = {c.preferred.horizon for c in comparisons}
            if len(lengths) != 1:
                raise InputDataError(f"trajectory comparisons: trajectories of different lengths {sorted(lengths)}")
            return cls(
                torch.stack([c.preferred.states for c in comparisons]),
                torch.stack([c.preferred.actions for c in comparisons]),
                torch.stack([c.rejected.states for c in comparisons]),
                torch.stack([c.rejected.actions for c in comparisons]),
                t,
            )
        W = max(c.preferred.horizon for c in comparisons)
        whole = horizon or W
        for i, c in enumerate(comparisons):
            for name, traj in (("preferred", c.preferred), ("rejected", c.rejected)):
                if traj.start is None and traj.horizon != whole:
                    raise InputDataError(f"trajectory comparison {i + 1}: the {name} trajectory has {traj.horizon} "
                                         f"steps and no start step; a segment needs one (Trajectory(..., start=h)), "
                                         f"a whole trajectory has H={whole} steps")

        def padded(x: Tensor) -> Tensor:
            return torch.nn.functional.pad(x, (0, W - x.shape[0]))

        return cls(
            torch.stack([padded(c.preferred.states) for c in comparisons]),
            torch.stack([padded(c.preferred.actions) for c in comparisons]),
            torch.stack([padded(c.rejected.states) for c in comparisons]),
            torch.stack([padded(c.rejected.actions) for c in comparisons]),
            t,
            preferred_start=torch.tensor([c.preferred.first_step for c in comparisons], dtype=torch.int64),
            rejected_start=torch.tensor([c.rejected.first_step for c in comparisons], dtype=torch.int64),
            length=torch.tensor([c.preferred.horizon for c in comparisons], dtype=torch.int64),
        )

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def _active(self) -> Tensor:
        """``(m, W)`` bool: the columns that are steps of a segment (every column for whole trajectories)."""
        m, W = self.preferred_states.shape
        if not self.is_segments:
            return torch.ones(m, W, dtype=torch.bool)
        return torch.arange(W).unsqueeze(0) < self.length.unsqueeze(1)  # type: ignore[union-attr]

    def check_indices(self, shape: tuple[int, int, int], labels: Sequence[str] | None = None) -> None:
        """Raise :class:`InputDataError` when a trajectory's length or an index does not fit ``(H, S, A)``."""
        H, S, A = shape
        W = self.preferred_states.shape[1]
        if len(self) and not self.is_segments and W != H:
            raise InputDataError(
                f"trajectory comparisons: trajectories have {W} steps, expected H={H} "
                "(a shorter segment needs its start step: Trajectory(states, actions, start=h), or "
                "TrajectoryComparisons(..., preferred_start=, rejected_start=))"
            )
        active = self._active()

        def where(i: int) -> str:
            return labels[i] if labels is not None else f"trajectory comparison {i + 1}"

        if len(self) and self.is_segments:
            for name, start in (("preferred", self.preferred_start), ("rejected", self.rejected_start)):
                end = start + self.length  # type: ignore[operator]
                bad = end > H
                if bool(bad.any()):
                    i = int(bad.nonzero()[0])
                    raise InputDataError(f"{where(i)}: {name} segment at steps {int(start[i])}..{int(end[i]) - 1} "
                                         f"does not fit the horizon H={H}")
        for name, x, n in (
            ("preferred state", self.preferred_states, S),
            ("preferred action", self.preferred_actions, A),
            ("rejected state", self.rejected_states, S),
            ("rejected action", self.rejected_actions, A),
        ):
            bad = ((x < 0) | (x >= n)) & active
            if bad.any():
                i, h = (int(v) for v in bad.nonzero()[0])
                step = h if not self.is_segments else h + int(
                    (self.preferred_start if name.startswith("preferred") else self.rejected_start)[i])  # type: ignore[index]
                raise InputDataError(f"{where(i)}: {name} {int(x[i, h])} at step {step} is out of range 0..{n - 1}")

    def flat_indices(self, shape: tuple[int, int, int]) -> tuple[Tensor, Tensor]:
        """Indices ``(m, H)`` into a flattened reward ``(H*S*A,)``: ``(preferred, rejected)``.

        Segments: column ``j < L_i`` holds step ``start_i + j``; the other columns hold index 0 on
        both sides (they cancel exactly).
        """
        H, S, A = shape
        if not self.is_segments:
            base = torch.arange(H, dtype=torch.int64).unsqueeze(0) * (S * A)
            pref = base + self.preferred_states * A + self.preferred_actions
            rej = base + self.rejected_states * A + self.rejected_actions
            return pref, rej
        m, W = self.preferred_states.shape
        cols = torch.arange(W, dtype=torch.int64).unsqueeze(0)
        active = self._active()
        pref = (self.preferred_start.unsqueeze(1) + cols) * (S * A) + self.preferred_states * A + self.preferred_actions  # type: ignore[union-attr]
        rej = (self.rejected_start.unsqueeze(1) + cols) * (S * A) + self.rejected_states * A + self.rejected_actions  # type: ignore[union-attr]
        pref, rej = torch.where(active, pref, 0), torch.where(active, rej, 0)
        if W < H:
            pref = torch.nn.functional.pad(pref, (0, H - W))
            rej = torch.nn.functional.pad(rej, (0, H - W))
        elif W > H:  # columns >= H are unused (check_indices: start + length <= H)
            pref, rej = pref[:, :H], rej[:, :H]
        return pref, rej


@dataclass(frozen=True, eq=False)
class Demonstration:
    """A ``t``-suboptimal expert, ``J*(r; mdp) - <expert_occupancy, r> <= t``, or a bad demonstration.

    Attributes:
        mdp: the demonstration environment (its own transitions and initial law).
        expert_occupancy: ``(H, S, A)`` occupancy of the demonstrating policy in ``mdp`` (exact or empirical).
        t: suboptimality threshold (0 for an optimal expert, :meth:`optimal`).
        sign: ``+1`` (default) a ``t``-suboptimal expert; ``-1`` a *bad* demonstration (:meth:`bad`):
            ``<d^E, r> - min_pi J^pi(r) <= t``, the policy is at most ``t`` better than the worst one.
            Both read ``J*(sign r) - <d^E, sign r> <= t`` (``min_pi J^pi(r) = -J*(-r)``), which is
            how every solver evaluates them.
    """

    mdp: TabularMDP
    expert_occupancy: Tensor
    t: float = 0.0
    sign: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.mdp, TabularMDP):
            raise InputDataError(f"demonstration: mdp must be a TabularMDP, got {type(self.mdp).__name__}")
        d = check_occupancy(self.expert_occupancy, "demonstration expert occupancy", self.mdp.shape)
        object.__setattr__(self, "expert_occupancy", d.to(self.mdp.transitions.dtype))
        object.__setattr__(self, "t", check_threshold(self.t, "demonstration"))
        if not is_real(self.sign) or self.sign not in (1, -1):
            raise InputDataError(f"demonstration: sign must be +1 (an expert) or -1 (a bad demonstration), "
                                 f"got {self.sign!r}")
        object.__setattr__(self, "sign", int(self.sign))

    @classmethod
    def optimal(cls, mdp: TabularMDP, expert_occupancy: Tensor) -> "Demonstration":
        """The optimal expert (``t = 0``, the paper's table 1): ``J^E(r) = J*(r)``.

        Slater caveat: ``J*(r) - J^E(r) >= 0`` for every reward, so the constraint
        ``J*(r) - J^E(r) <= 0`` never holds strictly: a feasible set with an optimal expert has
        Slater slack 0 (the audit warns with a :class:`~robrel_torch.errors.SlaterWarning`), and
        the guarantees of PDSM (which need a strictly feasible reward) do not apply.  The exact
        LP (``method="lp"``) is unaffected.  With an empirical ``expert_occupancy`` the set may even be
        empty: a small ``t > 0`` is the robust choice.
        """
        return cls(mdp, expert_occupancy, 0.0)

    @classmethod
    def bad(cls, mdp: TabularMDP, occupancy: Tensor, t: float) -> "Demonstration":
        """A bad demonstration (appendix F.5 of the paper): ``J^pi(r) <= min_pi' J^pi'(r) + t``.

        ``occupancy (H, S, A)`` is the bad policy's; ``t = 0`` has the same Slater caveat as
        :meth:`optimal` (``J^pi(r) >= min J`` always).
        """
        return cls(mdp, occupancy, t, sign=-1)


@dataclass(frozen=True, eq=False)
class PolicyComparison:
    """``alpha J^rejected - J^preferred <= t`` with both policies given by their occupancies ``(H, S, A)``.

    ``alpha = 1`` (default) is the hard preference ``J^rejected - J^preferred <= t``; ``alpha in
    (0, 1)`` the fractional comparison ``J^preferred >= alpha J^rejected - t`` (appendix F.5),
    the row ``alpha d^rejected - d^preferred``.  For trajectories, compare their indicator
    occupancies (:func:`trajectory_occupancy`).
    """

    preferred_occupancy: Tensor
    rejected_occupancy: Tensor
    t: float = 0.0
    alpha: float = 1.0

    def __post_init__(self) -> None:
        p = check_occupancy(self.preferred_occupancy, "policy comparison preferred occupancy")
        q = check_occupancy(self.rejected_occupancy, "policy comparison rejected occupancy", tuple(p.shape))
        object.__setattr__(self, "preferred_occupancy", p)
        object.__setattr__(self, "rejected_occupancy", q)
        object.__setattr__(self, "t", check_threshold(self.t, "policy comparison"))
        try:
            if isinstance(self.alpha, (bool, str, bytes)):
                raise TypeError
            alpha = float(self.alpha)
        except (TypeError, ValueError, RuntimeError):
            raise InputDataError(f"policy comparison: alpha must be a number in (0, 1], got {self.alpha!r}") from None
        if not 0.0 < alpha <= 1.0:
            raise InputDataError(f"policy comparison: alpha must be in (0, 1], got {alpha}")
        object.__setattr__(self, "alpha", alpha)

    def row(self) -> Tensor:
        """The constraint's coefficients ``alpha d^rejected - d^preferred (H, S, A)``."""
        if self.alpha == 1.0:
            return self.rejected_occupancy - self.preferred_occupancy
        return self.alpha * self.rejected_occupancy - self.preferred_occupancy


@dataclass(frozen=True, eq=False)
class LinearFeedback:
    """``m`` linear constraints on the reward parameters: ``<coefficients_i, theta> <= t_i``.

    Attributes:
        coefficients: ``(m, k)`` finite floats, one row ``g_i`` per constraint (per feature of a
            linear reward space; per ``(h, s, a)`` of a tabular one, flattened).
        t: ``(m,)`` finite thresholds.

    Both keep their floating dtype (integers become float64); the feasible set casts them to
    the reward space's.  :meth:`from_reward_coefficients` builds rows given per ``(h, s, a)``.
    """

    coefficients: Tensor
    t: Tensor

    def __post_init__(self) -> None:
        g = as_tensor(self.coefficients, "linear feedback: coefficients")
        if not g.is_floating_point():
            if g.is_complex() or g.dtype == torch.bool:
                raise InputDataError(f"linear feedback: coefficients must be real numbers, got dtype {g.dtype}")
            g = g.to(torch.float64)
        if g.dim() != 2:
            raise InputDataError(f"linear feedback: coefficients must have shape (m, k), got {tuple(g.shape)}")
        t = as_tensor(self.t, "linear feedback: t")
        t = (t if t.is_floating_point() else t.to(torch.float64)).reshape(-1)
        if t.shape != (g.shape[0],):
            raise InputDataError(f"linear feedback: t must have shape ({g.shape[0]},), got {tuple(t.shape)}")
        # fast path: a finite sum has no inf or NaN term (one pass; isfinite(g).all() is ~15x slower on CPU
        # for 10^5 x 384); an overflowing or non-finite sum falls through to the exact check
        if not bool(torch.isfinite(g.sum())) and not bool(torch.isfinite(g).all()):
            i, j = (int(v) for v in (~torch.isfinite(g)).nonzero()[0])
            raise InputDataError(f"linear feedback {i + 1}: coefficient {j} is not finite ({g[i, j].item()})")
        if not bool(torch.isfinite(t).all()):
            i = int((~torch.isfinite(t)).nonzero()[0])
            raise InputDataError(f"linear feedback {i + 1}: threshold t must be finite, got {t[i].item()}")
        object.__setattr__(self, "coefficients", g)
        object.__setattr__(self, "t", t)

    @classmethod
    def from_reward_coefficients(cls, space: RewardSpace, coefficients: Tensor, t: Tensor) -> "LinearFeedback":
        """Rows ``<w_i, r(theta)> <= t_i`` given per ``(h, s, a)``: ``coefficients (m, H, S, A)`` pulled back to
        theta-space, ``g_i = Phi^T w_i`` (a reshape for a tabular space)."""
        w = as_tensor(coefficients, "linear feedback: reward coefficients")
        if w.dim() != 4 or tuple(w.shape[1:]) != tuple(space.shape) or w.is_complex() or w.dtype == torch.bool:
            raise InputDataError(f"linear feedback: reward coefficients must be real with shape "
                                 f"(m, {', '.join(map(str, space.shape))}), got {tuple(w.shape)} {w.dtype}")
        w = w.to(space.device, space.dtype)
        if not bool(torch.isfinite(w).all()):
            i, *hsa = (int(v) for v in (~torch.isfinite(w)).nonzero()[0])
            raise InputDataError(f"linear feedback {i + 1}: coefficient at (h, s, a)={tuple(hsa)} is not finite")
        return cls(space.pullback(w), t)

    @classmethod
    def empty(cls, k: int) -> "LinearFeedback":
        """No rows, ``(0, k)``."""
        return cls(torch.zeros(0, k, dtype=torch.float64), torch.zeros(0, dtype=torch.float64))

    def __len__(self) -> int:
        return int(self.t.shape[0])
