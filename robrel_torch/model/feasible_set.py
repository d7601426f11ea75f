"""The feasible set: the reward box intersected with every feedback constraint, as stacked tensors.

Constraints are ordered ``[demonstrations, trajectory comparisons, policy comparisons]`` and
written ``g_i(theta) <= 0`` with ``g_i = (feedback quantity) - t_i``.  Storage:

- demonstrations (shared by every element of a batch): transitions ``(mD, H, S, A, S)``,
  initial ``(mD, S)``, expert occupancies ``(mD, H, S, A)``, thresholds ``(mD,)``;
- trajectory comparisons: flat indices into the reward ``(*batch, mT, H)`` (preferred and
  rejected; int32 while the batch's rewards have fewer than ``2**31`` entries) and thresholds
  ``(*batch, mT)``: ``O(mT H)`` memory;
- policy comparisons: coefficients ``d^rej - d^pref`` ``(*batch, mP, H, S, A)`` and
  thresholds ``(*batch, mP)``.

A single feasible set has ``batch_shape == ()``; :meth:`FeasibleSet.stack` builds a batch
``(B,)`` of sets that share their reward space and demonstrations (padding the comparisons
of smaller sets with null constraints ``0 <= 0``), so that B audits are solved as one.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from ..errors import InputDataError
from .feedback import Demonstration, PolicyComparison, TrajectoryComparison, TrajectoryComparisons
from .mdp import optimal_return
from .rewards import RewardSpace
from .sparse_dynamics import SparseTransitions, auto_dynamics

__all__ = ["FeasibleSet"]


def _index_dtype(n: int) -> torch.dtype:
    """int32 for flat reward indices below ``2**31`` (half the memory of 10^5 comparisons), else int64."""
    return torch.int32 if n < 2 ** 31 else torch.int64


class FeasibleSet:
    """Reward box ∩ feedback constraints.

    Args:
        space: the reward space (tabular box or linear features with a box on theta).
        demonstrations: ``t``-suboptimal experts (each in its own MDP with the space's ``(H, S, A)``).
        trajectory_comparisons: a :class:`TrajectoryComparisons` batch or a sequence of
            :class:`TrajectoryComparison`.
        policy_comparisons: sequence of :class:`PolicyComparison`.
        labels: one readable name per constraint, in the order above (defaults
            ``"demonstration 1"``, ``"trajectory comparison 1"``, ``"policy comparison 1"``...).

    The tensors live on ``space.device`` with ``space.dtype``.
    """

    def __init__(
        self,
        space: RewardSpace,
        demonstrations: Sequence[Demonstration] = (),
        trajectory_comparisons: TrajectoryComparisons | Sequence[TrajectoryComparison] = (),
        policy_comparisons: Sequence[PolicyComparison] = (),
        labels: Sequence[str] | None = None,
    ) -> None:
        H, S, A = space.shape
        dt, dev = space.dtype, space.device
        self.space = space
        for i, d in enumerate(demonstrations):
            if not isinstance(d, Demonstration):
                raise InputDataError(f"demonstration {i + 1}: expected a Demonstration, got {type(d).__name__}")
            if d.mdp.shape != space.shape:
                raise InputDataError(
                    f"demonstration {i + 1}: its MDP has (H, S, A)={d.mdp.shape}, the reward space {space.shape}"
                )
        self.demo_transitions = torch.stack([d.mdp.transitions for d in demonstrations]).to(dev, dt) \
            if demonstrations else torch.zeros(0, H, S, A, S, dtype=dt, device=dev)
        self.demo_initial = torch.stack([d.mdp.initial for d in demonstrations]).to(dev, dt) \
            if demonstrations else torch.zeros(0, S, dtype=dt, device=dev)
        self.demo_expert = torch.stack([d.expert_occupancy for d in demonstrations]).to(dev, dt) \
            if demonstrations else torch.zeros(0, H, S, A, dtype=dt, device=dev)
        self.demo_t = torch.tensor([d.t for d in demonstrations], dtype=dt, device=dev)

        if not isinstance(trajectory_comparisons, TrajectoryComparisons):
            for i, c in enumerate(trajectory_comparisons):
                if not isinstance(c, TrajectoryComparison):
                    raise InputDataError(f"trajectory comparison {i + 1}: expected a TrajectoryComparison")
            trajectory_comparisons = TrajectoryComparisons.from_list(list(trajectory_comparisons), H)
        mD = len(demonstrations)
        default_labels = (
            [f"demonstration {i + 1}" for i in range(mD)]
            + [f"trajectory comparison {i + 1}" for i in range(len(trajectory_comparisons))]
            + [f"policy comparison {i + 1}" for i in range(len(policy_comparisons))]
        )
        if labels is not None and len(labels) != len(default_labels):
            raise InputDataError(f"labels: expected {len(default_labels)} labels, got {len(labels)}")
        self.labels: tuple[str, ...] = tuple(labels) if labels is not None else tuple(default_labels)
        trajectory_comparisons.check_indices(space.shape, self.labels[mD:mD + len(trajectory_comparisons)])
        pref, rej = trajectory_comparisons.flat_indices(space.shape)
        dt_idx = _index_dtype(H * S * A)
        self.tc_preferred = pref.to(dev, dt_idx)
        self.tc_rejected = rej.to(dev, dt_idx)
        self.tc_t = trajectory_comparisons.t.to(dev, dt)

        for i, c in enumerate(policy_comparisons):
            if not isinstance(c, PolicyComparison):
                raise InputDataError(f"policy comparison {i + 1}: expected a PolicyComparison")
            if tuple(c.preferred_occupancy.shape) != space.shape:
                raise InputDataError(
                    f"policy comparison {i + 1}: occupancies have shape {tuple(c.preferred_occupancy.shape)}, "
                    f"expected {space.shape}"
                )
        self.pc_coef = torch.stack(
            [(c.rejected_occupancy - c.preferred_occupancy) for c in policy_comparisons]
        ).to(dev, dt) if policy_comparisons else torch.zeros(0, H, S, A, dtype=dt, device=dev)
        self.pc_t = torch.tensor([c.t for c in policy_comparisons], dtype=dt, device=dev)
        self.batch_shape: tuple[int, ...] = ()
        self.block_sizes: tuple[tuple[int, int], ...] = ()

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def _from_tensors(cls, space: RewardSpace, tensors: dict[str, Tensor], labels, batch_shape) -> "FeasibleSet":
        obj = cls.__new__(cls)
        obj.space = space
        for name, value in tensors.items():
            setattr(obj, name, value)
        obj.labels = labels
        obj.batch_shape = batch_shape
        obj.block_sizes = ()
        return obj

    def _tensors(self) -> dict[str, Tensor]:
        names = ("demo_transitions", "demo_initial", "demo_expert", "demo_t", "tc_preferred", "tc_rejected",
                 "tc_t", "pc_coef", "pc_t")
        return {n: getattr(self, n) for n in names}

    @classmethod
    def stack(cls, sets: Sequence["FeasibleSet"]) -> "FeasibleSet":
        """A batch ``(B,)`` of single feasible sets with the same space and demonstrations.

        Comparisons are padded to the largest count with null constraints (value exactly 0,
        never active).  ``labels`` becomes a tuple of per-set label tuples.
        """
        if not sets:
            raise InputDataError("FeasibleSet.stack: no feasible set given")
        first = sets[0]
        for i, s in enumerate(sets):
            if s.batch_shape != ():
                raise InputDataError("FeasibleSet.stack: sets must not be batched already")
            if s.space is not first.space and not (
                s.space.shape == first.space.shape and torch.equal(s.space.lower, first.space.lower)
                and torch.equal(s.space.upper, first.space.upper)
                and (s.space.features is None) == (first.space.features is None)
                and (s.space.features is None or torch.equal(s.space.features, first.space.features))
            ):
                raise InputDataError(f"FeasibleSet.stack: set {i} has a different reward space")
            same_demo = s.demo_t.shape == first.demo_t.shape and all(
                torch.equal(getattr(s, n), getattr(first, n))
                for n in ("demo_transitions", "demo_initial", "demo_expert", "demo_t")
            )
            if not same_demo:
                raise InputDataError(f"FeasibleSet.stack: set {i} has different demonstrations")
        mT = max(int(s.tc_t.shape[0]) for s in sets)
        mP = max(int(s.pc_t.shape[0]) for s in sets)

        def pad(x: Tensor, n: int, fill: float | int = 0) -> Tensor:
            extra = n - x.shape[0]
            if extra == 0:
                return x
            return torch.cat([x, torch.full((extra, *x.shape[1:]), fill, dtype=x.dtype, device=x.device)])

        tensors = {n: getattr(first, n) for n in ("demo_transitions", "demo_initial", "demo_expert", "demo_t")}
        H, S, A = first.space.shape
        dt_idx = _index_dtype(len(sets) * H * S * A)
        tensors["tc_preferred"] = torch.stack([pad(s.tc_preferred, mT) for s in sets]).to(dt_idx)
        tensors["tc_rejected"] = torch.stack([pad(s.tc_rejected, mT) for s in sets]).to(dt_idx)
        tensors["tc_t"] = torch.stack([pad(s.tc_t, mT) for s in sets])
        tensors["pc_coef"] = torch.stack([pad(s.pc_coef, mP) for s in sets])
        tensors["pc_t"] = torch.stack([pad(s.pc_t, mP) for s in sets])
        labels = tuple(s.labels for s in sets)
        out = cls._from_tensors(first.space, tensors, labels, (len(sets),))
        out.block_sizes = tuple((s.n_trajectory_comparisons, s.n_policy_comparisons) for s in sets)
        return first._share_dynamics(out)

    def __getitem__(self, b: int) -> "FeasibleSet":
        """Element ``b`` of a batch, without its padding constraints."""
        if self.batch_shape == ():
            raise IndexError("not a batch of feasible sets")
        mT_b, mP_b = self.block_sizes[b]
        tensors = {n: getattr(self, n) for n in ("demo_transitions", "demo_initial", "demo_expert", "demo_t")}
        tensors["tc_preferred"] = self.tc_preferred[b, :mT_b]
        tensors["tc_rejected"] = self.tc_rejected[b, :mT_b]
        tensors["tc_t"] = self.tc_t[b, :mT_b]
        tensors["pc_coef"] = self.pc_coef[b, :mP_b]
        tensors["pc_t"] = self.pc_t[b, :mP_b]
        return self._share_dynamics(FeasibleSet._from_tensors(self.space, tensors, self.labels[b], ()))

    def constraint_labels(self, b: int | None = None) -> tuple[str | None, ...]:
        """Label of each of the ``n`` stacked constraints (``None`` for padding) of element ``b`` of a batch."""
        if self.batch_shape == ():
            return self.labels
        if b is None:
            raise InputDataError("constraint_labels: a batch needs the element index b")
        mD = self.n_demonstrations
        mT_b, mP_b = self.block_sizes[b]
        lab = self.labels[b]
        out: list[str | None] = list(lab[:mD])
        out += list(lab[mD:mD + mT_b]) + [None] * (self.n_trajectory_comparisons - mT_b)
        out += list(lab[mD + mT_b:]) + [None] * (self.n_policy_comparisons - mP_b)
        return tuple(out)

    def with_feedback(
        self,
        demonstrations: Sequence[Demonstration] = (),
        trajectory_comparisons: TrajectoryComparisons | Sequence[TrajectoryComparison] = (),
        policy_comparisons: Sequence[PolicyComparison] = (),
        labels: Sequence[str] | None = None,
    ) -> "FeasibleSet":
        """A new single feasible set with more feedback appended (this one is unchanged)."""
        if self.batch_shape != ():
            raise InputDataError("with_feedback: not available on a batch of feasible sets")
        return self.concat(FeasibleSet(self.space, demonstrations, trajectory_comparisons, policy_comparisons, labels))

    def concat(self, extra: "FeasibleSet") -> "FeasibleSet":
        """A new single feasible set with ``extra``'s constraints appended to each block (same space)."""
        if self.batch_shape != () or extra.batch_shape != ():
            raise InputDataError("concat: not available on batches of feasible sets")
        mD, mT = self.n_demonstrations, self.n_trajectory_comparisons
        eD, eT = extra.n_demonstrations, extra.n_trajectory_comparisons
        tensors = {n: torch.cat([x, getattr(extra, n).to(x.device)]) if getattr(extra, n).shape[0] else x
                   for n, x in self._tensors().items()}
        labels = (tuple(self.labels[:mD]) + tuple(extra.labels[:eD]) + tuple(self.labels[mD:mD + mT])
                  + tuple(extra.labels[eD:eD + eT]) + tuple(self.labels[mD + mT:]) + tuple(extra.labels[eD + eT:]))
        return self._share_dynamics(FeasibleSet._from_tensors(self.space, tensors, labels, ()))

    def with_thresholds(self, delta: Tensor) -> "FeasibleSet":
        """A new single feasible set with every threshold raised: ``t_i + delta_i``, ``delta (n,)`` (a relaxation if ``>= 0``)."""
        if self.batch_shape != ():
            raise InputDataError("with_thresholds: not available on a batch of feasible sets")
        delta = torch.as_tensor(delta, dtype=self.space.dtype, device=self.space.device).reshape(-1)
        if delta.shape != (self.n_constraints,):
            raise InputDataError(f"with_thresholds: expected {self.n_constraints} values, got {delta.shape[0]}")
        mD, mT = self.n_demonstrations, self.n_trajectory_comparisons
        tensors = dict(self._tensors())
        tensors["demo_t"] = self.demo_t + delta[:mD]
        tensors["tc_t"] = self.tc_t + delta[mD:mD + mT]
        tensors["pc_t"] = self.pc_t + delta[mD + mT:]
        return self._share_dynamics(FeasibleSet._from_tensors(self.space, tensors, self.labels, ()))

    # ------------------------------------------------------------------ dynamics
    @property
    def demo_dynamics(self) -> "Tensor | SparseTransitions":
        """The demonstrations' transitions ``(mD, H, S, A, S)`` in the storage chosen from their density.

        :func:`~robrel_torch.model.sparse_dynamics.auto_dynamics`: :class:`SparseTransitions` (``O(nnz)``
        backward induction and occupancy passes) when every ``(h, s, a)`` has at most ``S / 8``
        successors and ``S >= 64``, else the dense tensor.  Computed once and cached while
        ``demo_transitions`` is the same tensor; every solver and constraint evaluation uses it.
        """
        cached = self.__dict__.get("_demo_dynamics")
        if cached is None or cached[0] is not self.demo_transitions:
            cached = (self.demo_transitions, auto_dynamics(self.demo_transitions))
            self.__dict__["_demo_dynamics"] = cached
        return cached[1]

    def with_dynamics(self, sparse: bool | None) -> "FeasibleSet":
        """The same feasible set with the transitions' storage forced: ``True`` sparse
        (:class:`SparseTransitions`), ``False`` dense, ``None`` chosen from the density.

        Values are unchanged (both storages are exact); only the cost of the backward-induction
        and occupancy passes differs.  The tensors are shared, not copied.
        """
        out = FeasibleSet._from_tensors(self.space, self._tensors(), self.labels, self.batch_shape)
        out.block_sizes = self.block_sizes
        P = self.demo_transitions
        if sparse is None:
            return self._share_dynamics(out)
        dyn = SparseTransitions.from_dense(P) if sparse and P.numel() else P
        out.__dict__["_demo_dynamics"] = (P, dyn)
        return out

    def _share_dynamics(self, other: "FeasibleSet") -> "FeasibleSet":
        """Give ``other`` this set's cached dynamics when both hold the same transition tensor."""
        cached = self.__dict__.get("_demo_dynamics")
        if cached is not None and other.demo_transitions is cached[0]:
            other.__dict__["_demo_dynamics"] = cached
        return other

    # ------------------------------------------------------------------ sizes
    @property
    def n_demonstrations(self) -> int:
        return int(self.demo_t.shape[0])

    @property
    def n_trajectory_comparisons(self) -> int:
        return int(self.tc_t.shape[-1])

    @property
    def n_policy_comparisons(self) -> int:
        return int(self.pc_t.shape[-1])

    @property
    def n_constraints(self) -> int:
        return self.n_demonstrations + self.n_trajectory_comparisons + self.n_policy_comparisons

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "FeasibleSet":
        space = self.space.to(device=device, dtype=dtype)
        tensors = {}
        for n, x in self._tensors().items():
            tensors[n] = x.to(device=device) if not x.is_floating_point() else x.to(device=device, dtype=dtype)
        out = FeasibleSet._from_tensors(space, tensors, self.labels, self.batch_shape)
        out.block_sizes = self.block_sizes
        return out

    # ------------------------------------------------------------------ evaluation
    def _flat(self, theta: Tensor) -> tuple[Tensor, tuple[int, ...]]:
        """Reward of ``theta (*E, *batch, k)`` as ``(E, B, H*S*A)`` plus the leading shape ``(*E, *batch)``."""
        if theta.shape[-1] != self.space.dim:
            raise InputDataError(f"theta: expected last dimension {self.space.dim}, got {tuple(theta.shape)}")
        nb = len(self.batch_shape)
        if tuple(theta.shape[theta.dim() - 1 - nb:theta.dim() - 1]) != self.batch_shape:
            raise InputDataError(f"theta: expected shape (*E, {', '.join(map(str, self.batch_shape))}, k), "
                                 f"got {tuple(theta.shape)}")
        lead = tuple(theta.shape[:-1])
        r = self.space.reward(theta)
        H, S, A = self.space.shape
        B = self.batch_shape[0] if nb else 1
        return r.reshape(-1, B, H * S * A), lead

    def values(self, theta: Tensor) -> Tensor:
        """Constraint values ``g(theta) (*E, *batch, n)``; ``<= 0`` means satisfied.

        Differentiable in ``theta (*E, *batch, k)`` (the demonstration term through
        :func:`~robrel_torch.model.mdp.optimal_return`), so ``relu(values).sum()`` is a usable
        penalty in a training loop.
        """
        return self._evaluate(theta, None)

    def jvp(self, theta: Tensor, w: Tensor) -> Tensor:
        """Jacobian-vector product ``J(theta) w (*E, *batch, n)``, the demonstration rows at theta's optimal policy."""
        H, S, A = self.space.shape
        B = self.batch_shape[0] if self.batch_shape else 1
        occ = None
        if self.n_demonstrations:
            with torch.no_grad():
                r = self.space.reward(theta).reshape(-1, B, 1, H, S, A)
                _, occ = optimal_return(r, self.demo_dynamics, self.demo_initial)
        return self._evaluate(w, occ, thresholds=False)

    def _global_tc_indices(self) -> tuple[Tensor, Tensor]:
        """Trajectory-comparison indices ``(B, mT, H)`` into the flattened batch of rewards ``(B * H*S*A,)``."""
        H, S, A = self.space.shape
        B = self.batch_shape[0] if self.batch_shape else 1
        if B == 1:
            return self.tc_preferred.reshape(1, -1, H), self.tc_rejected.reshape(1, -1, H)
        cached = self.__dict__.get("_tc_global")
        if cached is None or cached[0] is not self.tc_preferred or cached[1] is not self.tc_rejected:
            offs = (torch.arange(B, device=self.tc_preferred.device, dtype=self.tc_preferred.dtype)
                    * (H * S * A)).view(B, 1, 1)
            cached = (self.tc_preferred, self.tc_rejected,
                      self.tc_preferred.reshape(B, -1, H) + offs, self.tc_rejected.reshape(B, -1, H) + offs)
            self.__dict__["_tc_global"] = cached
        return cached[2], cached[3]

    def _evaluate(self, theta: Tensor, demo_occ: Tensor | None, thresholds: bool = True) -> Tensor:
        rf, lead = self._flat(theta)
        E, B, X = rf.shape
        H, S, A = self.space.shape
        z = 1.0 if thresholds else 0.0
        parts = []
        if self.n_demonstrations:
            if demo_occ is None:
                r = rf.reshape(E, B, 1, H, S, A)
                jstar, _ = optimal_return(r, self.demo_dynamics, self.demo_initial)  # (E, B, mD)
            else:
                jstar = (rf.reshape(E, B, 1, X) * demo_occ.reshape(-1, B, self.n_demonstrations, X)).sum(-1)
            expert = torch.einsum("ebx,dx->ebd", rf, self.demo_expert.reshape(-1, X))
            parts.append(jstar - expert - z * self.demo_t)
        if self.n_trajectory_comparisons:
            pref, rej = self._global_tc_indices()
            flat = rf.reshape(E, B * X)
            parts.append(_ReturnDifferences.apply(flat, rej, pref) - z * self.tc_t.reshape(B, -1))
        if self.n_policy_comparisons:
            coef = self.pc_coef.reshape(B, -1, X)
            parts.append(torch.einsum("ebx,bpx->ebp", rf, coef) - z * self.pc_t.reshape(B, -1))
        if not parts:
            return rf.new_zeros(*lead, 0)
        return torch.cat(parts, dim=-1).reshape(*lead, -1)

    def violation(self, theta: Tensor) -> Tensor:
        """``(*E, *batch)`` largest constraint violation ``max(0, max_i g_i(theta))`` (0 without constraints)."""
        v = self.values(theta)
        if v.shape[-1] == 0:
            return v.new_zeros(v.shape[:-1])
        return v.max(-1).values.clamp_min(0)

    def contains(self, theta: Tensor, tol: float = 1e-6) -> Tensor:
        """``(*E, *batch)`` bool: ``theta`` is in the box and every constraint holds, both up to ``tol``."""
        with torch.no_grad():
            return (self.violation(theta) <= tol) & self.space.contains(theta, tol)

    def gradient_norms(self, theta: Tensor) -> Tensor:
        """``(*batch, n)`` Euclidean norms of each constraint's (sub)gradient in theta-space at ``theta (*batch, k)``.

        Exact for the linear constraints; for demonstrations, at the greedy optimal policy of ``theta``.
        """
        H, S, A = self.space.shape
        X = H * S * A
        B = self.batch_shape[0] if self.batch_shape else 1
        parts = []
        with torch.no_grad():
            if self.n_demonstrations:
                r = self.space.reward(theta).reshape(B, 1, H, S, A)
                _, occ = optimal_return(r, self.demo_dynamics, self.demo_initial)  # (B, mD, H, S, A)
                g = self.space.pullback(occ - self.demo_expert)
                parts.append(torch.linalg.vector_norm(g, dim=-1))
            if self.n_trajectory_comparisons:
                pref = self.tc_preferred.reshape(B, -1, H)
                rej = self.tc_rejected.reshape(B, -1, H)
                if self.space.features is None:
                    parts.append(((pref != rej).sum(-1).to(self.space.dtype) * 2).sqrt())
                else:
                    phi = self.space.features.reshape(X, -1)
                    g = phi[rej].sum(-2) - phi[pref].sum(-2)
                    parts.append(torch.linalg.vector_norm(g, dim=-1))
            if self.n_policy_comparisons:
                g = self.space.pullback(self.pc_coef.reshape(B, -1, H, S, A))
                parts.append(torch.linalg.vector_norm(g, dim=-1))
        if not parts:
            return torch.zeros(*self.batch_shape, 0, dtype=self.space.dtype, device=self.space.device)
        return torch.cat(parts, dim=-1).reshape(*self.batch_shape, -1)

    def comparison_rows(self) -> tuple[Tensor, Tensor]:
        """Dense theta-space rows of the comparison constraints: ``(*batch, mT + mP, k)`` and rhs ``(*batch, mT + mP)``.

        ``g_i(theta) = <row_i, theta> - rhs_i`` for every trajectory and policy comparison (the
        demonstrations are not linear).  Memory ``O((mT + mP) k)``: for small problems only.
        """
        H, S, A = self.space.shape
        X = H * S * A
        B = self.batch_shape[0] if self.batch_shape else 1
        dt, dev = self.space.dtype, self.space.device
        mT = self.n_trajectory_comparisons
        tc = torch.zeros(B, mT, X, dtype=dt, device=dev)
        if mT:
            ones = torch.ones(B, mT, H, dtype=dt, device=dev)
            tc.scatter_add_(-1, self.tc_rejected.reshape(B, mT, H).long(), ones)
            tc.scatter_add_(-1, self.tc_preferred.reshape(B, mT, H).long(), -ones)
        rows = torch.cat([tc, self.pc_coef.reshape(B, -1, X)], 1)
        rows = self.space.pullback(rows.reshape(B, -1, H, S, A))
        rhs = torch.cat([self.tc_t.reshape(B, -1), self.pc_t.reshape(B, -1)], -1)
        return rows.reshape(*self.batch_shape, -1, self.space.dim), rhs.reshape(*self.batch_shape, -1)

    def expert_optimal_occupancy(self, theta: Tensor) -> Tensor:
        """``(mD, H, S, A)`` occupancy of each demonstration MDP's greedy optimal policy for ``theta (k,)``."""
        r = self.space.reward(theta)
        _, occ = optimal_return(r.unsqueeze(0), self.demo_dynamics, self.demo_initial)
        return occ

    def __repr__(self) -> str:
        return (f"FeasibleSet(shape={self.space.shape}, k={self.space.dim}, batch={self.batch_shape}, "
                f"demonstrations={self.n_demonstrations}, trajectory_comparisons={self.n_trajectory_comparisons}, "
                f"policy_comparisons={self.n_policy_comparisons})")


#: Comparisons per chunk in :class:`_ReturnDifferences` (bounds its temporaries to ``E * CHUNK * H`` values;
#: 10^5 comparisons, H = 50: peak growth 16 MB at 1024 vs 74 MB at 4096, and no slower).
RETURN_CHUNK = 1024


class _ReturnDifferences(torch.autograd.Function):
    """``G(rejected) - G(preferred)`` for index tensors: forward gathers, backward ``index_add``, both chunked.

    Inputs: ``flat (E, N)`` rewards, ``rej``/``pref`` ``(B, m, H)`` indices into ``N``; output ``(E, B, m)``.
    Temporaries are ``O(E * RETURN_CHUNK * H)``: ``10^5`` comparisons with ``H = 50`` never build an
    ``(E, B, m, H)`` tensor.
    """

    @staticmethod
    def forward(flat: Tensor, rej: Tensor, pref: Tensor) -> Tensor:  # type: ignore[override]
        E = flat.shape[0]
        B, m, _ = rej.shape
        out = flat.new_empty(E, B, m)
        for a in range(0, m, RETURN_CHUNK):
            b = min(m, a + RETURN_CHUNK)
            out[:, :, a:b] = flat[:, rej[:, a:b].long()].sum(-1) - flat[:, pref[:, a:b].long()].sum(-1)
        return out

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:  # type: ignore[override]
        flat, rej, pref = inputs
        ctx.save_for_backward(rej, pref)
        ctx.flat_shape = flat.shape

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: Tensor):  # type: ignore[override]
        rej, pref = ctx.saved_tensors
        E, N = ctx.flat_shape
        B, m, H = rej.shape
        grad = grad_out.new_zeros(E, N)
        for a in range(0, m, RETURN_CHUNK):
            b = min(m, a + RETURN_CHUNK)
            g = grad_out[:, :, a:b, None].expand(E, B, b - a, H).reshape(E, -1)
            # int64 chunks: index_add_ with int32 indices is ~10x slower on CPU (torch 2.13)
            grad.index_add_(1, rej[:, a:b].reshape(-1).long(), g)
            grad.index_add_(1, pref[:, a:b].reshape(-1).long(), -g)
        return grad, None, None
