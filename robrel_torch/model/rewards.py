"""Reward spaces: a box (or an L2 ball) of tabular rewards, or of rewards linear in features.

A reward space maps parameters ``theta (*B, k)`` to rewards ``r (*B, H, S, A)``:

- tabular: ``k = H*S*A`` and ``r = theta.reshape(H, S, A)`` (no feature matrix is built);
- linear: ``r = Phi theta`` with features ``Phi (H, S, A, k)``.

The set of parameters (``kind``) is

- ``"box"``: ``lower <= theta <= upper`` (elementwise), the paper's reward class; the
  Euclidean projection is a clamp;
- ``"ball"``: ``||theta||_2 <= radius`` (:meth:`RewardSpace.l2_ball`), for feature directions
  that have no natural box (sentence embeddings); the projection rescales.  ``lower`` and
  ``upper`` then hold the ball's bounding box ``[-radius, radius]^k``, for reference only:
  a solver that can only handle a box refuses a ball (``kind`` says which it is).

Both expose one interface for the solvers: :meth:`~RewardSpace.project`,
:meth:`~RewardSpace.contains`, :meth:`~RewardSpace.center`, :meth:`~RewardSpace.min_linear`
(the support function ``min <g, theta>`` over the set: ``sum_j min(g_j lower_j, g_j upper_j)``
on a box, ``-radius ||g||_2`` on a ball) and :meth:`~RewardSpace.diameter`.  Linear
functionals of the reward ``<c, r>`` with ``c (*B, H, S, A)`` become ``<Phi^T c, theta>``
(:meth:`RewardSpace.pullback`).  :meth:`RewardSpace.parameters` is the space whose rewards are
the parameters themselves (``(H, S, A) = (1, 1, k)``, identity features): the contextual bandit
of a preference log, where every feedback is a :class:`~robrel_torch.model.feedback.LinearFeedback` row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputDataError
from .device import check_device
from .scalar_input import check_int
from .tensor_input import as_tensor, is_real

__all__ = ["RewardSpace", "REWARD_KINDS", "REWARD_DTYPES", "MAX_REWARD", "state_features", "stationary_features"]

#: The sets of parameters a :class:`RewardSpace` can be.
REWARD_KINDS = ("box", "ball")
#: The dtypes a reward space (and so a feasible set) may have: HiGHS, scipy.sparse and the solvers' kernels take
#: float32 and float64 only (float16 and bfloat16 failed inside scipy.sparse, an integer dtype in ``torch.finfo``).
REWARD_DTYPES = (torch.float32, torch.float64)
#: The largest reward magnitude a space may reach (:meth:`RewardSpace.reach`).  The exact LP (HiGHS) stopped
#: with an unknown model status from a box of ``[0, 1e15]`` on, and at ``[0, 1e300]`` PDHG returned ``m = M = 0``
#: and PDSM a non-finite iterate; ``1e12`` leaves the float64 solvers four digits of margin.
MAX_REWARD = 1e12


def _bounds(value: object, k: int, name: str, dtype: torch.dtype, device: torch.device) -> Tensor:
    t = as_tensor(value, name, dtype, device)
    if t.dim() == 0:
        t = t.expand(k).clone()
    t = t.reshape(-1) if t.numel() == k else t
    if t.shape != (k,):
        raise InputDataError(f"{name}: expected a scalar or {k} values, got shape {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        i = int((~torch.isfinite(t)).nonzero()[0])
        raise InputDataError(f"{name}: entry {i} is not finite ({t[i].item()})")
    return t


@dataclass(frozen=True, eq=False)
class RewardSpace:
    """A box (or ball) of rewards over ``(H, S, A)``; build it with :meth:`tabular`, :meth:`linear`,
    :meth:`l2_ball` or :meth:`parameters`.

    Attributes:
        shape: ``(H, S, A)``.
        lower, upper: ``(k,)`` bounds on theta (a ball: its bounding box ``[-radius, radius]``).
        features: ``(H, S, A, k)`` for linear rewards, ``None`` for tabular ones.
        radius: ``None`` for a box; the radius of the ball ``||theta||_2 <= radius`` otherwise.
    """

    shape: tuple[int, int, int]
    lower: Tensor
    upper: Tensor
    features: Tensor | None = None
    radius: float | None = None

    def __post_init__(self) -> None:
        if self.radius is not None:
            r = self.radius
            if not _positive(r):  # NumPy scalars are numbers too (``l2_ball`` took them; this had not)
                raise InputDataError(f"reward space: radius must be a positive finite number, got {r!r}")
            object.__setattr__(self, "radius", float(r))
        if self.lower.dtype not in REWARD_DTYPES or self.upper.dtype != self.lower.dtype:
            raise InputDataError(f"reward space: dtype must be torch.float32 or torch.float64, got "
                                 f"{self.lower.dtype} (the solvers and scipy's LP take no other)")
        if len(self.shape) != 3 or min(self.shape) < 1:
            raise InputDataError(f"reward space: shape must be (H, S, A) with positive sizes, got {self.shape}")
        k = self.dim
        if self.lower.shape != (k,) or self.upper.shape != (k,):
            raise InputDataError(f"reward space: lower/upper must have shape ({k},)")
        if (self.lower > self.upper).any():
            i = int((self.lower > self.upper).nonzero()[0])
            raise InputDataError(
                f"reward space: lower > upper at entry {i} ({self.lower[i].item()} > {self.upper[i].item()})"
            )
        if self.features is not None:
            if self.features.dim() != 4 or tuple(self.features.shape[:3]) != tuple(self.shape):
                raise InputDataError(
                    f"features: expected shape {tuple(self.shape)} + (k,), got {tuple(self.features.shape)}"
                )
            if not torch.isfinite(self.features).all():
                idx = tuple(int(i) for i in (~torch.isfinite(self.features)).nonzero()[0])
                raise InputDataError(f"features: non-finite value at (h, s, a, j)={idx}")
        reach = self.reach()
        if reach > MAX_REWARD:
            raise InputDataError(f"reward space: rewards reach {reach:.4g} in magnitude, beyond {MAX_REWARD:g}; "
                                 "rescale the rewards (an audit's values scale with them)")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def tabular(
        cls,
        horizon: int,
        states: int,
        actions: int,
        *,
        lower: float | Tensor = 0.0,
        upper: float | Tensor = 1.0,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> "RewardSpace":
        """The box ``[lower, upper]^{H x S x A}`` (bounds scalars or ``(H, S, A)`` tensors)."""
        horizon, states, actions = (check_int(n, f"reward space: {name}") for name, n in
                                    (("horizon", horizon), ("states", states), ("actions", actions)))
        k = horizon * states * actions
        dev = check_device(device) or torch.device("cpu")
        return cls(
            (horizon, states, actions),
            _bounds(lower, k, "lower", dtype, dev),
            _bounds(upper, k, "upper", dtype, dev),
        )

    @classmethod
    def linear(
        cls,
        features: Tensor,
        *,
        lower: float | Tensor = 0.0,
        upper: float | Tensor = 1.0,
    ) -> "RewardSpace":
        """Rewards ``r = Phi theta`` with ``Phi (H, S, A, k)`` and ``lower <= theta <= upper``."""
        phi = as_tensor(features, "features")
        if not phi.is_floating_point():
            phi = phi.to(torch.float64)
        if phi.dim() != 4:
            raise InputDataError(f"features: expected shape (H, S, A, k), got {tuple(phi.shape)}")
        k = int(phi.shape[-1])
        return cls(
            tuple(int(n) for n in phi.shape[:3]),  # type: ignore[arg-type]
            _bounds(lower, k, "lower", phi.dtype, phi.device),
            _bounds(upper, k, "upper", phi.dtype, phi.device),
            phi,
        )

    @classmethod
    def l2_ball(cls, features: Tensor, radius: float = 1.0) -> "RewardSpace":
        """Rewards ``r = Phi theta`` with ``Phi (H, S, A, k)`` and ``||theta||_2 <= radius``."""
        box = cls.linear(features, lower=-float(radius), upper=float(radius)) if _positive(radius) else None
        if box is None:
            raise InputDataError(f"reward space: radius must be a positive finite number, got {radius!r}")
        return cls(box.shape, box.lower, box.upper, box.features, float(radius))

    @classmethod
    def parameters(
        cls,
        k: int,
        *,
        lower: float | Tensor = -1.0,
        upper: float | Tensor = 1.0,
        radius: float | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> "RewardSpace":
        """The space whose rewards are the ``k`` parameters themselves: ``(H, S, A) = (1, 1, k)`` with identity
        features, so an application ``c (1, 1, k)`` is its vector in parameter space.

        The box ``[lower, upper]^k`` (defaults ``[-1, 1]``), or with ``radius`` the ball ``||theta|| <= radius``.
        """
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise InputDataError(f"reward space: k must be a positive integer, got {k!r}")
        eye = torch.eye(k, dtype=dtype, device=torch.device(device) if device is not None else None)
        phi = eye.reshape(1, 1, k, k)
        if radius is not None:
            return cls.l2_ball(phi, radius)
        return cls.linear(phi, lower=lower, upper=upper)

    # ------------------------------------------------------------------ properties
    @property
    def kind(self) -> str:
        """``"box"`` or ``"ball"`` (:data:`REWARD_KINDS`)."""
        return "box" if self.radius is None else "ball"

    def require_box(self, who: str) -> None:
        """Raise :class:`InputDataError` unless the space is a box: ``who`` (a solver) cannot handle a ball."""
        if self.radius is not None:
            raise InputDataError(f"{who}: takes a box of rewards, not the L2 ball ||theta|| <= {self.radius:g} "
                                 "(use method='cutting-plane', exact, or 'pdsm')")

    @property
    def dim(self) -> int:
        """``k``, the number of parameters."""
        if self.features is not None:
            return int(self.features.shape[-1])
        H, S, A = self.shape
        return H * S * A

    @property
    def is_tabular(self) -> bool:
        return self.features is None

    @property
    def dtype(self) -> torch.dtype:
        return self.lower.dtype

    @property
    def device(self) -> torch.device:
        return self.lower.device

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "RewardSpace":
        """The space on ``device`` (checked: :func:`~robrel_torch.model.device.check_device`) in ``dtype``."""
        device = check_device(device)
        f = None if self.features is None else self.features.to(device=device, dtype=dtype)
        return RewardSpace(self.shape, self.lower.to(device=device, dtype=dtype),
                           self.upper.to(device=device, dtype=dtype), f, self.radius)

    # ------------------------------------------------------------------ maps
    def read_theta(self, theta: object, name: str = "theta") -> Tensor:
        """A user's parameters ``theta (*B, k)`` in the space's dtype and on its device.

        A float32 ``torch.rand(k)`` against a float64 space is cast (differentiably: gradients reach the
        caller's tensor) rather than failing inside a matrix product with "expected scalar type Float but
        found Double".  A tensor already in the space's dtype and device is returned as it is.

        Raises:
            InputDataError: not a tensor of real numbers, or a last dimension other than ``k``.
        """
        if not (isinstance(theta, Tensor) and theta.dtype == self.dtype and theta.device == self.device):
            t = as_tensor(theta, name)
            if t.is_complex() or t.dtype == torch.bool:
                raise InputDataError(f"{name}: expected real parameters, got dtype {t.dtype}")
            theta = t.to(self.device, self.dtype)
        if theta.dim() == 0 or theta.shape[-1] != self.dim:
            raise InputDataError(f"{name}: expected shape (*B, {self.dim}) (k = {self.dim} parameters), "
                                 f"got {tuple(theta.shape)}")
        return theta

    def reward(self, theta: Tensor) -> Tensor:
        """``theta (*B, k)`` -> reward ``(*B, H, S, A)``."""
        if self.features is None:
            return theta.reshape(*theta.shape[:-1], *self.shape)
        return torch.einsum("hsak,...k->...hsa", self.features, theta)

    def pullback(self, c: Tensor) -> Tensor:
        """Adjoint of :meth:`reward`: ``c (*B, H, S, A)`` -> ``Phi^T c (*B, k)`` so ``<c, r(theta)> = <Phi^T c, theta>``."""
        if self.features is None:
            return c.reshape(*c.shape[:-3], self.dim)
        return torch.einsum("...hsa,hsak->...k", c, self.features)

    def project(self, theta: Tensor) -> Tensor:
        """Euclidean projection ``(*B, k) -> (*B, k)``: a clamp onto the box, a rescaling onto the ball."""
        if self.radius is not None:
            norm = torch.linalg.vector_norm(theta, dim=-1, keepdim=True)
            return theta * (self.radius / norm.clamp_min(self.radius))
        return torch.clamp(theta, self.lower, self.upper)

    def contains(self, theta: Tensor, tol: float = 1e-6) -> Tensor:
        """``(*B,)`` bool: ``theta`` lies in the box (ball) up to ``tol``."""
        if self.radius is not None:
            return torch.linalg.vector_norm(theta, dim=-1) <= self.radius + tol
        return ((theta >= self.lower - tol) & (theta <= self.upper + tol)).all(-1)

    def reach(self) -> float:
        """A bound on the reward magnitude ``max |r_h(s, a)|`` over the space, :meth:`linear_bound` of each
        ``(h, s, a)``'s feature row: ``max(|lower|, |upper|)`` (tabular; exact), ``max_hsa sum_j |Phi_hsaj|
        max(|lower_j|, |upper_j|)`` (a feature box), ``radius max_hsa ||Phi_hsa||_2`` (a ball; exact)."""
        if self.features is None:
            return float(torch.maximum(self.lower.abs(), self.upper.abs()).max())
        return float(self.linear_bound(self.features).max())

    def spread(self) -> float:
        """The largest range of one reward entry over the space, ``max_hsa (max r_h(s, a) - min r_h(s, a))``, exact:
        ``max(upper - lower)`` (tabular), ``max_hsa sum_j |Phi_hsaj| (upper_j - lower_j)`` (a feature box), ``2 radius
        max_hsa ||Phi_hsa||_2`` (a ball)."""
        if self.features is None:
            return float((self.upper - self.lower).max())
        rows = self.features.reshape(-1, self.dim)
        if self.radius is not None:
            return float(2 * self.radius * torch.linalg.vector_norm(rows, dim=-1).max())
        return float((rows.abs() @ (self.upper - self.lower)).max())

    def tolerance_unit(self) -> float:
        """What the first-order solvers' tolerances (``tol``, ``feasibility_tol``, ``certify_tol``) are in units of:
        ``H * min(1, spread)`` (:meth:`spread`; ``H`` when the spread is 0).

        Returns and constraint values are sums of ``H`` rewards, so ``H`` is their scale for rewards of range 1 (the
        default box ``[0, 1]``).  For a narrower range the unit shrinks with it: the bounds of a problem whose
        rewards are scaled by ``L < 1`` are then found to the same relative accuracy, where an absolute ``0.01 H``
        could exceed the whole interval ``[m, M]``.  A wider range keeps ``H``: tolerances are never loosened.
        """
        spread = self.spread()
        return self.shape[0] * (min(1.0, spread) if spread > 0 else 1.0)

    def linear_bound(self, g: Tensor) -> Tensor:
        """A bound on ``max_theta |<g, theta>|`` over the set, ``g (*B, k) -> (*B,)``: ``sum_j |g_j| max(|lower_j|,
        |upper_j|)`` on a box (exact when every ``g_j lower_j`` and ``g_j upper_j`` has one sign), ``radius ||g||_2``
        on a ball (exact)."""
        if self.radius is not None:
            return self.radius * torch.linalg.vector_norm(g, dim=-1)
        return g.abs() @ torch.maximum(self.lower.abs(), self.upper.abs()).to(g.device, g.dtype)

    def center(self) -> Tensor:
        """``(k,)`` midpoint of the box (the ball's centre, 0)."""
        return (self.lower + self.upper) / 2

    def min_linear(self, g: Tensor) -> Tensor:
        """The support function ``min_theta <g, theta>`` over the set, ``g (*B, k) -> (*B,)`` in closed form:
        ``sum_j min(g_j lower_j, g_j upper_j)`` on a box, ``-radius ||g||_2`` on a ball."""
        if self.radius is not None:
            return -self.radius * torch.linalg.vector_norm(g, dim=-1)
        return torch.minimum(g * self.lower, g * self.upper).sum(-1)

    def minimizer(self, g: Tensor) -> Tensor:
        """A point ``(*B, k)`` of the set attaining :meth:`min_linear` (``g = 0``: the centre)."""
        if self.radius is not None:
            norm = torch.linalg.vector_norm(g, dim=-1, keepdim=True)
            return -self.radius * g / norm.clamp_min(1e-300)
        return torch.where(g > 0, self.lower, torch.where(g < 0, self.upper, self.center()))

    def diameter(self) -> Tensor:
        """The set's Euclidean diameter, a 0-dim tensor: ``||upper - lower||`` (box), ``2 radius`` (ball)."""
        if self.radius is not None:
            return torch.tensor(2 * self.radius, dtype=self.dtype, device=self.device)
        return torch.linalg.vector_norm(self.upper - self.lower)

    def parameters_of(self, reward: Tensor) -> Tensor:
        """theta ``(k,)`` of a given reward: for tabular spaces a reshape of ``(H, S, A)``.

        For linear spaces a ``(k,)`` tensor is taken as theta itself; a full ``(H, S, A)``
        reward is solved for by least squares and rejected unless it lies in the span of
        the features (to 1e-8 relative).
        """
        reward = as_tensor(reward, "reward", self.dtype, self.device)
        if self.features is None:
            if reward.shape == tuple(self.shape) or reward.shape == (self.dim,):
                return reward.reshape(self.dim)
            raise InputDataError(f"reward: expected shape {tuple(self.shape)}, got {tuple(reward.shape)}")
        if reward.shape == (self.dim,):
            return reward
        if reward.shape != tuple(self.shape):
            raise InputDataError(f"reward: expected theta ({self.dim},) or a reward {tuple(self.shape)}, got {tuple(reward.shape)}")
        phi = self.features.reshape(-1, self.dim)
        theta = torch.linalg.lstsq(phi, reward.reshape(-1, 1)).solution.reshape(self.dim)
        resid = (phi @ theta - reward.reshape(-1)).abs().max()
        if resid > 1e-8 * max(1.0, float(reward.abs().max())):
            raise InputDataError(f"reward: not representable in the feature space (residual {float(resid):.3g})")
        return theta


def _positive(x: object) -> bool:
    return is_real(x) and math.isfinite(x) and x > 0


def state_features(phi: Tensor, horizon: int, actions: int) -> Tensor:
    """State-only features ``(S, k)`` broadcast to ``(H, S, A, k)`` (same reward at every stage and action).

    ``state_features(torch.eye(S), H, A)`` gives state-only stationary tabular rewards.
    """
    phi = as_tensor(phi, "state features")
    if phi.dim() != 2:
        raise InputDataError(f"state features: expected shape (S, k), got {tuple(phi.shape)}")
    S, k = phi.shape
    horizon, actions = check_int(horizon, "state features: horizon"), check_int(actions, "state features: actions")
    return phi[None, :, None, :].expand(horizon, S, actions, k).contiguous()


def stationary_features(phi: Tensor, horizon: int) -> Tensor:
    """Stage-independent features ``(S, A, k)`` broadcast to ``(H, S, A, k)``.

    ``stationary_features(torch.eye(S * A).reshape(S, A, S * A), H)`` gives stationary tabular rewards.
    """
    phi = as_tensor(phi, "stationary features")
    if phi.dim() != 3:
        raise InputDataError(f"stationary features: expected shape (S, A, k), got {tuple(phi.shape)}")
    horizon = check_int(horizon, "stationary features: horizon")
    return phi.unsqueeze(0).expand(horizon, *phi.shape).contiguous()
