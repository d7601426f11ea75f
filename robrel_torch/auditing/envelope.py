"""Differentiable bounds: ``m`` and ``M`` as functions of the application occupancies.

``m(c) = min_{r in R} <c, r>`` is concave in ``c`` (a minimum of linear functions) and, by the
envelope theorem, ``dm/dc = r_m`` (the minimising reward) wherever the minimiser is unique;
likewise ``dM/dc = r_M``.  The feasible set does not depend on the application, so with
``c = d^pi1 - d^pi2`` the gradients are ``dm/dd^pi1 = r_m``, ``dm/dd^pi2 = -r_m``.  A policy can
then be trained to maximise its worst-case improvement ``m``.

The gradients are exact when the minimiser is: with the LP (what ``method="auto"`` runs on
small problems).  When ``"auto"`` (or the caller) picks a first-order solver (PDSM, PDHG) the
gradient is the reward of the approximate minimiser it returns, as accurate as that solve.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from ..model.scalar_input import check_choice
from ..solvers.table import METHODS, SolverConfig, check_config, solve_bounds
from ..errors import InputDataError
from ..model.feasible_set import FeasibleSet, require_feasible_set

__all__ = ["differentiable_bounds"]


class _Bounds(torch.autograd.Function):
    @staticmethod
    def forward(d_pi1: Tensor, d_pi2: Tensor, fs: FeasibleSet, method: str, config):  # type: ignore[override]
        c = (d_pi1 - d_pi2).detach().to(fs.space.device, fs.space.dtype)
        lo, hi = solve_bounds(fs, c, method=method, config=config)
        return lo.value.to(d_pi1.dtype), hi.value.to(d_pi1.dtype), lo.reward.to(d_pi1.dtype), hi.reward.to(d_pi1.dtype)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:  # type: ignore[override]
        _, _, r_min, r_max = output
        ctx.save_for_backward(r_min, r_max)
        ctx.mark_non_differentiable(r_min, r_max)

    @staticmethod
    @once_differentiable
    def backward(ctx, g_m: Tensor, g_M: Tensor, _g_rmin: Tensor, _g_rmax: Tensor):  # type: ignore[override]
        r_min, r_max = ctx.saved_tensors
        grad = g_m[..., None, None, None] * r_min + g_M[..., None, None, None] * r_max
        return grad, -grad, None, None, None


def differentiable_bounds(
    fs: FeasibleSet,
    d_pi1: Tensor,
    d_pi2: Tensor,
    *,
    method: str = "auto",
    config: SolverConfig | None = None,
) -> tuple[Tensor, Tensor]:
    """``(m, M)`` of ``<d_pi1 - d_pi2, r>`` over ``fs``, differentiable in both occupancies.

    Args:
        fs: a single or batched feasible set.
        d_pi1, d_pi2: ``(*batch, H, S, A)`` occupancies (may require grad).
        method: ``"auto"`` (default, as everywhere: the solver table's choice by size, the exact LP on
            small problems), ``"lp"`` (exact minimisers, hence exact envelope gradients), ``"pdsm"`` or
            ``"pdhg"`` (approximate minimisers: the gradient is the returned reward).
        config: the solver's config (it names its solver under ``"auto"``).

    Backward: ``dm/dd_pi1 = r_m``, ``dM/dd_pi1 = r_M`` and the negatives for ``d_pi2`` (a
    supergradient of the concave ``m`` / subgradient of the convex ``M`` where the optimum is
    not unique).
    """
    require_feasible_set(fs, "differentiable_bounds")
    check_choice(method, "method", METHODS)
    check_config(config)
    shape = fs.batch_shape + tuple(fs.space.shape)
    for name, d in (("d_pi1", d_pi1), ("d_pi2", d_pi2)):
        if not isinstance(d, Tensor) or not d.is_floating_point():
            raise InputDataError(f"{name}: expected a floating tensor (it may require grad), got "
                                 f"{type(d).__name__ if not isinstance(d, Tensor) else d.dtype}")
        if tuple(d.shape) != shape:
            raise InputDataError(f"{name}: expected shape {shape}, got {tuple(d.shape)}")
    m, M, _, _ = _Bounds.apply(d_pi1, d_pi2, fs, method, config)
    return m, M
