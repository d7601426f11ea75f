"""Checking a report entry read back: the shape :mod:`~robrel_torch.io.report_format` writes (``robrel-report/1``).

``robrel audit --resume`` takes the entries of a journal's lines as finished audits and writes them into the report
unsolved.  A line that is JSON but not such an entry (a hand edit, a damaged disk block that still parses, a journal
of an older format) had gone into the report as it was: ``"m": "abc"`` ended the command in "internal error
ValueError: Unknown format code 'g'" after the report was written, a missing ``"m"`` in a ``KeyError``, and
``"m": NaN`` went into the report silently.  :func:`entry_problem` says what is wrong with such an entry, so the
journal can refuse it (:class:`~robrel_torch.io.journal.JournalError`) before anything is written.
"""

from __future__ import annotations

import math
from typing import Callable

from ..model.tensor_input import is_integer, is_real
from .report_format import CERTIFICATE_KEYS, RELAX_MODES

__all__ = ["entry_problem"]

Check = Callable[[object], "str | None"]


def _finite(v: object) -> str | None:
    return None if is_real(v) and math.isfinite(v) else f"expected a finite number, got {v!r}"


def _finite_or_null(v: object) -> str | None:
    return None if v is None else _finite(v)


def _text(v: object) -> str | None:
    return None if isinstance(v, str) else f"expected a string, got {v!r}"


def _flag(v: object) -> str | None:
    return None if isinstance(v, bool) else f"expected true or false, got {v!r}"


def _flag_or_null(v: object) -> str | None:
    return None if v is None else _flag(v)


def _count_or_null(v: object) -> str | None:
    return None if v is None or (is_integer(v) and v >= 0) else f"expected a count or null, got {v!r}"


def _numbers(v: object) -> str | None:
    """A list of finite numbers, nested to any depth (a reward: ``(H, S, A)`` lists, or ``theta``)."""
    if not isinstance(v, list) or not v:
        return f"expected a non-empty list of numbers, got {'an empty list' if v == [] else type(v).__name__}"
    for x in v:
        problem = _numbers(x) if isinstance(x, list) else _finite(x)
        if problem:
            return problem
    return None


def _list_of(check: Check) -> Check:
    def each(v: object) -> str | None:
        if not isinstance(v, list):
            return f"expected a list, got {type(v).__name__}"
        return next((f"[{i}]: {p}" for i, x in enumerate(v) if (p := check(x))), None)
    return each


def _record(fields: dict[str, Check], optional: dict[str, Check] | None = None) -> Check:
    """An object with exactly the keys of ``fields`` (and any of ``optional``), each passing its check."""
    optional = optional or {}

    def check(v: object) -> str | None:
        if not isinstance(v, dict):
            return f"expected an object, got {type(v).__name__}"
        missing = [k for k in fields if k not in v]
        unknown = [k for k in v if k not in fields and k not in optional]
        if missing or unknown:
            what = [f"missing {', '.join(map(repr, missing))}"] if missing else []
            what += [f"unknown {', '.join(map(repr, unknown))}"] if unknown else []
            return "; ".join(what)
        for key, value in v.items():
            problem = {**fields, **optional}[key](value)
            if problem:
                return f"{key!r}: {problem}"
        return None
    return check


def _mode(v: object) -> str | None:
    return None if isinstance(v, str) and v in RELAX_MODES else f"expected one of {', '.join(RELAX_MODES)}, got {v!r}"


_SOLVER = _record({"method": _text, "iterations": _count_or_null, "max_violation": _finite, "seconds": _finite})
_ESTIMATE = _record({"x": _finite, "source": _text, "worst_case_loss": _finite, "in_feasible_set": _flag_or_null})
_CERTIFICATE = _record({key: _finite_or_null for key in CERTIFICATE_KEYS})
_RELAXATION = _record({"mode": _mode, "total": _finite,
                       "relaxed": _list_of(_record({"constraint": _text, "delta": _finite}))})
_AUDIT = _record({"audit": _text, "m": _finite, "M": _finite, "x_robust": _finite, "uninformativeness": _finite,
                  "estimates": _list_of(_ESTIMATE), "solver": _SOLVER, "reward_min": _numbers,
                  "reward_max": _numbers}, {"certificate": _CERTIFICATE, "relaxation": _RELAXATION})
_REWARD = _record({"audit": _text, "center": _numbers, "radius": _finite, "diameter": _finite, "lower": _numbers,
                   "upper": _numbers, "center_in_feasible_set": _flag,
                   "estimates": _list_of(_record({"source": _text, "worst_case_loss": _finite,
                                                  "in_feasible_set": _flag})),
                   "solver": _SOLVER})
_ERROR = _record({"audit": _text, "error": _record({"type": _text, "message": _text},
                                                   {"conflicting": _list_of(_text)})})


def entry_problem(entry: object, application: str) -> str | None:
    """What is wrong with ``entry`` as a report entry of a bundle whose ``[application] kind`` is ``application``
    (``"policy"``, ``"trajectory"`` or ``"reward"``), in a few words naming the key; ``None`` when nothing is.

    An entry is a failed audit's (``audit``, ``error``), or a solved audit's with exactly the keys
    :func:`~robrel_torch.io.report_format.audit_entries` writes (:func:`~robrel_torch.io.report_format.reward_entries`
    for ``"reward"``), every number finite (the certificate's bounds may be ``null``).
    """
    if isinstance(entry, dict) and "error" in entry:
        return _ERROR(entry)
    return (_REWARD if application == "reward" else _AUDIT)(entry)
