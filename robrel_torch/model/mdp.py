"""Finite-horizon tabular MDPs: validation, backward induction, policy evaluation, occupancies.

Shape convention (used in every docstring of the package): ``H`` stages, ``S`` states,
``A`` actions, ``*B`` any leading batch dimensions that broadcast with torch rules.

- transitions ``(*B, H, S, A, S)``: ``transitions[..., h, s, a, s'] = p_h(s' | s, a)``, the
  law of ``s_{h+1}`` given ``(s_h, a_h)``.  Stage ``H - 1`` is never used (there is no
  ``s_{H+1}`` in a return), but it is stored so that every stage has the same shape.
- initial ``(*B, S)``: the law of ``s_0``.
- reward ``(*B, H, S, A)``; stochastic policy ``(*B, H, S, A)`` (rows sum to 1);
  deterministic policy ``(*B, H, S)`` (action indices); occupancy ``(*B, H, S, A)`` with
  ``d_h(s, a) = P(s_h = s, a_h = a)`` so every stage sums to 1.

Stages are 0-based here (``h = 0 .. H-1``); the paper writes them 1-based.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from ..errors import InputDataError
from .shapes import broadcast_shapes
from .sparse_dynamics import SparseTransitions, auto_dynamics
from .stage_product import distinct_bytes, stage_continuation

__all__ = [
    "PROBABILITY_TOLERANCE",
    "TabularMDP",
    "OptimalSolution",
    "PolicyEvaluation",
    "backward_induction",
    "optimal_values",
    "evaluate_policy",
    "occupancy",
    "deterministic_occupancy",
    "optimal_return",
    "stack_mdps",
    "SparseTransitions",
    "auto_dynamics",
]

#: Absolute tolerance on probability sums (transition rows, initial law, policy rows).
#: Inputs within it are renormalised exactly; inputs outside it are rejected.
PROBABILITY_TOLERANCE = 1e-6


def _as_float(x: object, name: str, dtype: torch.dtype | None, device: torch.device | str | None) -> Tensor:
    try:
        t = torch.as_tensor(x, device=device)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise InputDataError(f"{name}: cannot be read as a tensor ({exc})") from None
    if not (t.is_floating_point() or t.dtype in (torch.int64, torch.int32, torch.bool)):
        raise InputDataError(f"{name}: expected a real tensor, got dtype {t.dtype}")
    return t.to(dtype=dtype or (t.dtype if t.is_floating_point() else torch.float64))


def _first_index(mask: Tensor) -> tuple[int, ...]:
    return tuple(int(i) for i in mask.nonzero()[0])


def check_distribution(p: Tensor, name: str, axes: tuple[str, ...]) -> Tensor:
    """Validate that ``p`` holds probability vectors along its last axis; return it renormalised.

    ``axes`` names every axis (e.g. ``("h", "s", "a", "s'")``) so that errors can say
    where: the first offending index is reported.  Raises :class:`InputDataError`.
    """
    def where(idx: tuple[int, ...], n: int) -> str:
        return ", ".join(f"{a}={i}" for a, i in zip(axes[:n], idx))

    if not torch.isfinite(p).all():
        idx = _first_index(~torch.isfinite(p))
        raise InputDataError(f"{name}: non-finite value {p[idx].item()} at {where(idx, p.dim())}")
    if (p < 0).any():
        idx = _first_index(p < 0)
        raise InputDataError(f"{name}: negative probability {p[idx].item():.6g} at {where(idx, p.dim())}")
    sums = p.sum(-1)
    bad = (sums - 1).abs() > PROBABILITY_TOLERANCE
    if bad.any():
        idx = _first_index(bad)
        at = f" at {where(idx, p.dim() - 1)}" if p.dim() > 1 else ""
        raise InputDataError(
            f"{name}: probabilities{at} sum to {sums[idx].item():.9g}, expected 1 "
            f"(tolerance {PROBABILITY_TOLERANCE:g})"
        )
    return p / sums.unsqueeze(-1)


@dataclass(frozen=True, eq=False)
class TabularMDP:
    """A finite-horizon MDP without reward.

    Attributes:
        transitions: ``(H, S, A, S)`` stage-dependent transition law.  A stationary
            ``(S, A, S)`` tensor is accepted together with ``horizon`` and broadcast.
        initial: ``(S,)`` initial-state distribution.
        horizon: ``H``; inferred from a 4-D ``transitions``, required for a 3-D one.

    Validated at construction: finite, non-negative, every row sums to 1 within
    :data:`PROBABILITY_TOLERANCE` (then renormalised exactly), shapes consistent.
    """

    transitions: Tensor
    initial: Tensor
    horizon: int | None = None

    def __post_init__(self) -> None:
        p = _as_float(self.transitions, "transitions", torch.float64 if not torch.is_tensor(self.transitions) else None, None)
        mu = _as_float(self.initial, "initial", p.dtype, p.device)
        if p.dim() == 3:
            if self.horizon is None:
                raise InputDataError("transitions: a stationary (S, A, S) tensor needs horizon=H")
            p = p.unsqueeze(0).expand(int(self.horizon), *p.shape).contiguous()
        if p.dim() != 4:
            raise InputDataError(f"transitions: expected shape (H, S, A, S) or (S, A, S), got {tuple(p.shape)}")
        H, S, A, S2 = p.shape
        if S2 != S:
            raise InputDataError(f"transitions: expected shape (H, S, A, S), got {tuple(p.shape)} (S={S} but {S2} next states)")
        if H < 1 or S < 1 or A < 1:
            raise InputDataError(f"transitions: every dimension must be >= 1, got {tuple(p.shape)}")
        if self.horizon is not None and int(self.horizon) != H:
            raise InputDataError(f"transitions: horizon={self.horizon} but transitions have H={H} stages")
        if mu.shape != (S,):
            raise InputDataError(f"initial: expected shape ({S},), got {tuple(mu.shape)}")
        p = check_distribution(p, "transitions", ("h", "s", "a", "s'"))
        mu = check_distribution(mu, "initial", ("s",))
        object.__setattr__(self, "transitions", p)
        object.__setattr__(self, "initial", mu)
        object.__setattr__(self, "horizon", H)

    @property
    def H(self) -> int:
        return int(self.transitions.shape[0])

    @property
    def S(self) -> int:
        return int(self.transitions.shape[1])

    @property
    def A(self) -> int:
        return int(self.transitions.shape[2])

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(H, S, A)``."""
        return (self.H, self.S, self.A)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "TabularMDP":
        return TabularMDP(self.transitions.to(device=device, dtype=dtype), self.initial.to(device=device, dtype=dtype))

    def sparse(self, k: int | None = None) -> SparseTransitions:
        """The transitions as :class:`SparseTransitions` (``k`` successors per row; default the largest count)."""
        return SparseTransitions.from_dense(self.transitions, k)

    @property
    def dynamics(self) -> "Tensor | SparseTransitions":
        """The transitions in the representation chosen from their density (:func:`auto_dynamics`), cached."""
        cached = self.__dict__.get("_dynamics")
        if cached is None:
            cached = auto_dynamics(self.transitions)
            object.__setattr__(self, "_dynamics", cached)
        return cached

    def occupancy(self, policy: Tensor) -> Tensor:
        """Occupancy ``(*B, H, S, A)`` of a stochastic ``(*B, H, S, A)`` or deterministic ``(*B, H, S)`` policy."""
        if not policy.is_floating_point():
            return deterministic_occupancy(self.transitions, self.initial, policy)
        return occupancy(self.transitions, self.initial, policy)

    def solve(self, reward: Tensor) -> "OptimalSolution":
        """Backward induction for a reward ``(*B, H, S, A)``."""
        return backward_induction(self.transitions, self.initial, reward)


def stack_mdps(mdps: "list[TabularMDP] | tuple[TabularMDP, ...]") -> tuple[Tensor, Tensor]:
    """Stack MDPs sharing ``(H, S, A)`` into transitions ``(n, H, S, A, S)`` and initial ``(n, S)``."""
    if not mdps:
        raise InputDataError("stack_mdps: no MDP given")
    shapes = {m.shape for m in mdps}
    if len(shapes) != 1:
        raise InputDataError(f"stack_mdps: MDPs must share (H, S, A); got {sorted(shapes)}")
    return torch.stack([m.transitions for m in mdps]), torch.stack([m.initial for m in mdps])


@dataclass(frozen=True, eq=False)
class OptimalSolution:
    """Result of backward induction; batch dims ``*B`` are those of the broadcast inputs.

    Attributes:
        V: ``(*B, H+1, S)`` optimal values, ``V[..., H, :] = 0``.
        Q: ``(*B, H, S, A)`` optimal action values.
        policy: ``(*B, H, S)`` greedy deterministic optimal policy (lowest-index tie-break).
        value: ``(*B,)`` ``J* = <initial, V_0>``.
        occupancy: ``(*B, H, S, A)`` occupancy of ``policy``.
    """

    V: Tensor
    Q: Tensor
    policy: Tensor
    value: Tensor
    occupancy: Tensor


@dataclass(frozen=True, eq=False)
class PolicyEvaluation:
    """Values of a fixed policy: ``V (*B, H+1, S)``, ``Q (*B, H, S, A)``, ``value (*B,)``."""

    V: Tensor
    Q: Tensor
    value: Tensor


#: From this many entries of one stage's transitions ``S A S``, the stage products read ``P`` once for all the
#: rewards that share it (:func:`_shared_rows`).  Below it each reward gets its own matrix-vector product: a
#: copy of a small ``P`` is cheap, and a reward's result then does not depend on how many others are in the
#: batch (a batched solve's member ends exactly as it does alone; one product over many rows rounds
#: differently with their number).
SHARED_ROWS_FROM = 1 << 16


def _shared_rows(p_shape: tuple[int, ...], v_shape: tuple[int, ...],
                 stage_entries: int) -> tuple[tuple[int, ...], int, int] | None:
    """Where the vectors' batch ``v_shape`` only adds leading dimensions to the transitions' ``p_shape`` (many rewards
    or policies over the same MDPs) and a stage's transitions have at least :data:`SHARED_ROWS_FROM` entries: the
    broadcast batch, the product of the added dimensions and of ``p_shape``; else ``None``."""
    if stage_entries < SHARED_ROWS_FROM:
        return None
    batch = tuple(broadcast_shapes(p_shape, v_shape))
    lead = len(batch) - len(p_shape)
    if batch[lead:] != tuple(p_shape):
        return None
    return batch, math.prod(batch[:lead]), math.prod(p_shape)


def _continuation(p_h: Tensor, v_next: Tensor, transitions_bytes: int | None = None) -> Tensor:
    """``sum_s' p_h(s'|s,a) v(s')``: p_h ``(*B, S, A, S)``, v_next ``(*B, S)`` -> ``(*B, S, A)``.

    When ``v_next`` only adds leading batch dimensions (the common case: rewards of several problems over the
    demonstrations' MDPs) they become the vectors of one product over the MDPs,
    :func:`~robrel_torch.model.stage_product.stage_continuation` (``P`` read once for all of them, in this CPU's
    faster layout for ``transitions_bytes``, the tensor the stage comes from; ``torch.matmul`` would copy ``P``
    once per added element to broadcast it)."""
    S, A = p_h.shape[-3], p_h.shape[-2]
    flat = p_h.reshape(*p_h.shape[:-3], S * A, S)
    shared = _shared_rows(flat.shape[:-2], v_next.shape[:-1], S * A * S)
    if shared is None:
        out = torch.matmul(flat, v_next.unsqueeze(-1)).squeeze(-1)
        return out.reshape(*out.shape[:-1], S, A)
    batch, n, m = shared
    v = v_next.expand(batch + (S,)).reshape(n, m, S).transpose(0, 1).contiguous()  # (m, n, S)
    out = stage_continuation(flat.reshape(m, S * A, S), v, transitions_bytes)  # (n, m, S A)
    return out.reshape(batch + (S, A))


def _stage_continuation(transitions: "Tensor | SparseTransitions", h: int, v_next: Tensor) -> Tensor:
    """Continuation values of stage ``h`` for dense or sparse transitions: ``(*B, S, A)``."""
    if isinstance(transitions, SparseTransitions):
        return transitions.continuation(h, v_next)
    return _continuation(transitions[..., h, :, :, :], v_next, distinct_bytes(transitions))


def _stage_propagate(transitions: "Tensor | SparseTransitions", h: int, d_h: Tensor) -> Tensor:
    """Law of ``s_{h+1}`` from the stage-``h`` occupancy ``d_h (*B, S, A)``: ``(*B, S)``."""
    if isinstance(transitions, SparseTransitions):
        return transitions.propagate(h, d_h)
    S, A = d_h.shape[-2:]
    p_h = transitions[..., h, :, :, :].reshape(*transitions.shape[:-4], S * A, S)
    shared = _shared_rows(p_h.shape[:-2], d_h.shape[:-2], S * A * S)
    if shared is None:
        return torch.matmul(d_h.reshape(*d_h.shape[:-2], 1, S * A), p_h).squeeze(-2)
    batch, n, m = shared  # as in _continuation: the added dimensions as rows, P read once
    d = d_h.expand(batch + (S, A)).reshape(n, m, S * A).transpose(0, 1).contiguous()  # (m, n, S A)
    return torch.bmm(d, p_h.reshape(m, S * A, S)).transpose(0, 1).reshape(batch + (S,))


def backward_induction(transitions: Tensor, initial: Tensor, reward: Tensor) -> OptimalSolution:
    """Optimal values, a greedy optimal policy and its occupancy.

    Args:
        transitions: ``(*B, H, S, A, S)`` dense, or :class:`SparseTransitions` with
            ``(*B, H, S, A, K)`` successors.
        initial: ``(*B, S)``.
        reward: ``(*B, H, S, A)``.  The three batch shapes broadcast together.

    Ties in ``argmax_a Q`` go to the lowest action index.  Cost ``O(H S^2 A)`` per batch
    element dense, ``O(H S A K)`` sparse.  Not differentiable (use :func:`optimal_return` for a differentiable ``J*``).
    """
    H, S, A = reward.shape[-3:]
    with torch.no_grad():
        batch = broadcast_shapes(transitions.shape[:-4], initial.shape[:-1], reward.shape[:-3])
        v_next = torch.zeros(batch + (S,), dtype=reward.dtype, device=reward.device)
        Vs = [v_next]
        Qs, pis = [], []
        for h in range(H - 1, -1, -1):
            q = reward[..., h, :, :].expand(batch + (S, A))
            if h < H - 1:
                q = q + _stage_continuation(transitions, h, v_next)
            v_next, a = q.max(-1)  # indices of the first maximal value: lowest-index tie-break
            Qs.append(q)
            Vs.append(v_next)
            pis.append(a)
        Q = torch.stack(Qs[::-1], dim=-3)
        V = torch.stack(Vs[::-1], dim=-2)
        policy = torch.stack(pis[::-1], dim=-2)
        value = (initial * V[..., 0, :]).sum(-1)
        occ = deterministic_occupancy(transitions, initial, policy)
    return OptimalSolution(V=V, Q=Q, policy=policy, value=value, occupancy=occ)


def optimal_values(transitions: "Tensor | SparseTransitions", initial: Tensor, reward: Tensor) -> Tensor:
    """Optimal returns ``J*(r)`` ``(N, D)`` of ``N`` rewards ``reward (N, H, S, A)`` in each of ``D`` MDPs.

    ``transitions``: ``(D, H, S, A, S)`` dense or :class:`SparseTransitions`; ``initial (D, S)``.  Values
    only (no policy, no occupancy), the rewards as the columns of one matrix-matrix product per stage
    and MDP: for many rewards at once (a line search) far cheaper than :func:`backward_induction`,
    which reads the transitions once per reward.  Equal to ``backward_induction(...).value``.
    """
    N, H, S, A = reward.shape
    with torch.no_grad():
        if isinstance(transitions, SparseTransitions):
            v = reward.new_zeros(N, initial.shape[0], S)
            for h in range(H - 1, -1, -1):
                q = reward[:, h].unsqueeze(1)
                if h < H - 1:
                    q = q + transitions.continuation(h, v)
                v = q.amax(-1)
            return (initial * v).sum(-1)
        D = transitions.shape[0]
        v = reward.new_zeros(D, S, N)
        for h in range(H - 1, -1, -1):
            q = reward[:, h].reshape(N, S * A).T
            if h < H - 1:
                q = q + torch.matmul(transitions[:, h].reshape(D, S * A, S), v)
            v = q.reshape(-1, S, A, N).amax(2).expand(D, S, N)
        return (initial.unsqueeze(-1) * v).sum(1).T


def occupancy(transitions: Tensor, initial: Tensor, policy: Tensor) -> Tensor:
    """Exact occupancy ``(*B, H, S, A)`` of a stochastic policy ``(*B, H, S, A)``.

    ``d_0(s, a) = mu(s) pi_0(a|s)``, ``d_{h+1}(s', a') = pi_{h+1}(a'|s') sum_{s,a} d_h(s,a) p_h(s'|s,a)``.
    """
    H, S, A = policy.shape[-3:]
    state = initial
    out = []
    for h in range(H):
        d_h = state.unsqueeze(-1) * policy[..., h, :, :]
        out.append(d_h)
        if h < H - 1:
            state = _stage_propagate(transitions, h, d_h)
    return torch.stack(out, dim=-3)


def deterministic_occupancy(transitions: Tensor, initial: Tensor, policy: Tensor) -> Tensor:
    """Occupancy ``(*B, H, S, A)`` of a deterministic policy given as action indices ``(*B, H, S)``."""
    A = transitions.shape[-2]
    onehot = torch.nn.functional.one_hot(policy, A).to(initial.dtype)
    return occupancy(transitions, initial, onehot)


def evaluate_policy(transitions: Tensor, initial: Tensor, policy: Tensor, reward: Tensor) -> PolicyEvaluation:
    """Backward recursion for a fixed stochastic policy ``(*B, H, S, A)``: ``V``, ``Q`` and ``J^pi``."""
    H, S, A = reward.shape[-3:]
    batch = broadcast_shapes(transitions.shape[:-4], initial.shape[:-1], reward.shape[:-3], policy.shape[:-3])
    v_next = torch.zeros(batch + (S,), dtype=reward.dtype, device=reward.device)
    Vs, Qs = [v_next], []
    for h in range(H - 1, -1, -1):
        q = reward[..., h, :, :].expand(batch + (S, A))
        if h < H - 1:
            q = q + _stage_continuation(transitions, h, v_next)
        v_next = (policy[..., h, :, :] * q).sum(-1)
        Qs.append(q)
        Vs.append(v_next)
    Q = torch.stack(Qs[::-1], dim=-3)
    V = torch.stack(Vs[::-1], dim=-2)
    return PolicyEvaluation(V=V, Q=Q, value=(initial * V[..., 0, :]).sum(-1))


class _OptimalReturn(torch.autograd.Function):
    """``J*(r) = max_pi <d^pi, r>``; its subgradient is the occupancy of an optimal policy."""

    @staticmethod
    def forward(reward: Tensor, transitions: Tensor, initial: Tensor) -> tuple[Tensor, Tensor]:
        sol = backward_induction(transitions, initial, reward)
        return sol.value, sol.occupancy

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:  # type: ignore[override]
        reward, _, _ = inputs
        _, occ = output
        ctx.reward_shape = reward.shape
        ctx.save_for_backward(occ)
        ctx.mark_non_differentiable(occ)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_value: Tensor, grad_occ: Tensor):  # type: ignore[override]
        (occ,) = ctx.saved_tensors
        grad = grad_value[..., None, None, None] * occ
        return grad.sum_to_size(ctx.reward_shape), None, None


def optimal_return(reward: Tensor, transitions: Tensor, initial: Tensor) -> tuple[Tensor, Tensor]:
    """Differentiable optimal return (appendix F.2 of the paper).

    Args:
        reward: ``(*B, H, S, A)``, may require grad.
        transitions: ``(*B, H, S, A, S)``; initial: ``(*B, S)`` (broadcast with ``reward``).

    Returns:
        ``(value (*B,), occupancy (*B, H, S, A))``: ``J*(r)`` and the occupancy of the greedy
        optimal policy.  Backward gives ``grad_output * occupancy``, a subgradient of the
        convex function ``J*`` (its gradient where the optimal policy is unique).
    """
    return _OptimalReturn.apply(reward, transitions, initial)
