"""Shape broadcasting without torch's symbolic-shape machinery.

``torch.broadcast_shapes`` goes through ``torch._refs``, whose first use imports
``torch.fx.experimental.symbolic_shapes`` and sympy: about 0.4 s of every ``robrel audit``.
:func:`broadcast_shapes` is the same rule in a few lines of Python.
"""

from __future__ import annotations

from typing import Sequence

import torch

from ..errors import InputDataError

__all__ = ["broadcast_shapes"]


def broadcast_shapes(*shapes: Sequence[int]) -> torch.Size:
    """The broadcast of ``shapes`` (NumPy's rule, as ``torch.broadcast_shapes``): aligned on the right,
    each dimension equal or 1.  Raises :class:`InputDataError` naming the shapes that do not broadcast."""
    ndim = max((len(s) for s in shapes), default=0)
    out = [1] * ndim
    for shape in shapes:
        for i, n in enumerate(shape, ndim - len(shape)):
            n = int(n)
            if n == 1 or n == out[i]:
                continue
            if out[i] != 1:
                raise InputDataError(f"shapes {', '.join(str(tuple(s)) for s in shapes)} do not broadcast together")
            out[i] = n
    return torch.Size(out)
