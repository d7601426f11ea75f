"""Reading a user's argument as a tensor, with the error naming the argument.

``torch.as_tensor(None)`` raises ``RuntimeError: Could not infer dtype of NoneType`` and ``torch.as_tensor("x",
dtype=...)`` a ``TypeError``; neither says which argument was wrong.  :func:`as_tensor` turns both into an
:class:`~robrel_torch.errors.InputDataError` that names it.  Strings and dicts are refused up front: torch reads
some of them (a ``str`` of digits as a byte tensor under some dtypes) into nonsense rather than an error.
"""

from __future__ import annotations

import numbers

import torch
from torch import Tensor

from ..errors import InputDataError

__all__ = ["as_tensor", "as_real_tensor", "is_real", "is_integer"]


def as_tensor(x: object, name: str, dtype: torch.dtype | None = None,
              device: torch.device | str | None = None) -> Tensor:
    """``torch.as_tensor(x, dtype, device)``, or an :class:`InputDataError` naming ``name`` when ``x`` is not
    numbers (``None``, a string, a dict, a ragged list, ...)."""
    if x is None or isinstance(x, (str, bytes, dict)):
        raise InputDataError(f"{name}: expected a tensor of numbers, got {type(x).__name__}")
    try:
        return torch.as_tensor(x, dtype=dtype, device=device)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise InputDataError(f"{name}: expected a tensor of numbers, got {type(x).__name__} "
                             f"({str(exc).splitlines()[0]})") from None


def as_real_tensor(x: object, name: str) -> Tensor:
    """:func:`as_tensor` of real numbers: a ``bool`` or complex tensor is an :class:`InputDataError` naming ``name``,
    and integers become float64 (a loss or a coordinate is a real number)."""
    t = as_tensor(x, name)
    if t.dtype == torch.bool or t.is_complex():
        raise InputDataError(f"{name}: expected real numbers, got a {t.dtype} tensor")
    return t if t.is_floating_point() else t.to(torch.float64)


def is_real(v: object) -> bool:
    """``v`` is a real number: a Python ``int`` or ``float`` or a NumPy scalar such as ``np.float32(2)`` or
    ``np.int64(3)``, not a ``bool`` (nor a tensor): what a numeric parameter takes (the solver configs' checks, a
    demonstration's sign, a ball's radius)."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def is_integer(v: object) -> bool:
    """``v`` is an integer: a Python ``int`` or a NumPy integer scalar, not a ``bool``."""
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)
