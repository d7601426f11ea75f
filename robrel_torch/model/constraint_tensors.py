"""The tensors of a feasible set's constraints, in one frozen dataclass.

Constraints come in blocks, in this order (:data:`BLOCKS`; ``*batch`` is ``()`` for a single set):

- ``demo`` (labels ``demonstration i``, shared by every element of a batch): transitions
  ``(mD, H, S, A, S)``, initial laws ``(mD, S)``, expert occupancies ``(mD, H, S, A)``,
  thresholds ``(mD,)``, signs ``(mD,)`` (``+1`` a ``t``-suboptimal expert, ``-1`` a bad
  demonstration: the row is ``J*(sign r) - <d^E, sign r> <= t``);
- ``tc`` (``trajectory comparison i``): flat reward indices ``(*batch, mT, H)`` of the preferred
  and rejected trajectories, thresholds ``(*batch, mT)``;
- ``pc`` (``policy comparison i``): coefficients ``d^rej - d^pref`` ``(*batch, mP, H, S, A)``,
  thresholds ``(*batch, mP)``;
- ``lf`` (``linear feedback i``): theta-space rows ``(*batch, mL, k)``, thresholds ``(*batch, mL)``.

Every generic operation (stacking with null padding, indexing a batch, concatenating,
moving, changing thresholds, selecting a subset, dropping a block) is a loop over
``dataclasses.fields(ConstraintTensors)``: each field's metadata names its block, its role
(``"threshold"``, ``"index"`` or ``"data"``) and its trailing dimensions.  A new block is its
fields and its :data:`BLOCKS` entry here, plus its evaluation in
:class:`~robrel_torch.model.feasible_set.FeasibleSet`; none of these operations changes.
"""

from __future__ import annotations

from dataclasses import Field, dataclass, field, fields, replace
from typing import Callable, Sequence

import torch
from torch import Tensor

from ..errors import InputDataError

__all__ = ["Block", "BLOCKS", "ConstraintTensors", "default_labels", "split_labels"]


@dataclass(frozen=True)
class Block:
    """One kind of constraint: its field prefix, its label stem and whether a batch shares it."""

    name: str
    label: str
    shared: bool = False


#: The blocks in constraint order.
BLOCKS: tuple[Block, ...] = (
    Block("demo", "demonstration", shared=True),
    Block("tc", "trajectory comparison"),
    Block("pc", "policy comparison"),
    Block("lf", "linear feedback"),
)
_BLOCK = {b.name: b for b in BLOCKS}


def _tensor(block: str, dims: str, role: str = "data") -> Field:
    """A field of ``block`` with trailing dimensions ``dims`` (symbols of ``H S A k``) after the constraint axis."""
    return field(metadata={"block": block, "dims": tuple(dims.split()), "role": role})


def _block_of(f: Field) -> Block:
    return _BLOCK[f.metadata["block"]]


@dataclass(frozen=True, eq=False)
class ConstraintTensors:
    """Every constraint tensor of a feasible set (see the module docstring for shapes).

    Instances are immutable; derived sets are built with the methods below, each a
    ``dataclasses.replace`` over the fields.
    """

    demo_transitions: Tensor = _tensor("demo", "H S A S")
    demo_initial: Tensor = _tensor("demo", "S")
    demo_expert: Tensor = _tensor("demo", "H S A")
    demo_t: Tensor = _tensor("demo", "", "threshold")
    demo_sign: Tensor = _tensor("demo", "")
    tc_preferred: Tensor = _tensor("tc", "H", "index")
    tc_rejected: Tensor = _tensor("tc", "H", "index")
    tc_t: Tensor = _tensor("tc", "", "threshold")
    pc_coef: Tensor = _tensor("pc", "H S A")
    pc_t: Tensor = _tensor("pc", "", "threshold")
    lf_coef: Tensor = _tensor("lf", "k")
    lf_t: Tensor = _tensor("lf", "", "threshold")

    # ------------------------------------------------------------------ structure
    @staticmethod
    def field_names() -> tuple[str, ...]:
        """The tensors' names, in declaration order (the auditor's buffers)."""
        return tuple(f.name for f in _FIELDS)

    def _threshold(self, block: Block) -> Tensor:
        return getattr(self, _THRESHOLD_FIELD[block.name])

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """``*batch``: the leading shape of the batched blocks' thresholds."""
        return tuple(self._threshold(_FIRST_BATCHED).shape[:-1])

    def _axis(self, block: Block) -> int:
        """The constraint axis of a block's tensors (0 when shared, else after the batch axes)."""
        return 0 if block.shared else len(self.batch_shape)

    def counts(self) -> tuple[int, ...]:
        """Number of constraints of each block, in :data:`BLOCKS` order."""
        return tuple(int(self._threshold(b).shape[self._axis(b)]) for b in BLOCKS)

    def thresholds(self) -> Tensor:
        """Every threshold in constraint order, ``(*batch, n)`` (shared ones broadcast over the batch)."""
        batch = self.batch_shape
        parts = [self._threshold(b).expand(*batch, -1) for b in BLOCKS]
        return torch.cat(parts, -1)

    def check(self, shape: tuple[int, int, int], k: int) -> None:
        """Raise :class:`InputDataError` unless every tensor has its documented shape for ``(H, S, A)`` and ``k``."""
        H, S, A = shape
        size = {"H": H, "S": S, "A": A, "k": k}
        batch = self.batch_shape
        counts = dict(zip((b.name for b in BLOCKS), self.counts()))
        for f in _FIELDS:
            x, block = getattr(self, f.name), _block_of(f)
            lead = () if block.shared else batch
            want = (*lead, counts[block.name], *(size[d] for d in f.metadata["dims"]))
            if not torch.is_tensor(x) or tuple(x.shape) != want:
                got = tuple(x.shape) if torch.is_tensor(x) else type(x).__name__
                raise InputDataError(f"constraint tensors: {f.name} has shape {got}, expected {want}")
            if (f.metadata["role"] == "index") == x.is_floating_point():
                raise InputDataError(f"constraint tensors: {f.name} has dtype {x.dtype}")

    def same_storage(self, other: "ConstraintTensors") -> bool:
        """Whether both hold the very same tensor objects (no values compared)."""
        return all(getattr(self, f.name) is getattr(other, f.name) for f in _FIELDS)

    def same_shared(self, other: "ConstraintTensors") -> bool:
        """Whether the shared blocks (demonstrations) are equal in shape and values."""
        def equal(x: Tensor, y: Tensor) -> bool:
            return x is y or (x.shape == y.shape and torch.equal(x, y))
        return all(equal(getattr(self, f.name), getattr(other, f.name)) for f in _FIELDS if _block_of(f).shared)

    # ------------------------------------------------------------------ derived tensors
    def _map(self, fn: Callable[[Field, Block, Tensor], Tensor]) -> "ConstraintTensors":
        return replace(self, **{f.name: fn(f, _block_of(f), getattr(self, f.name)) for f in _FIELDS})

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "ConstraintTensors":
        """Moved to ``device``; floating tensors cast to ``dtype`` (indices keep theirs)."""
        return self._map(lambda f, b, x: x.to(device=device, dtype=dtype if x.is_floating_point() else None))

    def index(self, b: int, counts: Sequence[int]) -> "ConstraintTensors":
        """Element ``b`` of a batch ``(B,)``, its batched blocks cut to ``counts`` (one per block; drops padding)."""
        n = dict(zip((blk.name for blk in BLOCKS), counts))
        return self._map(lambda f, blk, x: x if blk.shared else x[b, : n[blk.name]])

    def take(self, idx: Tensor) -> "ConstraintTensors":
        """Elements ``idx (n,)`` (int64, repeats allowed) of a batch ``(B,)``, padding kept: a batch ``(n,)``."""
        return self._map(lambda f, blk, x: x if blk.shared else x.index_select(0, idx.to(x.device)))

    def concat(self, other: "ConstraintTensors") -> "ConstraintTensors":
        """Single sets: ``other``'s constraints appended to each block (a block ``other`` leaves empty is kept as is)."""
        def cat(f: Field, blk: Block, x: Tensor) -> Tensor:
            y = getattr(other, f.name)
            return torch.cat([x, y.to(x.device)]) if y.shape[0] else x
        return self._map(cat)

    def with_thresholds(self, delta: Tensor) -> "ConstraintTensors":
        """Single set: every threshold raised by its entry of ``delta (n,)`` (constraint order)."""
        parts = dict(zip((b.name for b in BLOCKS), torch.split(delta, list(self.counts()))))
        return self._map(lambda f, b, x: x + parts[b.name] if f.metadata["role"] == "threshold" else x)

    def select(self, keep: Tensor) -> "ConstraintTensors":
        """Single set: the constraints where ``keep (n,)`` (bool, constraint order) holds, in order."""
        parts = dict(zip((b.name for b in BLOCKS), torch.split(keep, list(self.counts()))))
        return self._map(lambda f, b, x: x[parts[b.name].to(x.device)])

    def without(self, block: str) -> "ConstraintTensors":
        """The same tensors with every constraint of ``block`` removed."""
        blk = _BLOCK[block]
        axis = self._axis(blk)
        return self._map(lambda f, b, x: x.narrow(axis, 0, 0) if b is blk else x)

    @classmethod
    def stack(cls, items: Sequence["ConstraintTensors"], index_dtype: torch.dtype) -> "ConstraintTensors":
        """A batch ``(B,)`` of single sets: shared blocks from the first (equal in all), batched blocks padded
        with null constraints (every tensor 0, so the value is exactly ``0 <= 0``) to the largest count."""
        first = items[0]
        counts = [t.counts() for t in items]
        most = {b.name: max(c[i] for c in counts) for i, b in enumerate(BLOCKS)}

        def pad(x: Tensor, n: int) -> Tensor:
            extra = n - x.shape[0]
            return x if extra == 0 else torch.cat([x, x.new_zeros(extra, *x.shape[1:])])

        def stacked(f: Field, blk: Block, x: Tensor) -> Tensor:
            if blk.shared:
                return x
            out = torch.stack([pad(getattr(t, f.name), most[blk.name]) for t in items])
            return out.to(index_dtype) if f.metadata["role"] == "index" else out

        return first._map(stacked)


#: The fields in declaration order, each block's threshold field and the first batched block (looked up once: the
#: batch solvers ask for counts and batch shapes thousands of times).
_FIELDS: tuple[Field, ...] = fields(ConstraintTensors)
_THRESHOLD_FIELD = {f.metadata["block"]: f.name for f in _FIELDS if f.metadata["role"] == "threshold"}
_FIRST_BATCHED = next(b for b in BLOCKS if not b.shared)


def default_labels(counts: Sequence[int]) -> tuple[str, ...]:
    """``("demonstration 1", ..., "trajectory comparison 1", ..., "linear feedback 1", ...)`` for block ``counts``."""
    return tuple(f"{b.label} {i + 1}" for b, n in zip(BLOCKS, counts) for i in range(n))


def split_labels(labels: Sequence, counts: Sequence[int]) -> list[tuple]:
    """``labels`` (constraint order) cut into one tuple per block."""
    out, start = [], 0
    for n in counts:
        out.append(tuple(labels[start:start + n]))
        start += n
    return out
