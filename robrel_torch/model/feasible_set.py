"""The feasible set: the reward box intersected with every feedback constraint, as stacked tensors.

Constraints are ordered ``[demonstrations, trajectory comparisons, policy comparisons, linear
feedback]`` and written ``g_i(theta) <= 0`` with ``g_i = (feedback quantity) - t_i``.  Their
tensors live in one frozen :class:`~robrel_torch.model.constraint_tensors.ConstraintTensors`
(``fs.tensors``; each is also read as an attribute, ``fs.tc_t``):

- demonstrations (shared by every element of a batch): transitions ``(mD, H, S, A, S)``,
  initial ``(mD, S)``, expert occupancies ``(mD, H, S, A)``, thresholds ``(mD,)`` and signs
  ``(mD,)`` (``+1`` experts, ``-1`` bad demonstrations: ``J*(sign r) - <d^E, sign r> <= t``);
- trajectory comparisons: flat indices into the reward ``(*batch, mT, H)`` (preferred and
  rejected; int32 while the batch's rewards have fewer than ``2**31`` entries) and thresholds
  ``(*batch, mT)``: ``O(mT H)`` memory;
- policy comparisons: coefficients ``alpha d^rej - d^pref`` ``(*batch, mP, H, S, A)`` and
  thresholds ``(*batch, mP)``;
- linear feedback: theta-space rows ``(*batch, mL, k)`` and thresholds ``(*batch, mL)``
  (``O(mL k)`` memory, evaluated by one batched matrix product).

A single feasible set has ``batch_shape == ()``; :meth:`FeasibleSet.stack` builds a batch
``(B,)`` of sets that share their reward space and demonstrations (padding the other blocks
of smaller sets with null constraints ``0 <= 0``), so that B audits are solved as one.
A feasible set is immutable: every method returns a new one (sharing unchanged tensors).
"""

from __future__ import annotations

from dataclasses import replace
from functools import cached_property
from typing import Sequence

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from ..errors import InputDataError
from .constraint_tensors import ConstraintTensors, default_labels, split_labels
from .device import check_device
from .feedback import Demonstration, LinearFeedback, PolicyComparison, TrajectoryComparison, TrajectoryComparisons
from .mdp import occupancy, optimal_return
from .rewards import MAX_REWARD, RewardSpace
from .sparse_dynamics import SparseTransitions, auto_dynamics
from .scalar_input import check_real

__all__ = ["FeasibleSet", "LEAST_CHUNK", "require_feasible_set"]

#: :meth:`FeasibleSet.least_values` and the linear-feedback reach check form their dense rows in chunks of at most
#: this many entries (2 MB in float64): on 10^5 rows of 384 (a preference log's embeddings) chunks of 1,024 rows
#: ran the reach check in 20 ms and the support function in 108 ms, against 205 and 529 ms in one pass.
LEAST_CHUNK = 1 << 18

_FIELDS = frozenset(ConstraintTensors.field_names())


def _index_dtype(n: int) -> torch.dtype:
    """int32 for flat reward indices below ``2**31`` (half the memory of 10^5 comparisons), else int64."""
    return torch.int32 if n < 2 ** 31 else torch.int64


# ---------------------------------------------------------------------------------------- blocks from feedback
def _demo_tensors(space: RewardSpace, demonstrations: Sequence[Demonstration]) -> dict[str, Tensor]:
    H, S, A = space.shape
    dt, dev = space.dtype, space.device
    for i, d in enumerate(demonstrations):
        if not isinstance(d, Demonstration):
            raise InputDataError(f"demonstration {i + 1}: expected a Demonstration, got {type(d).__name__}")
        if d.mdp.shape != space.shape:
            raise InputDataError(
                f"demonstration {i + 1}: its MDP has (H, S, A)={d.mdp.shape}, the reward space {space.shape}"
            )

    def stacked(xs: list[Tensor], *shape: int) -> Tensor:
        return torch.stack(xs).to(dev, dt) if xs else torch.zeros(0, *shape, dtype=dt, device=dev)

    return {
        "demo_transitions": stacked([d.mdp.transitions for d in demonstrations], H, S, A, S),
        "demo_initial": stacked([d.mdp.initial for d in demonstrations], S),
        "demo_expert": stacked([d.expert_occupancy for d in demonstrations], H, S, A),
        "demo_t": torch.tensor([d.t for d in demonstrations], dtype=dt, device=dev),
        "demo_sign": torch.tensor([float(d.sign) for d in demonstrations], dtype=dt, device=dev),
    }


def _check_arguments(space: object, demonstrations: object, trajectory_comparisons: object,
                     policy_comparisons: object) -> None:
    """The types of :class:`FeasibleSet`'s arguments (their elements are checked where they are stacked)."""
    if not isinstance(space, RewardSpace):
        raise InputDataError(f"feasible set: space must be a RewardSpace, got {type(space).__name__}")
    lists = (("demonstrations", demonstrations), ("policy_comparisons", policy_comparisons),
             ("trajectory_comparisons", trajectory_comparisons))
    for name, value in lists:
        if isinstance(value, TrajectoryComparisons) and name == "trajectory_comparisons":
            continue
        if not isinstance(value, Sequence) or isinstance(value, (str, bytes)):
            raise InputDataError(f"feasible set: {name} must be a list, got {type(value).__name__}")


def _as_trajectory_comparisons(tc: TrajectoryComparisons | Sequence[TrajectoryComparison],
                               horizon: int) -> TrajectoryComparisons:
    if isinstance(tc, TrajectoryComparisons):
        return tc
    for i, c in enumerate(tc):
        if not isinstance(c, TrajectoryComparison):
            raise InputDataError(f"trajectory comparison {i + 1}: expected a TrajectoryComparison")
    return TrajectoryComparisons.from_list(list(tc), horizon)


def _tc_tensors(space: RewardSpace, tc: TrajectoryComparisons, labels: Sequence[str]) -> dict[str, Tensor]:
    H, S, A = space.shape
    tc.check_indices(space.shape, labels)
    pref, rej = tc.flat_indices(space.shape)
    dt_idx = _index_dtype(H * S * A)
    return {"tc_preferred": pref.to(space.device, dt_idx), "tc_rejected": rej.to(space.device, dt_idx),
            "tc_t": tc.t.to(space.device, space.dtype)}


def _pc_tensors(space: RewardSpace, policy_comparisons: Sequence[PolicyComparison]) -> dict[str, Tensor]:
    dt, dev = space.dtype, space.device
    for i, c in enumerate(policy_comparisons):
        if not isinstance(c, PolicyComparison):
            raise InputDataError(f"policy comparison {i + 1}: expected a PolicyComparison")
        if tuple(c.preferred_occupancy.shape) != space.shape:
            raise InputDataError(
                f"policy comparison {i + 1}: occupancies have shape {tuple(c.preferred_occupancy.shape)}, "
                f"expected {space.shape}"
            )
    coef = torch.stack([c.row() for c in policy_comparisons]).to(dev, dt) \
        if policy_comparisons else torch.zeros(0, *space.shape, dtype=dt, device=dev)
    return {"pc_coef": coef, "pc_t": torch.tensor([c.t for c in policy_comparisons], dtype=dt, device=dev)}


def _lf_tensors(space: RewardSpace, lf: LinearFeedback, labels: Sequence[str]) -> dict[str, Tensor]:
    if not isinstance(lf, LinearFeedback):
        raise InputDataError(f"linear_feedback: expected a LinearFeedback, got {type(lf).__name__}")
    if lf.coefficients.shape[1] != space.dim:
        raise InputDataError(f"linear feedback: coefficients have k={lf.coefficients.shape[1]} columns, "
                             f"the reward space has k={space.dim} parameters")
    _check_row_reach(space, lf.coefficients, labels)
    return {"lf_coef": lf.coefficients.to(space.device, space.dtype), "lf_t": lf.t.to(space.device, space.dtype)}


def _check_row_reach(space: RewardSpace, rows: Tensor, labels: Sequence[str]) -> None:
    """Linear-feedback rows ``(m, k)`` whose left side ``<g_i, theta>`` reaches more than
    :data:`~robrel_torch.model.rewards.MAX_REWARD` over the reward space are refused, as rewards beyond it are: a
    row scaled by 1e15 made HiGHS refuse the LP (a model error), and the first-order solvers square the rows."""
    if not rows.shape[0]:
        return
    step = max(1, LEAST_CHUNK // rows.shape[1])
    reach = torch.cat([space.linear_bound(rows[a:a + step]) for a in range(0, rows.shape[0], step)])
    far = ~(reach <= MAX_REWARD)
    if bool(far.any()):
        i = int(far.nonzero()[0])
        raise InputDataError(f"{labels[i]}: its left side reaches {float(reach[i]):.4g} over the reward space, "
                             f"beyond {MAX_REWARD:g}; rescale the row and its threshold")


def require_feasible_set(fs: object, where: str) -> "FeasibleSet":
    """``fs`` itself when it is a :class:`FeasibleSet`, else an :class:`InputDataError` naming ``where`` (the public
    functions that take one: not an ``AttributeError`` on ``batch_shape`` from deep inside)."""
    if not isinstance(fs, FeasibleSet):
        raise InputDataError(f"{where}: feasible_set must be a FeasibleSet, got {type(fs).__name__}")
    return fs


def _same_space(a: RewardSpace, b: RewardSpace) -> bool:
    return a is b or (
        a.shape == b.shape and a.radius == b.radius and torch.equal(a.lower, b.lower) and torch.equal(a.upper, b.upper)
        and (a.features is None) == (b.features is None)
        and (a.features is None or torch.equal(a.features, b.features))
    )


def _joined(parts: Sequence[Sequence]) -> tuple:
    return tuple(x for part in parts for x in part)


class FeasibleSet:
    """Reward box ∩ feedback constraints.

    Args:
        space: the reward space (tabular box or linear features with a box on theta).
        demonstrations: ``t``-suboptimal experts (each in its own MDP with the space's ``(H, S, A)``).
        trajectory_comparisons: a :class:`TrajectoryComparisons` batch or a sequence of
            :class:`TrajectoryComparison`.
        policy_comparisons: sequence of :class:`PolicyComparison`.
        labels: one readable name per constraint, in the order above (defaults
            ``"demonstration 1"``, ``"trajectory comparison 1"``, ``"policy comparison 1"``,
            ``"linear feedback 1"``...).
        linear_feedback: a :class:`LinearFeedback` of rows ``<g_i, theta> <= t_i`` (``g (mL, k)``).

    The tensors live on ``space.device`` with ``space.dtype``.
    """

    def __init__(
        self,
        space: RewardSpace,
        demonstrations: Sequence[Demonstration] = (),
        trajectory_comparisons: TrajectoryComparisons | Sequence[TrajectoryComparison] = (),
        policy_comparisons: Sequence[PolicyComparison] = (),
        labels: Sequence[str] | None = None,
        *,
        linear_feedback: LinearFeedback | None = None,
    ) -> None:
        _check_arguments(space, demonstrations, trajectory_comparisons, policy_comparisons)
        tc = _as_trajectory_comparisons(trajectory_comparisons, space.shape[0])
        lf = LinearFeedback.empty(space.dim) if linear_feedback is None else linear_feedback
        counts = (len(demonstrations), len(tc), len(policy_comparisons), len(lf))
        default = default_labels(counts)
        if labels is not None and (not isinstance(labels, (list, tuple)) or not all(isinstance(x, str) for x in labels)):
            raise InputDataError(f"labels: expected a list of strings, got {type(labels).__name__}")
        if labels is not None and len(labels) != len(default):
            raise InputDataError(f"labels: expected {len(default)} labels, got {len(labels)}")
        names = tuple(labels) if labels is not None else default
        tensors = ConstraintTensors(
            **_demo_tensors(space, demonstrations), **_tc_tensors(space, tc, split_labels(names, counts)[1]),
            **_pc_tensors(space, policy_comparisons), **_lf_tensors(space, lf, split_labels(names, counts)[3]),
        )
        self._init(space, tensors, names, (), None)

    def _init(self, space: RewardSpace, tensors: ConstraintTensors, labels: tuple, block_sizes: tuple,
              dynamics: "Tensor | SparseTransitions | None") -> None:
        self.space = space
        self.tensors = tensors
        #: one label per constraint (a single set), or one such tuple per element of a batch
        self.labels = labels
        #: per element of a batch, its own count of each block (the rest is padding); ``()`` for a single set
        self.block_sizes: tuple[tuple[int, ...], ...] = block_sizes
        self._dynamics = dynamics

    def _derive(self, tensors: ConstraintTensors, labels: tuple, block_sizes: tuple = (),
                dynamics: "Tensor | SparseTransitions | None" = None, space: RewardSpace | None = None) -> "FeasibleSet":
        out = FeasibleSet.__new__(FeasibleSet)
        out._init(self.space if space is None else space, tensors, labels, block_sizes, dynamics)
        return out

    @classmethod
    def from_tensors(cls, space: RewardSpace, tensors: ConstraintTensors, labels: Sequence | None = None) -> "FeasibleSet":
        """A feasible set over given constraint tensors (checked against ``space``'s shapes).

        A batch (``tensors.batch_shape == (B,)``) has no padding: every element counts every
        constraint; ``labels`` is then one sequence per element (default labels if ``None``).
        """
        tensors.check(space.shape, space.dim)
        counts, batch = tensors.counts(), tensors.batch_shape
        if len(batch) > 1:
            raise InputDataError(f"constraint tensors: batches must be one-dimensional, got {batch}")
        n = sum(counts)
        per = [labels] if not batch else (list(labels) if labels is not None else [None] * batch[0])
        if len(per) != (batch[0] if batch else 1):
            raise InputDataError(f"labels: expected one sequence per element of the batch ({batch[0]}), got {len(per)}")
        per = [default_labels(counts) if lab is None else tuple(lab) for lab in per]
        for lab in per:
            if len(lab) != n:
                raise InputDataError(f"labels: expected {n} labels, got {len(lab)}")
        out = cls.__new__(cls)
        out._init(space, tensors, tuple(per) if batch else per[0], (counts,) * batch[0] if batch else (), None)
        return out

    # ------------------------------------------------------------------ attributes
    def __getattr__(self, name: str) -> Tensor:
        """The constraint tensors read as attributes: ``fs.tc_t`` is ``fs.tensors.tc_t``."""
        tensors = self.__dict__.get("tensors")
        if name in _FIELDS and tensors is not None:
            return getattr(tensors, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __setattr__(self, name: str, value: object) -> None:
        if name in _FIELDS:
            raise AttributeError(f"FeasibleSet.{name} is read-only: build a new set with "
                                 f"FeasibleSet.from_tensors(space, dataclasses.replace(fs.tensors, {name}=...))")
        super().__setattr__(name, value)

    def __dir__(self) -> list[str]:
        return sorted(set(super().__dir__()) | _FIELDS)

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def stack(cls, sets: Sequence["FeasibleSet"]) -> "FeasibleSet":
        """A batch ``(B,)`` of single feasible sets with the same space and demonstrations.

        The other blocks are padded to the largest count with null constraints (value exactly 0,
        never active).  ``labels`` becomes a tuple of per-set label tuples.
        """
        if not sets:
            raise InputDataError("FeasibleSet.stack: no feasible set given")
        first = sets[0]
        for i, s in enumerate(sets):
            if s.batch_shape != ():
                raise InputDataError("FeasibleSet.stack: sets must not be batched already")
            if not _same_space(s.space, first.space):
                raise InputDataError(f"FeasibleSet.stack: set {i} has a different reward space")
            if not first.tensors.same_shared(s.tensors):
                raise InputDataError(f"FeasibleSet.stack: set {i} has different demonstrations")
        H, S, A = first.space.shape
        tensors = ConstraintTensors.stack([s.tensors for s in sets], _index_dtype(len(sets) * H * S * A))
        return first._derive(tensors, tuple(s.labels for s in sets), tuple(s.counts for s in sets),
                             first.demo_dynamics)

    def __getitem__(self, b: int) -> "FeasibleSet":
        """Element ``b`` of a batch, without its padding constraints."""
        if self.batch_shape == ():
            raise IndexError("not a batch of feasible sets")
        sizes = self.block_sizes[b]
        return self._derive(self.tensors.index(b, sizes), self.labels[b], (), self.demo_dynamics)

    def take(self, idx: Tensor) -> "FeasibleSet":
        """The batch of elements ``idx (n,)`` (int64, repeats allowed) of a batch, padding kept (same counts):
        what a batched solver runs on after some members stopped."""
        if self.batch_shape == ():
            raise IndexError("not a batch of feasible sets")
        idx = torch.as_tensor(idx, dtype=torch.int64).reshape(-1)
        rows = idx.tolist()
        tensors = self.tensors.take(idx)
        H, S, A = self.space.shape
        if _index_dtype(len(rows) * H * S * A) == torch.int64:  # the flat indices of a larger batch need int64
            tensors = replace(tensors, tc_preferred=tensors.tc_preferred.long(), tc_rejected=tensors.tc_rejected.long())
        return self._derive(tensors, tuple(self.labels[b] for b in rows),
                            tuple(self.block_sizes[b] for b in rows), self.demo_dynamics)

    def constraint_labels(self, b: int | None = None) -> tuple[str | None, ...]:
        """Label of each of the ``n`` stacked constraints (``None`` for padding) of element ``b`` of a batch."""
        if self.batch_shape == ():
            return self.labels
        if b is None:
            raise InputDataError("constraint_labels: a batch needs the element index b")
        own = split_labels(self.labels[b], self.block_sizes[b])
        return _joined([list(lab) + [None] * (n - len(lab)) for lab, n in zip(own, self.counts)])

    def with_feedback(
        self,
        demonstrations: Sequence[Demonstration] = (),
        trajectory_comparisons: TrajectoryComparisons | Sequence[TrajectoryComparison] = (),
        policy_comparisons: Sequence[PolicyComparison] = (),
        labels: Sequence[str] | None = None,
        *,
        linear_feedback: LinearFeedback | None = None,
    ) -> "FeasibleSet":
        """A new single feasible set with more feedback appended (this one is unchanged)."""
        if self.batch_shape != ():
            raise InputDataError("with_feedback: not available on a batch of feasible sets")
        return self.concat(FeasibleSet(self.space, demonstrations, trajectory_comparisons, policy_comparisons, labels,
                                       linear_feedback=linear_feedback))

    def concat(self, extra: "FeasibleSet") -> "FeasibleSet":
        """A new single feasible set with ``extra``'s constraints appended to each block (same space)."""
        if self.batch_shape != () or extra.batch_shape != ():
            raise InputDataError("concat: not available on batches of feasible sets")
        labels = _joined(a + b for a, b in zip(split_labels(self.labels, self.counts),
                                               split_labels(extra.labels, extra.counts)))
        dynamics = self.demo_dynamics if extra.n_demonstrations == 0 else None
        return self._derive(self.tensors.concat(extra.tensors), labels, (), dynamics)

    def with_thresholds(self, delta: Tensor) -> "FeasibleSet":
        """A new single feasible set with every threshold raised: ``t_i + delta_i``, ``delta (n,)`` (a relaxation if ``>= 0``)."""
        if self.batch_shape != ():
            raise InputDataError("with_thresholds: not available on a batch of feasible sets")
        delta = torch.as_tensor(delta, dtype=self.space.dtype, device=self.space.device).reshape(-1)
        if delta.shape != (self.n_constraints,):
            raise InputDataError(f"with_thresholds: expected {self.n_constraints} values, got {delta.shape[0]}")
        return self._derive(self.tensors.with_thresholds(delta), self.labels, (), self.demo_dynamics)

    def select(self, keep: Tensor) -> "FeasibleSet":
        """The single feasible set of the constraints where ``keep (n,)`` (bool, constraint order) holds."""
        if self.batch_shape != ():
            raise InputDataError("select: takes a single feasible set (index a batch first: fs[b])")
        keep = torch.as_tensor(keep, dtype=torch.bool).reshape(-1)
        if keep.shape != (self.n_constraints,):
            raise InputDataError(f"select: mask of length {keep.shape[0]}, expected {self.n_constraints}")
        labels = tuple(lab for lab, k in zip(self.labels, keep.tolist()) if k)
        dynamics = self.demo_dynamics if bool(keep[: self.n_demonstrations].all()) else None
        return self._derive(self.tensors.select(keep.cpu()), labels, (), dynamics)

    def without_demonstrations(self) -> "FeasibleSet":
        """The same set (or batch) without its demonstrations: only its linear constraints, in order."""
        mD = self.n_demonstrations
        if self.batch_shape == ():
            labels = self.labels[mD:]
        else:
            labels = tuple(lab[mD:] for lab in self.labels)
        sizes = tuple((0, *bs[1:]) for bs in self.block_sizes)  # demonstrations are the first block
        return self._derive(self.tensors.without("demo"), labels, sizes)

    # ------------------------------------------------------------------ dynamics
    @cached_property
    def demo_dynamics(self) -> "Tensor | SparseTransitions":
        """The demonstrations' transitions ``(mD, H, S, A, S)`` in the storage chosen from their density.

        :func:`~robrel_torch.model.sparse_dynamics.auto_dynamics`: :class:`SparseTransitions` (``O(nnz)``
        backward induction and occupancy passes) when every ``(h, s, a)`` has at most ``S / 8``
        successors and ``S >= 64``, else the dense tensor.  Computed once per set (sets derived
        with the same demonstrations share it); every solver and constraint evaluation uses it.
        """
        if self._dynamics is not None:
            return self._dynamics
        return auto_dynamics(self.tensors.demo_transitions)

    def with_dynamics(self, sparse: bool | None) -> "FeasibleSet":
        """The same feasible set with the transitions' storage forced: ``True`` sparse
        (:class:`SparseTransitions`), ``False`` dense, ``None`` chosen from the density.

        Values are unchanged (both storages are exact); only the cost of the backward-induction
        and occupancy passes differs.  The tensors are shared, not copied.
        """
        P = self.tensors.demo_transitions
        if sparse is None:
            dyn = self.demo_dynamics
        else:
            dyn = SparseTransitions.from_dense(P) if sparse and P.numel() else P
        return self._derive(self.tensors, self.labels, self.block_sizes, dyn)

    # ------------------------------------------------------------------ sizes
    @property
    def batch_shape(self) -> tuple[int, ...]:
        """``()`` for a single set, ``(B,)`` for a batch."""
        return self.tensors.batch_shape

    @cached_property
    def counts(self) -> tuple[int, int, int, int]:
        """Constraints per block ``(mD, mT, mP, mL)`` (of the padded batch)."""
        return self.tensors.counts()  # type: ignore[return-value]

    @property
    def n_demonstrations(self) -> int:
        return self.counts[0]

    @property
    def n_trajectory_comparisons(self) -> int:
        return self.counts[1]

    @property
    def n_policy_comparisons(self) -> int:
        return self.counts[2]

    @property
    def n_linear_feedback(self) -> int:
        return self.counts[3]

    @property
    def n_constraints(self) -> int:
        return sum(self.counts)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "FeasibleSet":
        """The set on ``device`` with floating tensors in ``dtype`` (indices keep their integer type).

        Raises:
            InputDataError: ``device`` is not available here (:func:`~robrel_torch.model.device.check_device`).
        """
        device = check_device(device)
        return self._derive(self.tensors.to(device, dtype), self.labels, self.block_sizes,
                            space=self.space.to(device=device, dtype=dtype))

    # ------------------------------------------------------------------ evaluation
    @property
    def _B(self) -> int:
        return self.batch_shape[0] if self.batch_shape else 1

    def _lead(self, theta: Tensor) -> tuple[int, ...]:
        """The leading shape ``(*E, *batch)`` of ``theta (*E, *batch, k)``, after checking its shape."""
        if theta.shape[-1] != self.space.dim:
            raise InputDataError(f"theta: expected last dimension {self.space.dim}, got {tuple(theta.shape)}")
        nb = len(self.batch_shape)
        if tuple(theta.shape[theta.dim() - 1 - nb:theta.dim() - 1]) != self.batch_shape:
            raise InputDataError(f"theta: expected shape (*E, {', '.join(map(str, self.batch_shape))}, k), "
                                 f"got {tuple(theta.shape)}")
        return tuple(theta.shape[:-1])

    def values(self, theta: Tensor) -> Tensor:
        """Constraint values ``g(theta) (*E, *batch, n)``; ``<= 0`` means satisfied.

        Differentiable in ``theta (*E, *batch, k)`` (the demonstration term through
        :func:`~robrel_torch.model.mdp.optimal_return`), so ``relu(values).sum()`` is a usable
        penalty in a training loop.  ``theta`` is cast to the space's dtype and device
        (:meth:`~robrel_torch.model.rewards.RewardSpace.read_theta`).
        """
        return self._evaluate(self.space.read_theta(theta), None)

    def jvp(self, theta: Tensor, w: Tensor) -> Tensor:
        """Jacobian-vector product ``J(theta) w (*E, *batch, n)``, the demonstration rows at theta's optimal policy."""
        H, S, A = self.space.shape
        theta, w = self.space.read_theta(theta), self.space.read_theta(w, "w")
        occ = None
        if self.n_demonstrations:
            with torch.no_grad():
                r = self.space.reward(theta).reshape(-1, self._B, 1, H, S, A) * self._demo_sign_hsa
                _, occ = optimal_return(r, self.demo_dynamics, self.demo_initial)
        return self._evaluate(w, occ, thresholds=False)

    @property
    def _demo_sign_hsa(self) -> Tensor:
        """The demonstrations' signs ``(mD, 1, 1, 1)``, to broadcast over rewards ``(*L, 1, H, S, A)``."""
        return self.demo_sign.reshape(-1, 1, 1, 1)

    @cached_property
    def _tc_global(self) -> tuple[Tensor, Tensor]:
        """Trajectory-comparison indices ``(B, mT, H)`` into the flattened batch of rewards ``(B * H*S*A,)``."""
        H, S, A = self.space.shape
        B = self._B
        pref, rej = self.tc_preferred.reshape(B, -1, H), self.tc_rejected.reshape(B, -1, H)
        if B == 1:
            return pref, rej
        offs = (torch.arange(B, device=pref.device, dtype=pref.dtype) * (H * S * A)).view(B, 1, 1)
        return pref + offs, rej + offs

    def _evaluate(self, theta: Tensor, demo_occ: Tensor | None, thresholds: bool = True) -> Tensor:
        lead = self._lead(theta)
        B, k = self._B, self.space.dim
        mD, mT, mP, mL = self.counts
        z = 1.0 if thresholds else 0.0
        parts = []
        if mD + mT + mP:
            H, S, A = self.space.shape
            rf = self.space.reward(theta).reshape(-1, B, H * S * A)
            parts += self._reward_blocks(rf, demo_occ, z)
        if mL:
            th = theta.reshape(-1, B, k)
            coef = self.lf_coef.reshape(B, mL, k)
            parts.append(torch.einsum("ebk,blk->ebl", th, coef) - z * self.lf_t.reshape(B, mL))
        if not parts:
            return theta.new_zeros(*lead, 0)
        return torch.cat(parts, dim=-1).reshape(*lead, -1)

    def _reward_blocks(self, rf: Tensor, demo_occ: Tensor | None, z: float) -> list[Tensor]:
        """Values ``(E, B, m)`` of the blocks defined on the reward ``rf (E, B, H*S*A)``: demonstrations, comparisons."""
        E, B, X = rf.shape
        H, S, A = self.space.shape
        parts = []
        if self.n_demonstrations:  # J*(sign r) - <d^E, sign r> - t
            mD = self.n_demonstrations
            sign = self.demo_sign.reshape(mD, 1)
            if demo_occ is None:
                rs = (rf.reshape(E, B, 1, X) * sign).reshape(E, B, mD, H, S, A)
                jstar, _ = optimal_return(rs, self.demo_dynamics, self.demo_initial)
            else:  # the occupancy optimal for sign * r: J*'s derivative along rf is <occ, sign rf>
                jstar = (rf.reshape(E, B, 1, X) * (demo_occ.reshape(-1, B, mD, X) * sign)).sum(-1)
            expert = torch.einsum("ebx,dx->ebd", rf, self.demo_expert.reshape(-1, X) * sign)
            parts.append(jstar - expert - z * self.demo_t)
        if self.n_trajectory_comparisons:
            pref, rej = self._tc_global
            parts.append(_ReturnDifferences.apply(rf.reshape(E, B * X), rej, pref) - z * self.tc_t.reshape(B, -1))
        if self.n_policy_comparisons:
            coef = self.pc_coef.reshape(B, -1, X)
            parts.append(torch.einsum("ebx,bpx->ebp", rf, coef) - z * self.pc_t.reshape(B, -1))
        return parts

    def violation(self, theta: Tensor) -> Tensor:
        """``(*E, *batch)`` largest constraint violation ``max(0, max_i g_i(theta))`` (0 without constraints)."""
        v = self.values(theta)
        if v.shape[-1] == 0:
            return v.new_zeros(v.shape[:-1])
        return v.max(-1).values.clamp_min(0)

    def contains(self, theta: Tensor, tol: float = 1e-6) -> Tensor:
        """``(*E, *batch)`` bool: ``theta`` is in the box and every constraint holds, both up to ``tol``."""
        theta = self.space.read_theta(theta)
        check_real(tol, "tol", low_open=False)
        with torch.no_grad():
            return (self.violation(theta) <= tol) & self.space.contains(theta, tol)

    def gradient_norms(self, theta: Tensor) -> Tensor:
        """``(*batch, n)`` Euclidean norms of each constraint's (sub)gradient in theta-space at ``theta (*batch, k)``.

        Exact for the linear constraints; for demonstrations, at the greedy optimal policy of ``theta``.
        """
        H, S, A = self.space.shape
        X, B = H * S * A, self._B
        parts = []
        with torch.no_grad():
            if self.n_demonstrations:  # the row sign * (occ - d^E) has the norm of occ - d^E
                r = self.space.reward(theta).reshape(B, 1, H, S, A) * self._demo_sign_hsa
                _, occ = optimal_return(r, self.demo_dynamics, self.demo_initial)  # (B, mD, H, S, A)
                parts.append(torch.linalg.vector_norm(self.space.pullback(occ - self.demo_expert), dim=-1))
            if self.n_trajectory_comparisons:
                pref = self.tc_preferred.reshape(B, -1, H)
                rej = self.tc_rejected.reshape(B, -1, H)
                if self.space.features is None:
                    parts.append(_index_row_norms(rej, pref, S * A).to(self.space.dtype))
                else:
                    phi = self.space.features.reshape(X, -1)
                    parts.append(torch.linalg.vector_norm(phi[rej].sum(-2) - phi[pref].sum(-2), dim=-1))
            if self.n_policy_comparisons:
                g = self.space.pullback(self.pc_coef.reshape(B, -1, H, S, A))
                parts.append(torch.linalg.vector_norm(g, dim=-1))
            if self.n_linear_feedback:
                parts.append(torch.linalg.vector_norm(self.lf_coef.reshape(B, -1, self.space.dim), dim=-1))
        if not parts:
            return torch.zeros(*self.batch_shape, 0, dtype=self.space.dtype, device=self.space.device)
        return torch.cat(parts, dim=-1).reshape(*self.batch_shape, -1)

    def least_values(self) -> Tensor:
        """``(*batch, n)`` the least value of each constraint's left side ``g_i(theta) + t_i`` over the reward space.

        A linear row ``<c_i, theta>`` takes the support function of the box or ball
        (:meth:`~robrel_torch.model.rewards.RewardSpace.min_linear`): exact.  A demonstration's left side
        ``J*(r) - <d^E, r>`` is at least ``J^pi(r) - <d^E, r>`` for the policy ``pi`` that ``d^E`` induces
        (``pi_h(a|s)`` proportional to ``d^E_h(s, a)``), whose occupancy ``d^pi`` in the demonstration's MDP gives
        the bound ``min_theta <d^pi - d^E, r>``: 0 when ``d^E`` is an occupancy of that MDP, negative when it is
        not (an empirical occupancy against estimated transitions): a lower bound.
        A threshold below it (``t_i < least_i``) holds for no reward; the feasibility step and the exact LPs test
        this before solving (:mod:`~robrel_torch.model.unsatisfiable`).  The rows are formed densely in chunks of at
        most :data:`LEAST_CHUNK` entries, so the memory is ``O(LEAST_CHUNK)`` whatever ``n k``.  Computed once per set
        (the feasibility step and the exact LP both ask): the tensor returned is shared, not to be written to.
        """
        return self._least_values

    @cached_property
    def _least_values(self) -> Tensor:
        B, k = self._B, self.space.dim
        H, S, A = self.space.shape
        X = H * S * A
        parts = [self._demo_least().expand(B, -1)]
        step = max(1, LEAST_CHUNK // (B * max(X, k)))
        with torch.no_grad():
            pref, rej = self.tc_preferred.reshape(B, -1, H), self.tc_rejected.reshape(B, -1, H)
            for a in range(0, self.n_trajectory_comparisons, step):
                c = torch.zeros(B, pref[:, a:a + step].shape[1], X, dtype=self.space.dtype, device=self.space.device)
                ones = torch.ones(c.shape[:2] + (H,), dtype=c.dtype, device=c.device)
                c.scatter_add_(-1, rej[:, a:a + step].long(), ones).scatter_add_(-1, pref[:, a:a + step].long(), -ones)
                parts.append(self.space.min_linear(self.space.pullback(c.reshape(*c.shape[:2], H, S, A))))
            coef = self.pc_coef.reshape(B, -1, H, S, A)
            for a in range(0, self.n_policy_comparisons, step):
                parts.append(self.space.min_linear(self.space.pullback(coef[:, a:a + step])))
            rows = self.lf_coef.reshape(B, -1, k)
            for a in range(0, self.n_linear_feedback, step):
                parts.append(self.space.min_linear(rows[:, a:a + step]))
        return torch.cat(parts, -1).reshape(*self.batch_shape, -1)

    def _demo_least(self) -> Tensor:
        """``(1, mD)`` a lower bound on each demonstration's left side: see :meth:`least_values`."""
        expert = self.demo_expert
        if not self.n_demonstrations:
            return expert.new_zeros(1, 0)
        with torch.no_grad():
            mass = expert.sum(-1, keepdim=True)
            policy = torch.where(mass > 0, expert / mass.clamp_min(torch.finfo(expert.dtype).tiny),
                                 1.0 / expert.shape[-1])
            own = occupancy(self.demo_dynamics, self.demo_initial, policy)  # (mD, H, S, A)
            coef = (own - expert) * self._demo_sign_hsa
            return self.space.min_linear(self.space.pullback(coef)).reshape(1, -1)

    def comparison_rows(self) -> tuple[Tensor, Tensor]:
        """Dense theta-space rows of the linear constraints: ``(*batch, nL, k)`` and rhs ``(*batch, nL)``.

        ``g_i(theta) = <row_i, theta> - rhs_i`` for every trajectory comparison, policy comparison
        and linear-feedback row (``nL = mT + mP + mL``, in that order; the demonstrations are not
        linear).  Memory ``O(nL k)``: for small problems only.
        """
        H, S, A = self.space.shape
        X, B, k = H * S * A, self._B, self.space.dim
        dt, dev = self.space.dtype, self.space.device
        mT = self.n_trajectory_comparisons
        tc = torch.zeros(B, mT, X, dtype=dt, device=dev)
        if mT:
            ones = torch.ones(B, mT, H, dtype=dt, device=dev)
            tc.scatter_add_(-1, self.tc_rejected.reshape(B, mT, H).long(), ones)
            tc.scatter_add_(-1, self.tc_preferred.reshape(B, mT, H).long(), -ones)
        rows = self.space.pullback(torch.cat([tc, self.pc_coef.reshape(B, -1, X)], 1).reshape(B, -1, H, S, A))
        rows = torch.cat([rows.reshape(B, -1, k), self.lf_coef.reshape(B, -1, k)], 1)
        rhs = torch.cat([self.tc_t.reshape(B, -1), self.pc_t.reshape(B, -1), self.lf_t.reshape(B, -1)], -1)
        return rows.reshape(*self.batch_shape, -1, k), rhs.reshape(*self.batch_shape, -1)

    def expert_optimal_occupancy(self, theta: Tensor) -> Tensor:
        """``(mD, H, S, A)`` occupancy of each demonstration MDP's greedy optimal policy for ``sign * r(theta (k,))``
        (for a bad demonstration, a worst policy for ``r``)."""
        r = self.space.reward(theta)
        _, occ = optimal_return(r.unsqueeze(0) * self._demo_sign_hsa, self.demo_dynamics, self.demo_initial)
        return occ

    def __repr__(self) -> str:
        return (f"FeasibleSet(shape={self.space.shape}, k={self.space.dim}, batch={self.batch_shape}, "
                f"demonstrations={self.n_demonstrations}, trajectory_comparisons={self.n_trajectory_comparisons}, "
                f"policy_comparisons={self.n_policy_comparisons}, linear_feedback={self.n_linear_feedback})")


def _index_row_norms(plus: Tensor, minus: Tensor, block: int) -> Tensor:
    """Euclidean norms ``(*L,)`` of the rows ``sum_j e_{plus_j} - sum_j e_{minus_j}`` given by indices ``(*L, H)``
    into a flattened ``(H, S, A)`` reward (``block = S * A`` entries per step).

    Whole trajectories (column ``j`` holds step ``j`` on both sides) take the closed form
    ``sqrt(2 #{j: plus_j != minus_j})``, with ``O(L H)`` booleans.  Otherwise (segments at other
    steps, whose entries may coincide across columns) equal indices are merged exactly: sorted,
    summed per run, in chunks of :data:`RETURN_CHUNK` rows.
    """
    H = plus.shape[-1]
    steps = torch.arange(H, device=plus.device, dtype=plus.dtype)
    differ = plus != minus
    aligned = ~differ | ((torch.div(plus, block, rounding_mode="floor") == steps)
                         & (torch.div(minus, block, rounding_mode="floor") == steps))
    if bool(aligned.all()):
        return (differ.sum(-1).to(torch.float64) * 2).sqrt()
    lead = plus.shape[:-1]
    p, q = plus.reshape(-1, H).long(), minus.reshape(-1, H).long()
    out = torch.empty(p.shape[0], dtype=torch.float64, device=plus.device)
    for a in range(0, p.shape[0], RETURN_CHUNK):
        idx = torch.cat([p[a:a + RETURN_CHUNK], q[a:a + RETURN_CHUNK]], -1)
        val = torch.ones_like(idx, dtype=torch.float64)
        val[:, H:] = -1.0
        idx, order = idx.sort(-1)
        val = val.gather(-1, order)
        new = torch.ones_like(idx, dtype=torch.bool)
        new[:, 1:] = idx[:, 1:] != idx[:, :-1]
        sums = torch.zeros_like(val).scatter_add_(-1, new.cumsum(-1) - 1, val)
        out[a:a + RETURN_CHUNK] = sums.square().sum(-1).sqrt()
    return out.reshape(lead)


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
