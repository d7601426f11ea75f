"""Sparse transition laws: a fixed number ``K`` of successors per ``(h, s, a)``.

:class:`SparseTransitions` stores ``index (*B, H, S, A, K)`` (int64 successor states) and
``prob (*B, H, S, A, K)`` (their probabilities; padding entries have probability 0 and any
valid index).  Backward induction gathers continuation values (``O(nnz)`` per stage) and
occupancy propagation scatter-adds mass (``O(nnz)`` per stage) instead of the dense
``O(S^2 A)`` matrix products.  The functions of :mod:`robrel_torch.model.mdp`
(``backward_induction``, ``occupancy``, ``deterministic_occupancy``, ``evaluate_policy``,
``optimal_return``) accept either a dense ``(*B, H, S, A, S)`` tensor or this object.

:func:`auto_dynamics` picks the representation from the density: sparse when the largest
number of successors is at most ``S / 8`` (:data:`SPARSE_DENSITY`) and there are at least
:data:`SPARSE_MIN_STATES` states (below that the per-call overhead of gathers makes the dense
products faster: measured crossover between 32 and 64 states, ``benchmarks/bench_scale.py``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputDataError
from .shapes import broadcast_shapes

__all__ = ["SparseTransitions", "auto_dynamics", "max_successors", "SPARSE_DENSITY", "SPARSE_MIN_STATES",
           "is_sparse"]

#: Sparse storage is chosen when ``max successors <= SPARSE_DENSITY * S`` ...
SPARSE_DENSITY = 1.0 / 8.0
#: ... and ``S >= SPARSE_MIN_STATES`` (backward induction with 5 successors, A = 4, H = 20, one
#: thread: dense/sparse time 0.61 at S = 32, 1.3 at 64, 6.5 at 128, 19 at 256).
SPARSE_MIN_STATES = 64


def max_successors(p: Tensor) -> int:
    """Largest number of next states with positive probability over every ``(..., h, s, a)``."""
    if p.numel() == 0:
        return 0
    return int((p > 0).sum(-1).max())


@dataclass(frozen=True, eq=False)
class SparseTransitions:
    """Transitions with at most ``K`` successors per ``(h, s, a)``.

    Attributes:
        index: ``(*B, H, S, A, K)`` int64 successor states.
        prob: ``(*B, H, S, A, K)`` probabilities (rows sum to 1 over ``K``).
        n_states: ``S`` (the number of next states; equals ``index.shape[-4]``).
    """

    index: Tensor
    prob: Tensor
    n_states: int

    def __post_init__(self) -> None:
        if self.index.shape != self.prob.shape or self.index.dim() < 4:
            raise InputDataError(f"sparse transitions: index {tuple(self.index.shape)} and prob "
                                 f"{tuple(self.prob.shape)} must share a shape (*B, H, S, A, K)")
        if self.index.dtype != torch.int64:
            object.__setattr__(self, "index", self.index.to(torch.int64))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dense(cls, p: Tensor, k: int | None = None) -> "SparseTransitions":
        """The ``K = k`` (default: the largest successor count) largest entries of each row of ``p (*B, H, S, A, S)``."""
        S = int(p.shape[-1])
        k = max(1, max_successors(p)) if k is None else int(k)
        k = min(k, S)
        prob, index = torch.topk(p, k, dim=-1, sorted=False)
        # exact zeros in padding; order successors by index for a deterministic layout
        index, order = index.sort(-1)
        prob = prob.gather(-1, order)
        return cls(index.contiguous(), prob.contiguous(), S)

    def to_dense(self) -> Tensor:
        out = torch.zeros(*self.index.shape[:-1], self.n_states, dtype=self.prob.dtype, device=self.prob.device)
        return out.scatter_add_(-1, self.index, self.prob)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "SparseTransitions":
        return SparseTransitions(self.index.to(device=device), self.prob.to(device=device, dtype=dtype), self.n_states)

    # ------------------------------------------------------------------ tensor-like metadata
    @property
    def shape(self) -> torch.Size:
        """The dense-equivalent shape ``(*B, H, S, A, S)``."""
        return torch.Size(tuple(self.index.shape[:-1]) + (self.n_states,))

    @property
    def dtype(self) -> torch.dtype:
        return self.prob.dtype

    @property
    def device(self) -> torch.device:
        return self.prob.device

    @property
    def k(self) -> int:
        return int(self.index.shape[-1])

    @property
    def nnz(self) -> int:
        return int(self.index.numel())

    def dim(self) -> int:
        return self.index.dim()

    def stage(self, h: int) -> tuple[Tensor, Tensor]:
        """``(index, prob)`` of stage ``h``: ``(*B, S, A, K)`` each."""
        return self.index[..., h, :, :, :], self.prob[..., h, :, :, :]

    def __getitem__(self, item) -> "SparseTransitions":
        """Index the batch dimensions only (e.g. ``p[0]``, ``p[:2]``)."""
        return SparseTransitions(self.index[item], self.prob[item], self.n_states)

    # ------------------------------------------------------------------ stage products
    def _stage_csr(self, h: int) -> tuple[Tensor, Tensor]:
        """Stage ``h`` as one block-diagonal CSR matrix over the batch ``(nb*S*A, nb*S)`` and its transpose, cached."""
        cache = self.__dict__.get("_csr")
        if cache is None:
            cache = {}
            object.__setattr__(self, "_csr", cache)
        if h not in cache:
            cache[h] = block_csr(*self.stage(h))
        return cache[h]

    def _csr_ok(self, x: Tensor, trailing: int) -> bool:
        """The CSR path applies: no autograd through it, and ``x``'s batch ends with exactly this batch shape."""
        bp = tuple(self.index.shape[:-4])
        lead = x.shape[: x.dim() - trailing]
        return (not (torch.is_grad_enabled() and (x.requires_grad or self.prob.requires_grad))
                and len(lead) >= len(bp) and tuple(lead[len(lead) - len(bp):]) == bp)

    def continuation(self, h: int, v_next: Tensor) -> Tensor:
        """``sum_k prob[h,s,a,k] v[index[h,s,a,k]]`` for ``v_next (*Bv, S)`` -> ``(*B, S, A)``, ``O(nnz)``."""
        idx, prob = self.stage(h)
        if not self._csr_ok(v_next, 1) or v_next.dtype != prob.dtype:
            return continuation(idx, prob, v_next)
        S, A = idx.shape[-3], idx.shape[-2]
        bp = tuple(idx.shape[:-3])
        extra = tuple(v_next.shape[: v_next.dim() - 1 - len(bp)])
        ne = math.prod(extra)
        mat, _ = self._stage_csr(h)
        out = mat @ v_next.reshape(ne, -1).T  # (nb*S*A, ne)
        return out.T.reshape(*extra, *bp, S, A)

    def propagate(self, h: int, d_h: Tensor) -> Tensor:
        """Next-state law ``sum_{s,a} d_h(s,a) p_h(.|s,a)`` for ``d_h (*Bd, S, A)`` -> ``(*B, S')``, ``O(nnz)``."""
        idx, prob = self.stage(h)
        if not self._csr_ok(d_h, 2) or d_h.dtype != prob.dtype:
            return propagate(idx, prob, d_h, self.n_states)
        bp = tuple(idx.shape[:-3])
        extra = tuple(d_h.shape[: d_h.dim() - 2 - len(bp)])
        ne = math.prod(extra)
        _, mat_t = self._stage_csr(h)
        out = mat_t @ d_h.reshape(ne, -1).T  # (nb*S, ne)
        return out.T.reshape(*extra, *bp, self.n_states)


def block_csr(index: Tensor, prob: Tensor) -> tuple[Tensor, Tensor]:
    """Successor lists ``(*G, S, A, K)`` as one block-diagonal CSR matrix and its transpose.

    Rows ``(g, s, a)``, columns ``(g, s')``: ``(nG*S*A, nG*S)`` with ``K`` entries a row (padding
    entries have probability 0), so that ``mat @ V`` is every continuation ``sum_k p V[s']`` and
    ``mat_t @ d`` every next-state law, each one sparse-dense product (MKL on CPU, cuSPARSE on CUDA).
    """
    S, A, K = index.shape[-3:]
    ng = int(index[..., 0, 0, 0].numel())
    dev = index.device
    offsets = (torch.arange(ng, device=dev) * S).view(*index.shape[:-3], 1, 1, 1)
    rows = ng * S * A
    crow = torch.arange(0, rows * K + 1, K, device=dev)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "sparse CSR support is in beta"
        mat = torch.sparse_csr_tensor(crow, (index + offsets).reshape(-1), prob.reshape(-1),
                                      size=(rows, ng * S), check_invariants=False)
        return mat, mat.t().to_sparse_csr()


def is_sparse(p: object) -> bool:
    return isinstance(p, SparseTransitions)


def auto_dynamics(p: "Tensor | SparseTransitions", density: float = SPARSE_DENSITY,
                  min_states: int = SPARSE_MIN_STATES) -> "Tensor | SparseTransitions":
    """``p`` as :class:`SparseTransitions` when ``S >= min_states`` and its largest successor count is
    ``<= density * S``, else ``p`` unchanged."""
    if isinstance(p, SparseTransitions) or p.numel() == 0:
        return p
    S = int(p.shape[-1])
    if S < min_states:
        return p
    k = max_successors(p)
    if k <= density * S:
        return SparseTransitions.from_dense(p, max(k, 1))
    return p


# ---------------------------------------------------------------------- stage kernels
def continuation(index_h: Tensor, prob_h: Tensor, v_next: Tensor) -> Tensor:
    """``sum_k prob[s,a,k] v[index[s,a,k]]``: index/prob ``(*Bp, S, A, K)``, v ``(*Bv, S)`` -> ``(*B, S, A)``."""
    S, A, K = index_h.shape[-3:]
    batch = broadcast_shapes(index_h.shape[:-3], v_next.shape[:-1])
    Sv = v_next.shape[-1]
    v = v_next.expand(batch + (Sv,)).unsqueeze(-2).unsqueeze(-2).expand(batch + (S, A, Sv))
    idx = index_h.expand(batch + (S, A, K))
    vals = torch.gather(v, -1, idx)
    return (vals * prob_h).sum(-1)


def propagate(index_h: Tensor, prob_h: Tensor, d_h: Tensor, n_states: int) -> Tensor:
    """Next-state law ``sum_{s,a} d_h(s,a) p(.|s,a)``: d_h ``(*Bd, S, A)`` -> ``(*B, S')``."""
    S, A, K = index_h.shape[-3:]
    batch = broadcast_shapes(index_h.shape[:-3], d_h.shape[:-2])
    src = (d_h.unsqueeze(-1) * prob_h).expand(batch + (S, A, K)).reshape(batch + (S * A * K,))
    idx = index_h.expand(batch + (S, A, K)).reshape(batch + (S * A * K,))
    out = torch.zeros(batch + (n_states,), dtype=src.dtype, device=src.device)
    return out.scatter_add_(-1, idx, src)
