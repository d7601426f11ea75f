"""The one check of a ``device=`` argument: an unavailable device is an :class:`InputDataError`.

Without it a machine without CUDA ends ``device="cuda"`` in torch's raw ``AssertionError: Torch
not compiled with CUDA enabled`` deep inside the first tensor moved.  Every entry point that takes
a device (:meth:`RewardSpace.to <robrel_torch.model.rewards.RewardSpace.to>`, :meth:`FeasibleSet.to
<robrel_torch.model.feasible_set.FeasibleSet.to>`, :func:`~robrel_torch.auditing.pipeline.audit`,
:func:`~robrel_torch.solvers.table.solve_bounds`, ``robrel audit --device``) calls :func:`check_device`.
"""

from __future__ import annotations

import torch

from ..errors import InputDataError

__all__ = ["check_device"]


def check_device(device: torch.device | str | None) -> torch.device | None:
    """``device`` as a :class:`torch.device` (``None`` stays ``None``: the caller's default).

    Raises:
        InputDataError: not a device name, a device type other than ``cpu`` and ``cuda`` (the
            solvers need float64), CUDA not available, or a CUDA index this machine does not have.
    """
    if device is None:
        return None
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise InputDataError(f"device {str(device)!r}: not a torch device (expected 'cpu' or 'cuda[:N]')") from None
    if dev.type == "cpu":
        return dev
    if dev.type != "cuda":
        raise InputDataError(f"device {str(device)!r}: robrel_torch runs on 'cpu' or 'cuda[:N]' (float64 tensors)")
    if not torch.cuda.is_available():
        raise InputDataError(f"device {str(device)!r}: CUDA is not available on this machine "
                             "(torch.cuda.is_available() is False)")
    count = torch.cuda.device_count()
    if dev.index is not None and dev.index >= count:
        raise InputDataError(f"device {str(device)!r}: this machine has {count} CUDA device(s), cuda:0 to "
                             f"cuda:{count - 1}")
    return dev
