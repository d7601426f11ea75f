"""Feedback on the target reward, each with a threshold ``t`` (section 3.1 and 5.1 of the paper).

Every feedback is the constraint ``g(r) <= t`` on the reward ``r (H, S, A)``:

- :class:`Demonstration` (``t``-suboptimal expert in its own MDP):
  ``J*(r; p_D, mu_D) - <d^E, r> <= t`` (``t = 0``: optimal expert).  Convex in ``r``.
- :class:`TrajectoryComparison`: ``G(rejected; r) - G(preferred; r) <= t`` with
  ``G(omega; r) = sum_h r_h(s_h, a_h)``.  Linear.  ``t`` may be negative (a margin).
- :class:`PolicyComparison`: ``<d^rejected - d^preferred, r> <= t``.  Linear.
- :class:`LinearFeedback`: ``<g_i, theta> <= t_i`` with coefficients ``g_i`` given directly in
  parameter space (per feature), for judgements no named type covers; ``m`` rows as one
  ``(m, k)`` tensor, so ``10^5`` rows cost ``O(m k)`` memory and one matrix product.

A trajectory is a pair of index tensors ``states (H,)`` and ``actions (H,)``, never a dense
``(H, S, A)`` vector; :class:`TrajectoryComparisons` holds ``m`` comparisons as ``(m, H)``
index tensors so that thousands of them cost ``O(m H)`` memory.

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
from .mdp import PROBABILITY_TOLERANCE, TabularMDP
from .rewards import RewardSpace

__all__ = [
    "Trajectory",
    "TrajectoryComparison",
    "TrajectoryComparisons",
    "Demonstration",
    "PolicyComparison",
    "LinearFeedback",
    "check_threshold",
    "check_occupancy",
    "FEEDBACK_NAMES",
    "feedback_label",
]

#: How each kind of feedback is named in default labels and messages.
FEEDBACK_NAMES = {"demonstration": "demonstration", "trajectory_comparison": "trajectory comparison",
                  "policy_comparison": "policy comparison"}


def feedback_label(kind: str, index: int) -> str:
    """The default label of the constraint ``index`` (0-based) of a kind: ``feedback_label("policy_comparison", 0)``
    is ``"policy comparison 1"``."""
    if kind not in FEEDBACK_NAMES:
        raise InputDataError(f"feedback kind must be one of {tuple(FEEDBACK_NAMES)}, got {kind!r}")
    return f"{FEEDBACK_NAMES[kind]} {int(index) + 1}"


def check_threshold(t: object, name: str) -> float:
    """A finite float threshold, else :class:`InputDataError`."""
    try:
        value = float(t)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputDataError(f"{name}: threshold t must be a number, got {t!r}") from None
    if not math.isfinite(value):
        raise InputDataError(f"{name}: threshold t must be finite, got {value}")
    return value


def check_occupancy(d: object, name: str, shape: tuple[int, int, int] | None = None) -> Tensor:
    """Validate an occupancy ``(H, S, A)``: finite, non-negative, every stage sums to 1 (tolerance 1e-6)."""
    t = torch.as_tensor(d)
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
    t = torch.as_tensor(x)
    if t.is_floating_point() or t.is_complex() or t.dtype == torch.bool:
        raise InputDataError(f"{name}: expected integer indices, got dtype {t.dtype}")
    return t.to(torch.int64)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A state-action trajectory ``(s_0, a_0, ..., s_{H-1}, a_{H-1})``.

    Attributes:
        states: ``(H,)`` int64 state indices.
        actions: ``(H,)`` int64 action indices.
    """

    states: Tensor
    actions: Tensor

    def __post_init__(self) -> None:
        s = _index_tensor(self.states, "trajectory states")
        a = _index_tensor(self.actions, "trajectory actions")
        if s.dim() != 1 or a.shape != s.shape:
            raise InputDataError(
                f"trajectory: states and actions must both have shape (H,), got {tuple(s.shape)} and {tuple(a.shape)}"
            )
        object.__setattr__(self, "states", s)
        object.__setattr__(self, "actions", a)

    @property
    def horizon(self) -> int:
        return int(self.states.shape[0])

    def ret(self, reward: Tensor) -> Tensor:
        """``G(omega; r) = sum_h r_h(s_h, a_h)`` for ``reward (*B, H, S, A)`` -> ``(*B,)``."""
        h = torch.arange(self.horizon, device=reward.device)
        return reward[..., h, self.states.to(reward.device), self.actions.to(reward.device)].sum(-1)


@dataclass(frozen=True, eq=False)
class TrajectoryComparison:
    """``preferred`` is at least as good as ``rejected`` up to ``t``: ``G(rejected) - G(preferred) <= t``."""

    preferred: Trajectory
    rejected: Trajectory
    t: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", check_threshold(self.t, "trajectory comparison"))
        if self.preferred.horizon != self.rejected.horizon:
            raise InputDataError("trajectory comparison: preferred and rejected trajectories have different lengths")


@dataclass(frozen=True, eq=False)
class TrajectoryComparisons:
    """``m`` trajectory comparisons stored as index tensors.

    Attributes:
        preferred_states, preferred_actions, rejected_states, rejected_actions: ``(m, H)`` int64.
        t: ``(m,)`` thresholds; constraint ``i`` is ``G(rejected_i) - G(preferred_i) <= t_i``.
    """

    preferred_states: Tensor
    preferred_actions: Tensor
    rejected_states: Tensor
    rejected_actions: Tensor
    t: Tensor

    def __post_init__(self) -> None:
        names = ("preferred_states", "preferred_actions", "rejected_states", "rejected_actions")
        tensors = [_index_tensor(getattr(self, n), n) for n in names]
        shape = tensors[0].shape
        if len(shape) != 2 or any(x.shape != shape for x in tensors):
            raise InputDataError(
                "trajectory comparisons: index tensors must all have shape (m, H), got "
                + ", ".join(f"{n}={tuple(x.shape)}" for n, x in zip(names, tensors))
            )
        t = torch.as_tensor(self.t, dtype=torch.float64).reshape(-1)
        if t.shape != (shape[0],):
            raise InputDataError(f"trajectory comparisons: t must have shape ({shape[0]},), got {tuple(t.shape)}")
        if not torch.isfinite(t).all():
            i = int((~torch.isfinite(t)).nonzero()[0])
            raise InputDataError(f"trajectory comparison {i + 1}: threshold t must be finite, got {t[i].item()}")
        for n, x in zip(names, tensors):
            object.__setattr__(self, n, x)
        object.__setattr__(self, "t", t)

    @classmethod
    def from_list(cls, comparisons: Sequence[TrajectoryComparison], horizon: int | None = None) -> "TrajectoryComparisons":
        if not comparisons:
            H = horizon or 1
            empty = torch.zeros(0, H, dtype=torch.int64)
            return cls(empty, empty, empty, empty, torch.zeros(0, dtype=torch.float64))
        lengths = {c.preferred.horizon for c in comparisons}
        if len(lengths) != 1:
            raise InputDataError(f"trajectory comparisons: trajectories of different lengths {sorted(lengths)}")
        return cls(
            torch.stack([c.preferred.states for c in comparisons]),
            torch.stack([c.preferred.actions for c in comparisons]),
            torch.stack([c.rejected.states for c in comparisons]),
            torch.stack([c.rejected.actions for c in comparisons]),
            torch.tensor([c.t for c in comparisons], dtype=torch.float64),
        )

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def check_indices(self, shape: tuple[int, int, int], labels: Sequence[str] | None = None) -> None:
        """Raise :class:`InputDataError` when a trajectory's length or an index does not fit ``(H, S, A)``."""
        H, S, A = shape
        if len(self) and self.preferred_states.shape[1] != H:
            raise InputDataError(
                f"trajectory comparisons: trajectories have {self.preferred_states.shape[1]} steps, expected H={H}"
            )
        for name, x, n in (
            ("preferred state", self.preferred_states, S),
            ("preferred action", self.preferred_actions, A),
            ("rejected state", self.rejected_states, S),
            ("rejected action", self.rejected_actions, A),
        ):
            bad = (x < 0) | (x >= n)
            if bad.any():
                i, h = (int(v) for v in bad.nonzero()[0])
                where = labels[i] if labels is not None else f"trajectory comparison {i + 1}"
                raise InputDataError(f"{where}: {name} {int(x[i, h])} at step {h} is out of range 0..{n - 1}")

    def flat_indices(self, shape: tuple[int, int, int]) -> tuple[Tensor, Tensor]:
        """Indices ``(m, H)`` into a flattened reward ``(H*S*A,)``: ``(preferred, rejected)``."""
        H, S, A = shape
        base = torch.arange(H, dtype=torch.int64).unsqueeze(0) * (S * A)
        pref = base + self.preferred_states * A + self.preferred_actions
        rej = base + self.rejected_states * A + self.rejected_actions
        return pref, rej


@dataclass(frozen=True, eq=False)
class Demonstration:
    """A ``t``-suboptimal expert: ``J*(r; mdp) - <expert_occupancy, r> <= t``.

    Attributes:
        mdp: the demonstration environment (its own transitions and initial law).
        expert_occupancy: ``(H, S, A)`` occupancy of the expert in ``mdp`` (exact or empirical).
        t: suboptimality threshold (0 for an optimal expert).
    """

    mdp: TabularMDP
    expert_occupancy: Tensor
    t: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.mdp, TabularMDP):
            raise InputDataError(f"demonstration: mdp must be a TabularMDP, got {type(self.mdp).__name__}")
        d = check_occupancy(self.expert_occupancy, "demonstration expert occupancy", self.mdp.shape)
        object.__setattr__(self, "expert_occupancy", d.to(self.mdp.transitions.dtype))
        object.__setattr__(self, "t", check_threshold(self.t, "demonstration"))


@dataclass(frozen=True, eq=False)
class PolicyComparison:
    """``J^rejected - J^preferred <= t`` with both policies given by their occupancies ``(H, S, A)``."""

    preferred_occupancy: Tensor
    rejected_occupancy: Tensor
    t: float = 0.0

    def __post_init__(self) -> None:
        p = check_occupancy(self.preferred_occupancy, "policy comparison preferred occupancy")
        q = check_occupancy(self.rejected_occupancy, "policy comparison rejected occupancy", tuple(p.shape))
        object.__setattr__(self, "preferred_occupancy", p)
        object.__setattr__(self, "rejected_occupancy", q)
        object.__setattr__(self, "t", check_threshold(self.t, "policy comparison"))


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
        g = torch.as_tensor(self.coefficients)
        if not g.is_floating_point():
            if g.is_complex() or g.dtype == torch.bool:
                raise InputDataError(f"linear feedback: coefficients must be real numbers, got dtype {g.dtype}")
            g = g.to(torch.float64)
        if g.dim() != 2:
            raise InputDataError(f"linear feedback: coefficients must have shape (m, k), got {tuple(g.shape)}")
        t = torch.as_tensor(self.t)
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
        w = torch.as_tensor(coefficients)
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
