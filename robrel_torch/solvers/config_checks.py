"""Validation of the solver configs' fields (:class:`~robrel_torch.solvers.pdsm.PDSMConfig`,
:class:`~robrel_torch.solvers.pdhg.PDHGConfig`, :class:`~robrel_torch.solvers.lp.LPConfig`).

Each check tests the field's type before comparing it, so that a wrong type (``tol="x"``, ``tol=torch.ones(2)``,
``check_every=None``) is an :class:`~robrel_torch.errors.InputDataError` naming the field, not a ``TypeError``
from ``<`` or an "ambiguous truth value" from a tensor.  ``bool`` is not a number here (``True < 2`` would pass).
"""

from __future__ import annotations

import math
from typing import Sequence

from ..errors import InputDataError
from ..model.tensor_input import is_real

__all__ = ["check_int", "check_real", "check_flag", "check_choice"]


def check_int(value: object, name: str, low: int = 1) -> None:
    """``value`` is an ``int >= low``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        what = "a positive integer" if low == 1 else f"an integer >= {low}"
        raise InputDataError(f"{name} must be {what}, got {value!r}")


def check_real(value: object, name: str, *, low: float = 0.0, low_open: bool = True, high: float | None = None,
               optional: bool = False) -> None:
    """``value`` is a finite ``int`` or ``float`` above ``low`` (or equal, unless ``low_open``) and at most ``high``;
    ``None`` passes when ``optional``."""
    if optional and value is None:
        return
    ok = (is_real(value) and math.isfinite(value)
          and (value > low if low_open else value >= low) and (high is None or value <= high))
    if not ok:
        left = "(" if low_open else "["
        what = f"a finite number in {left}{low:g}, {high:g}]" if high is not None else \
            ("a positive finite number" if (low == 0 and low_open) else f"a finite number {'>' if low_open else '>='} {low:g}")
        raise InputDataError(f"{name} must be {what}{' or None' if optional else ''}, got {value!r}")


def check_flag(value: object, name: str, optional: bool = False) -> None:
    """``value`` is ``True`` or ``False`` (or ``None`` when ``optional``)."""
    if not (isinstance(value, bool) or (optional and value is None)):
        raise InputDataError(f"{name} must be true or false{' or None' if optional else ''}, got {value!r}")


def check_choice(value: object, name: str, choices: Sequence[str]) -> None:
    """``value`` is one of the strings ``choices``."""
    if not isinstance(value, str) or value not in choices:
        raise InputDataError(f"{name} must be one of {tuple(choices)}, got {value!r}")
