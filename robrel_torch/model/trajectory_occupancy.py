"""The indicator occupancy of a trajectory: ``d^omega_h(s, a) = 1`` where ``(s_h, a_h) = (s, a)``, else 0.

With it a trajectory's return is a linear functional of the reward, ``G(omega; r) = <d^omega, r>``, so a
trajectory preference ``G(omega1; r) - G(omega2; r)`` is the objective ``c = d^omega1 - d^omega2`` of
every bound solver, exactly as a policy preference is ``d^pi1 - d^pi2``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..errors import InputDataError
from .scalar_input import check_shape
from .tensor_input import as_tensor

__all__ = ["trajectory_occupancy"]


def trajectory_occupancy(states: Tensor, actions: Tensor, shape: tuple[int, int, int], *,
                         dtype: torch.dtype = torch.float64, device: torch.device | str | None = None,
                         name: str = "trajectory") -> Tensor:
    """Indicator occupancies ``(*B, H, S, A)`` of trajectories given as index tensors ``states, actions (*B, H)``.

    Every stage of the result holds a single 1 (so it is an occupancy: each stage sums to 1).
    Built by one ``scatter`` (no loop over trajectories).  ``name`` is used in the error of an
    out-of-range index or a wrong length.
    """
    H, S, A = check_shape(shape)
    st, ac = as_tensor(states, f"{name}: states"), as_tensor(actions, f"{name}: actions")
    for what, x in (("states", st), ("actions", ac)):
        if x.is_floating_point() or x.is_complex() or x.dtype == torch.bool:
            raise InputDataError(f"{name}: {what} must be integer indices, got dtype {x.dtype}")
    if st.shape != ac.shape or st.dim() < 1 or st.shape[-1] != H:
        raise InputDataError(f"{name}: states and actions must both have shape (*B, H={H}), got "
                             f"{tuple(st.shape)} and {tuple(ac.shape)}")
    st, ac = st.to(torch.int64), ac.to(torch.int64)
    for what, x, n in (("state", st, S), ("action", ac, A)):
        bad = (x < 0) | (x >= n)
        if bool(bad.any()):
            where = tuple(int(i) for i in bad.nonzero()[0])
            raise InputDataError(f"{name}: {what} {int(x[where])} at step {where[-1]} is out of range 0..{n - 1}")
    flat = (st * A + ac).to(device)  # (*B, H) index into the (S*A) entries of each stage
    out = torch.zeros(*st.shape, S * A, dtype=dtype, device=flat.device)
    out.scatter_(-1, flat.unsqueeze(-1), 1.0)
    return out.reshape(*st.shape[:-1], H, S, A)
