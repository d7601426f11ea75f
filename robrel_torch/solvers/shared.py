"""Pieces every bound solver shares: input checks, the box minimum, power iteration, primal weight, restarts.

Each lives here once; :mod:`~robrel_torch.solvers.lp`, :mod:`~robrel_torch.solvers.pdsm` and
:mod:`~robrel_torch.solvers.pdhg` call them.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.scalar_input import is_choice
from ..model.feasible_set import FeasibleSet
from ..model.tensor_input import as_tensor

__all__ = ["SENSES", "check_senses", "check_objective", "sense_signs", "box_min", "generic_start", "power_iteration",
           "top_singular_pair", "update_primal_weight", "restart_due", "tile_leading", "RESTART_SUFFICIENT",
           "RESTART_NECESSARY", "RESTART_ARTIFICIAL"]

SENSES = ("min", "max")
#: cuPDLP's adaptive-restart criteria (Lu & Yang 2023): restart when the candidate's error is below
#: ``0.2`` of the last restart's, or below ``0.8`` and no longer falling, or after ``0.36`` of all iterations.
RESTART_SUFFICIENT = 0.2
RESTART_NECESSARY = 0.8
RESTART_ARTIFICIAL = 0.36


def check_senses(senses: Sequence[str]) -> tuple[str, ...]:
    """``senses`` as a tuple, each ``"min"`` or ``"max"``."""
    senses = tuple(senses)
    if not senses:
        raise InputDataError("senses: ask for at least one of 'min', 'max'")
    for s in senses:
        if not is_choice(s, SENSES):
            raise InputDataError(f"sense must be 'min' or 'max', got {s!r}")
    return senses


def sense_signs(senses: Sequence[str], dtype: torch.dtype, device: torch.device | str) -> Tensor:
    """``(P,)``: ``+1`` for ``"min"``, ``-1`` for ``"max"`` (every bound is solved as a minimisation)."""
    return torch.tensor([1.0 if s == "min" else -1.0 for s in senses], dtype=dtype, device=device)


def check_objective(fs: FeasibleSet, c: object, dtype: torch.dtype | None = None) -> Tensor:
    """The application's ``c`` as a ``(*batch, H, S, A)`` tensor on the feasible set's device.

    Accepts ``(*batch, H, S, A)`` or ``(H, S, A)`` (one application for every problem of a batch);
    rejects other shapes and non-finite entries.
    """
    space = fs.space
    shape = tuple(space.shape)
    full = tuple(fs.batch_shape) + shape
    c = as_tensor(c, "c", dtype or space.dtype, space.device)
    if tuple(c.shape) not in (full, shape):
        raise InputDataError(f"c: expected shape {full}" + (f" or {shape}" if full != shape else "")
                             + f", got {tuple(c.shape)}")
    if not bool(torch.isfinite(c).all()):
        raise InputDataError("c: the application's occupancy difference has non-finite entries")
    return c.expand(full)


def tile_leading(t: Tensor, m: int) -> Tensor:
    """``t (n, ...)`` repeated along its leading dimension to ``m`` rows (``m`` a multiple of ``n``; ``n = 1``
    broadcasts as it is): the per-problem tensors of points stacked ``m / n`` deep."""
    n = int(t.shape[0])
    return t if n in (1, m) else t.repeat(m // n, *([1] * (t.dim() - 1)))


def box_min(g: Tensor, lower: Tensor, upper: Tensor) -> Tensor:
    """``min_{lower <= u <= upper} <g, u>`` in closed form: ``sum_j min(g_j lower_j, g_j upper_j)`` (last axis)."""
    return torch.minimum(g * lower, g * upper).sum(-1)


def generic_start(n: int, dtype: torch.dtype, device: torch.device | str) -> Tensor:
    """``(n,)``: a fixed unit vector with entries proportional to ``[0.5, 1.5)`` (seeded, the same for every problem
    and batch), the start of a power iteration that knows no better one.

    Not the all-ones vector: a trajectory comparison's row (``+1`` on the rejected trajectory's ``H`` state-actions,
    ``-1`` on the preferred one's) sums to zero, so a tabular set with comparisons alone can have every row
    orthogonal to the ones (exactly so after a symmetric scaling), and a power iteration started there estimates
    ``||K|| = 0``."""
    gen = torch.Generator(device="cpu").manual_seed(0)
    v = (torch.rand(n, generator=gen, dtype=dtype) + 0.5).to(device)
    return v / torch.linalg.vector_norm(v).clamp_min(1e-300)


def power_iteration(normal: Callable[[Tensor], Tensor], v: Tensor, iterations: int) -> Tensor:
    """Largest singular value ``(*L, 1)`` of an operator ``K`` from ``normal(v) = K^T K v``, ``v (*L, n)`` the start.

    Each problem of the leading shape ``*L`` is normalised on its own (after each product, so a
    caller that wants a unit start passes one).
    """
    return top_singular_pair(normal, v, iterations)[0]


def top_singular_pair(normal: Callable[[Tensor], Tensor], v: Tensor, iterations: int) -> tuple[Tensor, Tensor]:
    """:func:`power_iteration` that also returns its last unit vector ``(*L, n)`` (the estimate of the top right
    singular vector), for a later warm start after the operator changed a little."""
    sigma = torch.ones(*v.shape[:-1], 1, dtype=v.dtype, device=v.device)
    for _ in range(iterations):
        w = normal(v)
        nrm = torch.linalg.vector_norm(w, dim=-1, keepdim=True)
        sigma = nrm.sqrt()
        v = w / nrm.clamp_min(torch.finfo(w.dtype).tiny)  # a zero operator: v = 0
    return sigma, v


def update_primal_weight(omega: Tensor, d_primal: Tensor, d_dual: Tensor, mask: Tensor | None = None,
                         smoothing: float = 0.5, max_change: float | None = None) -> Tensor:
    """PDLP's primal-weight update at a restart: ``log omega <- s log(d_dual / d_primal) + (1 - s) log omega``.

    ``d_primal``, ``d_dual``: the distances ``(*L, 1)`` the primal and dual iterates moved since the
    last restart; ``s = smoothing`` (PDLP's 0.5: ``omega <- sqrt(omega * d_dual / d_primal)``);
    problems where either distance is ~0 (or where ``mask`` is false) keep their weight.  ``max_change``:
    the new weight stays within ``[omega / max_change, omega * max_change]`` (``None``: unbounded, PDLP's).
    """
    ok = (d_primal > 1e-10) & (d_dual > 1e-10)
    if mask is not None:
        ok = ok & mask
    new = torch.exp(smoothing * torch.log(d_dual.clamp_min(1e-300) / d_primal.clamp_min(1e-300))
                    + (1 - smoothing) * torch.log(omega))
    if max_change is not None:
        new = torch.minimum(torch.maximum(new, omega / max_change), omega * max_change)
    return torch.where(ok, new, omega)


def restart_due(error: Tensor, last: Tensor, previous: Tensor, since: Tensor, iteration: int) -> Tensor:
    """cuPDLP's restart test ``(*L,)`` on a candidate's error against the last restart's and the previous check's."""
    return ((error <= RESTART_SUFFICIENT * last) | ((error <= RESTART_NECESSARY * last) & (error > previous))
            | (since >= RESTART_ARTIFICIAL * iteration))
