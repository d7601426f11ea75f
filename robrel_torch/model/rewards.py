"""Reward spaces: a box of tabular rewards, or rewards linear in features with a box on theta.

A reward space maps parameters ``theta (*B, k)`` to rewards ``r (*B, H, S, A)``:

- tabular: ``k = H*S*A`` and ``r = theta.reshape(H, S, A)`` (no feature matrix is built);
- linear: ``r = Phi theta`` with features ``Phi (H, S, A, k)``.

The feasible box is ``lower <= theta <= upper`` (elementwise), so the Euclidean projection
onto the space is a clamp in theta-space.  Linear functionals of the reward
``<c, r>`` with ``c (*B, H, S, A)`` become ``<Phi^T c, theta>`` (:meth:`RewardSpace.pullback`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputDataError
from .device import check_device

__all__ = ["RewardSpace", "state_features", "stationary_features"]


def _bounds(value: object, k: int, name: str, dtype: torch.dtype, device: torch.device) -> Tensor:
    t = torch.as_tensor(value, dtype=dtype, device=device)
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
    """A box of rewards over ``(H, S, A)``; build it with :meth:`tabular` or :meth:`linear`.

    Attributes:
        shape: ``(H, S, A)``.
        lower, upper: ``(k,)`` bounds on theta.
        features: ``(H, S, A, k)`` for linear rewards, ``None`` for tabular ones.
    """

    shape: tuple[int, int, int]
    lower: Tensor
    upper: Tensor
    features: Tensor | None = None

    def __post_init__(self) -> None:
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
        phi = torch.as_tensor(features)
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

    # ------------------------------------------------------------------ properties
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
                           self.upper.to(device=device, dtype=dtype), f)

    # ------------------------------------------------------------------ maps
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
        """Euclidean projection onto the box: a clamp ``(*B, k) -> (*B, k)``."""
        return torch.maximum(torch.minimum(theta, self.upper), self.lower)

    def contains(self, theta: Tensor, tol: float = 1e-6) -> Tensor:
        """``(*B,)`` bool: ``theta`` lies in the box up to ``tol``."""
        return ((theta >= self.lower - tol) & (theta <= self.upper + tol)).all(-1)

    def center(self) -> Tensor:
        """``(k,)`` midpoint of the box."""
        return (self.lower + self.upper) / 2

    def parameters_of(self, reward: Tensor) -> Tensor:
        """theta ``(k,)`` of a given reward: for tabular spaces a reshape of ``(H, S, A)``.

        For linear spaces a ``(k,)`` tensor is taken as theta itself; a full ``(H, S, A)``
        reward is solved for by least squares and rejected unless it lies in the span of
        the features (to 1e-8 relative).
        """
        reward = torch.as_tensor(reward, dtype=self.dtype, device=self.device)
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


def state_features(phi: Tensor, horizon: int, actions: int) -> Tensor:
    """State-only features ``(S, k)`` broadcast to ``(H, S, A, k)`` (same reward at every stage and action).

    ``state_features(torch.eye(S), H, A)`` gives state-only stationary tabular rewards.
    """
    phi = torch.as_tensor(phi)
    if phi.dim() != 2:
        raise InputDataError(f"state features: expected shape (S, k), got {tuple(phi.shape)}")
    S, k = phi.shape
    return phi[None, :, None, :].expand(horizon, S, actions, k).contiguous()


def stationary_features(phi: Tensor, horizon: int) -> Tensor:
    """Stage-independent features ``(S, A, k)`` broadcast to ``(H, S, A, k)``.

    ``stationary_features(torch.eye(S * A).reshape(S, A, S * A), H)`` gives stationary tabular rewards.
    """
    phi = torch.as_tensor(phi)
    if phi.dim() != 3:
        raise InputDataError(f"stationary features: expected shape (S, A, k), got {tuple(phi.shape)}")
    return phi.unsqueeze(0).expand(horizon, *phi.shape).contiguous()
