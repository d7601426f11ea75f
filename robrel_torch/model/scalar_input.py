"""Validation of scalar arguments, for every layer (this is the lowest): the solver configs' fields
(:class:`~robrel_torch.solvers.pdsm.PDSMConfig`, :class:`~robrel_torch.solvers.pdhg.PDHGConfig`,
:class:`~robrel_torch.solvers.lp.LPConfig`), and the sizes, budgets, seeds, dtypes and flags of the public functions
(the finite-sample API, the training loop, the readers, the auditing helpers).

Each check tests the value's type before comparing it, so that a wrong type (``tol="x"``, ``tol=torch.ones(2)``,
``check_every=None``) is an :class:`~robrel_torch.errors.InputDataError` naming the argument, not a ``TypeError``
from ``<`` or an "ambiguous truth value" from a tensor.  ``bool`` is not a number here (``True < 2`` would pass);
NumPy scalars are (``np.int64(100)`` from an array's arithmetic).  The checks return the value as a Python ``int``
or ``float``, which the configs store.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from ..errors import InputDataError
from .tensor_input import is_integer, is_real

__all__ = ["check_int", "check_real", "check_flag", "is_choice", "check_choice", "check_shape", "check_seed",
           "check_float_dtype", "check_generator", "SEED_RANGE", "INT64_MAX"]

#: What ``torch.Generator.manual_seed`` takes: a 64-bit integer, signed or unsigned.
SEED_RANGE = (-(2 ** 63), 2 ** 64 - 1)


#: The largest integer a count, size or budget may take: torch indexes with int64.
INT64_MAX = 2 ** 63 - 1


def check_int(value: object, name: str, low: int = 1, high: int | None = None) -> int:
    """``value`` is an integer in ``[low, high]`` (``high`` defaults to :data:`INT64_MAX`); returned as an ``int``."""
    if not is_integer(value) or value < low or value > (INT64_MAX if high is None else high):
        what = "a positive integer" if low == 1 else f"an integer >= {low}"
        if high is not None:
            what = f"an integer in [{low}, {high}]"
        elif is_integer(value) and value > INT64_MAX:
            what = f"{what}, at most 2**63 - 1"
        raise InputDataError(f"{name} must be {what}, got {value!r}")
    return int(value)  # type: ignore[arg-type]


def check_real(value: object, name: str, *, low: float = 0.0, low_open: bool = True, high: float | None = None,
               optional: bool = False) -> float | None:
    """``value`` is a finite real number above ``low`` (or equal, unless ``low_open``) and at most ``high``;
    ``None`` passes when ``optional``.  Returned as a ``float`` (or ``None``)."""
    if optional and value is None:
        return None
    ok = (is_real(value) and math.isfinite(value)
          and (value > low if low_open else value >= low) and (high is None or value <= high))
    if not ok:
        left = "(" if low_open else "["
        what = f"a finite number in {left}{low:g}, {high:g}]" if high is not None else \
            ("a positive finite number" if (low == 0 and low_open) else f"a finite number {'>' if low_open else '>='} {low:g}")
        raise InputDataError(f"{name} must be {what}{' or None' if optional else ''}, got {value!r}")
    return float(value)  # type: ignore[arg-type]


def check_flag(value: object, name: str, optional: bool = False) -> None:
    """``value`` is ``True`` or ``False`` (or ``None`` when ``optional``)."""
    if not (isinstance(value, bool) or (optional and value is None)):
        raise InputDataError(f"{name} must be true or false{' or None' if optional else ''}, got {value!r}")


def is_choice(value: object, choices: Sequence[str]) -> bool:
    """``value`` is one of the strings ``choices``; a non-string is not (``np.ones(3) in ("a",)`` would raise an
    "ambiguous truth value" error, and a tensor compares element-wise)."""
    return isinstance(value, str) and value in choices


def check_choice(value: object, name: str, choices: Sequence[str]) -> None:
    """``value`` is one of the strings ``choices``."""
    if not is_choice(value, choices):
        raise InputDataError(f"{name} must be one of {tuple(choices)}, got {value!r}")


def check_shape(shape: object, name: str = "shape") -> tuple[int, int, int]:
    """``shape`` is ``(H, S, A)``, three positive integers; returned as a tuple of ``int``."""
    try:
        parts = tuple(shape)  # type: ignore[arg-type]
    except TypeError:
        parts = ()
    if (isinstance(shape, (str, bytes, dict)) or len(parts) != 3
            or not all(is_integer(v) and 1 <= v <= INT64_MAX for v in parts)):
        raise InputDataError(f"{name} must be (H, S, A), three positive integers, got {shape!r}")
    return tuple(int(v) for v in parts)  # type: ignore[return-value]


def check_seed(seed: object, name: str = "seed") -> int:
    """``seed`` is an integer that ``torch.Generator.manual_seed`` takes (:data:`SEED_RANGE`)."""
    return check_int(seed, name, low=SEED_RANGE[0], high=SEED_RANGE[1])


def check_generator(generator: object, name: str = "generator") -> torch.Generator:
    """``generator`` is a ``torch.Generator`` (the seeded draws of the samplers and generators)."""
    if not isinstance(generator, torch.Generator):
        raise InputDataError(f"{name} must be a torch.Generator, got {type(generator).__name__}")
    return generator


def check_float_dtype(dtype: object, name: str = "dtype") -> torch.dtype:
    """``dtype`` is ``torch.float32`` or ``torch.float64``."""
    if not (isinstance(dtype, torch.dtype) and dtype in (torch.float32, torch.float64)):
        raise InputDataError(f"{name} must be torch.float32 or torch.float64, got {dtype!r}")
    return dtype
