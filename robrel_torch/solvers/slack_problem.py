"""The Slater LP of a feasible set as a bound problem that every solver of the table takes.

The most strictly feasible reward of a feasible set ``F`` solves the Slater LP

    xi* = max xi   s.t.   g_i(theta) + xi <= 0 for every constraint i,   theta in the box,   xi <= cap,

an LP of the same shape as a bound: :func:`slack_problem` writes it as ``min <c', r'>`` over a
transformed feasible set ``F'`` whose reward has one more stage and one more parameter, the slack
``xi``, so that every constraint of ``F'`` is the constraint of ``F`` plus ``xi``:

- stage ``H`` (new): the reward of state ``s* = 0`` is ``xi`` (every action: tied by a feature for
  feature rewards; for tabular rewards action 0 carries ``xi`` and the others are fixed at the lower
  end of its box, so the best action collects ``xi``), every other stage-``H`` reward is 0;
- demonstrations: every transition of stage ``H - 1`` goes to ``s*`` (the original law of that stage is
  never used: ``V_H = 0``), so every policy collects ``xi`` at the end and ``J*' = J* + xi``; the expert's
  occupancy puts no mass on stage ``H``, so ``g'_D = g_D + xi``;
- trajectory comparisons: the rejected trajectory ends in ``(s*, 0)`` (reward ``xi``), the preferred in
  ``(s0, 0)`` with ``s0 = 1`` (reward 0): ``g'_T = g_T + xi``; policy comparisons and linear feedback
  get the coefficient 1 on ``xi``;
- the padding rows of a stacked batch stay null (``0 <= 0``): they are no constraint of their element;
- ``c'`` is ``-1`` on ``xi``: ``min <c', r'> = -xi*``, and a solver's weak-duality bound on it is an
  upper bound on ``xi*`` (``dual_bound <= -xi*``).

The box of ``xi`` is ``[lower, cap]`` with ``lower = min(0, -max_i g_i(centre))`` (a value ``xi*`` never
falls below), so both problems have the same optimum and ``theta`` the same optimal set.  A state is
added when ``S = 1`` (``s0`` must differ from ``s*``).  :func:`exact_slack` is the exact slack of a
reward in the original set (backward induction for demonstrations, the linear rows as they are).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..model.constraint_tensors import BLOCKS, ConstraintTensors
from ..model.feasible_set import FeasibleSet
from ..model.mdp import optimal_values
from ..model.rewards import RewardSpace

__all__ = ["SlackProblem", "slack_problem", "own_constraints", "exact_slack", "exact_values", "demo_values"]


def own_constraints(fs: FeasibleSet) -> Tensor:
    """``(*batch, n)`` bool: the constraints of each element (``False`` on the padding rows of a stacked batch)."""
    n = fs.n_constraints
    dev = fs.space.device
    if fs.batch_shape == ():
        return torch.ones(n, dtype=torch.bool, device=dev)
    masks = []
    for sizes in fs.block_sizes:
        parts = [torch.arange(padded, device=dev) < own for own, padded in zip(sizes, fs.counts)]
        masks.append(torch.cat(parts) if parts else torch.zeros(0, dtype=torch.bool, device=dev))
    return torch.stack(masks)


def demo_values(fs: FeasibleSet, theta: Tensor) -> Tensor:
    """The demonstration rows ``g_D(theta) = J*(s r) - <d^E, s r> - t`` ``(*E, *batch, mD)`` float64, exactly, with
    ``s`` each demonstration's sign (``-1``: a bad demonstration) (:func:`~robrel_torch.model.mdp.optimal_values`:
    every reward of the call in one pass per sign)."""
    H, S, A = fs.space.shape
    lead = tuple(theta.shape[:-1])
    mD = fs.n_demonstrations
    with torch.no_grad():
        r = fs.space.reward(theta).reshape(-1, H, S, A)
        if not mD:
            return torch.zeros(*lead, 0, dtype=torch.float64, device=theta.device)
        sign = fs.tensors.demo_sign.to(r.dtype)  # (mD,)
        jstar = optimal_values(fs.demo_dynamics, fs.demo_initial.to(r.dtype), r)  # (N, mD)
        if bool((sign < 0).any()):
            jbad = optimal_values(fs.demo_dynamics, fs.demo_initial.to(r.dtype), -r)
            jstar = torch.where(sign > 0, jstar, jbad)
        expert = sign * (r.reshape(r.shape[0], -1) @ fs.demo_expert.reshape(mD, -1).to(r.dtype).T)
        return (jstar - expert - fs.demo_t.to(r.dtype)).to(torch.float64).reshape(*lead, mD)


def exact_values(fs: FeasibleSet, theta: Tensor) -> Tensor:
    """Every constraint value ``g_i(theta)`` ``(*E, *batch, n)`` float64 (the same as ``fs.values``, without autograd:
    demonstrations by :func:`demo_values`, the linear rows as they are)."""
    demo = demo_values(fs, theta)
    if fs.n_constraints == fs.n_demonstrations:
        return demo
    with torch.no_grad():
        rest = fs.without_demonstrations().values(theta).to(torch.float64)
    return torch.cat([demo, rest], -1)


def exact_slack(fs: FeasibleSet, theta: Tensor, cap: float | None = None) -> Tensor:
    """Exact slack ``-max_i g_i(theta)`` ``(*E, *batch)`` float64 of rewards ``theta (*E, *batch, k)`` over each
    element's own constraints (``cap``, default ``H``, for an element without constraints; ``-inf`` outside the box)."""
    cap = float(fs.space.shape[0] if cap is None else cap)
    with torch.no_grad():
        values = exact_values(fs, theta)
        own = own_constraints(fs).expand_as(values)
        worst = torch.where(own, values, torch.full_like(values, -cap)).amax(-1) if values.shape[-1] else \
            torch.full(values.shape[:-1], -cap, dtype=torch.float64, device=values.device)
        slack = torch.minimum(-worst, torch.full_like(worst, cap))
        inside = fs.space.contains(theta, 0.0)
    return torch.where(inside, slack, torch.full_like(slack, -float("inf")))


@dataclass(frozen=True, eq=False)
class SlackProblem:
    """The Slater LP of ``source`` as ``min <objective, r'>`` over ``feasible_set`` (see the module docstring).

    Attributes:
        feasible_set: ``F'``, rewards ``(H + 1, S', A)`` (``S' = max(S, 2)``), parameters ``(k',)``.
        objective: ``c' (*batch, H + 1, S', A)``, ``-1`` on the slack.
        source: the original feasible set.
        lower, cap: the box of the slack ``xi``.
    """

    feasible_set: FeasibleSet
    objective: Tensor
    source: FeasibleSet
    lower: float
    cap: float

    def theta(self, theta_ext: Tensor) -> Tensor:
        """The original parameters ``(*E, k)`` of parameters ``theta_ext (*E, k')`` of ``F'``."""
        space = self.source.space
        if space.features is not None:
            return theta_ext[..., : space.dim]
        H, S, A = space.shape
        S2 = self.feasible_set.space.shape[1]
        return theta_ext.reshape(*theta_ext.shape[:-1], H + 1, S2, A)[..., :H, :S, :].reshape(*theta_ext.shape[:-1], -1)

    def slack(self, theta_ext: Tensor) -> Tensor:
        """The slack variable ``xi (*E,)`` of parameters ``theta_ext (*E, k')``."""
        return theta_ext[..., _slack_index(self.source.space, self.feasible_set.space.shape[1])]

    def embed(self, theta: Tensor, xi: Tensor | float) -> Tensor:
        """Parameters ``(*E, k')`` of ``F'`` for ``theta (*E, k)`` and slack ``xi`` (the other stage-``H`` rewards at
        their box's lower end): feasible in ``F'`` exactly when ``theta`` has slack ``>= xi`` in ``F``."""
        space2, space = self.feasible_set.space, self.source.space
        xi = torch.as_tensor(xi, dtype=theta.dtype, device=theta.device).expand(theta.shape[:-1])
        if space.features is not None:
            return torch.cat([theta, xi.unsqueeze(-1)], -1)
        H, S, A = space.shape
        out = space2.lower.expand(*theta.shape[:-1], -1).clone()
        grid = out.view(*theta.shape[:-1], H + 1, space2.shape[1], A)
        grid[..., :H, :S, :] = theta.reshape(*theta.shape[:-1], H, S, A)
        out[..., _slack_index(space, space2.shape[1])] = xi
        return out


def _slack_index(space: RewardSpace, S2: int) -> int:
    """Index of ``xi`` among the parameters of ``F'``: the extra feature, or the reward ``(H, s*, 0)``."""
    if space.features is not None:
        return space.dim
    H, _, A = space.shape
    return H * S2 * A


def slack_problem(fs: FeasibleSet, *, cap: float | None = None) -> SlackProblem:
    """The Slater LP of ``fs`` (single or a stacked batch) as a bound problem (see the module docstring)."""
    H, S, A = fs.space.shape
    cap = float(H if cap is None else cap)
    S2 = max(S, 2)
    centre = fs.space.center().expand(*fs.batch_shape, fs.space.dim)
    start = exact_slack(fs, centre, cap)
    lower = min(0.0, float(start.min())) if start.numel() else 0.0
    space2 = _space(fs.space, S2, lower, cap)
    own = own_constraints(fs)
    tensors = _tensors(fs, S2, own)
    labels = fs.labels if fs.batch_shape == () else None
    fs2 = FeasibleSet.from_tensors(space2, tensors, labels)
    c2 = torch.zeros(*fs.batch_shape, H + 1, S2, A, dtype=fs.space.dtype, device=fs.space.device)
    c2[..., H, 0, 0] = -1.0
    return SlackProblem(feasible_set=fs2, objective=c2, source=fs, lower=lower, cap=cap)


def _space(space: RewardSpace, S2: int, lower: float, cap: float) -> RewardSpace:
    """The reward space of ``F'``: one more stage (and a state when ``S = 1``), one more parameter ``xi``."""
    H, S, A = space.shape
    dt, dev = space.dtype, space.device
    if space.features is not None:
        k = space.dim
        phi = torch.zeros(H + 1, S2, A, k + 1, dtype=dt, device=dev)
        phi[:H, :S, :, :k] = space.features
        phi[H, 0, :, k] = 1.0
        lo = torch.cat([space.lower, torch.tensor([lower], dtype=dt, device=dev)])
        hi = torch.cat([space.upper, torch.tensor([cap], dtype=dt, device=dev)])
        return RewardSpace.linear(phi, lower=lo, upper=hi)
    lo = torch.zeros(H + 1, S2, A, dtype=dt, device=dev)
    hi = torch.zeros(H + 1, S2, A, dtype=dt, device=dev)
    lo[:H, :S] = space.lower.reshape(H, S, A)
    hi[:H, :S] = space.upper.reshape(H, S, A)
    lo[H, 0, :] = lower
    hi[H, 0, :] = lower
    hi[H, 0, 0] = cap
    return RewardSpace.tabular(H + 1, S2, A, lower=lo, upper=hi, dtype=dt, device=dev)


def _tensors(fs: FeasibleSet, S2: int, own: Tensor) -> ConstraintTensors:
    """The constraint tensors of ``F'``: every own constraint gains ``+ xi``, padding rows stay null."""
    H, S, A = fs.space.shape
    t = fs.tensors
    batch = fs.batch_shape
    mD, _, mP, _ = fs.counts
    own_blocks = dict(zip((b.name for b in BLOCKS), torch.split(own, list(fs.counts), dim=-1)))
    dt, dev = fs.space.dtype, fs.space.device
    # demonstrations: stage H - 1 moves to s* = 0, the expert has no mass on stage H
    P = torch.zeros(mD, H + 1, S2, A, S2, dtype=dt, device=dev)
    P[..., 0] = 1.0
    if H > 1:
        P[:, : H - 1, :S, :, :] = 0.0
        P[:, : H - 1, :S, :, :S] = t.demo_transitions[:, : H - 1]
    initial = torch.zeros(mD, S2, dtype=dt, device=dev)
    initial[:, :S] = t.demo_initial
    expert = torch.zeros(mD, H + 1, S2, A, dtype=dt, device=dev)
    expert[:, :H, :S] = t.demo_expert
    # a bad demonstration (sign -1) evaluates J*(-r') + <d^E, r'>: the optimal path goes to s0 = 1 (reward 0) at
    # stage H and the expert term carries the slack instead, <d^E, r'> gaining r'(H, s* = 0, 0) = xi
    bad = t.demo_sign < 0
    if bool(bad.any()):
        P[bad, H - 1] = 0.0
        P[bad, H - 1, ..., 1] = 1.0
        expert[bad, H, 0, 0] = 1.0
    # trajectory comparisons: re-index to (H + 1, S', A), append stage H
    pref, rej = _reindex(t.tc_preferred, S, S2, A), _reindex(t.tc_rejected, S, S2, A)
    end_zero = H * S2 * A + A  # (H, s0 = 1, 0): reward 0
    end_xi = H * S2 * A  # (H, s* = 0, 0): reward xi
    own_tc = own_blocks["tc"].unsqueeze(-1)
    pref = torch.cat([pref, torch.full_like(pref[..., :1], end_zero)], -1)
    rej = torch.cat([rej, torch.where(own_tc, torch.full_like(rej[..., :1], end_xi),
                                      torch.full_like(rej[..., :1], end_zero))], -1)
    n_rewards = (batch[0] if batch else 1) * (H + 1) * S2 * A
    index_dtype = torch.int32 if n_rewards < 2 ** 31 else torch.int64
    # policy comparisons: the coefficient 1 on (H, s*, 0)
    pc = torch.zeros(*batch, mP, H + 1, S2, A, dtype=dt, device=dev)
    pc[..., :H, :S, :] = t.pc_coef
    pc[..., H, 0, 0] = own_blocks["pc"].to(dt)
    return ConstraintTensors(
        demo_transitions=P, demo_initial=initial, demo_expert=expert, demo_t=t.demo_t, demo_sign=t.demo_sign,
        tc_preferred=pref.to(index_dtype), tc_rejected=rej.to(index_dtype), tc_t=t.tc_t,
        pc_coef=pc, pc_t=t.pc_t, lf_coef=_linear_rows(fs, S2, own_blocks["lf"]), lf_t=t.lf_t)


def _reindex(flat: Tensor, S: int, S2: int, A: int) -> Tensor:
    """Flat indices into ``(H, S, A)`` as indices into ``(H + 1, S2, A)`` (int64)."""
    flat = flat.long()
    if S2 == S:
        return flat
    h, rest = flat // (S * A), flat % (S * A)
    return h * (S2 * A) + rest


def _linear_rows(fs: FeasibleSet, S2: int, own: Tensor) -> Tensor:
    """Linear-feedback rows ``(*batch, mL, k')``: the original row, and 1 on ``xi`` (0 on padding rows)."""
    space = fs.space
    coef = fs.tensors.lf_coef
    one = own.to(coef.dtype).unsqueeze(-1)
    if space.features is not None:
        return torch.cat([coef, one], -1)
    H, S, A = space.shape
    out = torch.zeros(*coef.shape[:-1], H + 1, S2, A, dtype=coef.dtype, device=coef.device)
    out[..., :H, :S, :] = coef.reshape(*coef.shape[:-1], H, S, A)
    out = out.reshape(*coef.shape[:-1], (H + 1) * S2 * A)
    out[..., _slack_index(space, S2)] = one.squeeze(-1)
    return out
