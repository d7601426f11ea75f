"""The ``[solver]`` table of a manifest or of a settings file (``robrel audit --settings TOML``).

Keys: ``method = "auto" | "lp" | "pdsm" | "pdhg"`` and the options ``iterations``, ``step_size``,
``radius``, ``time_limit``.  This module checks their types only; which method takes which option
is :mod:`robrel_torch.app.solver_options`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from ..errors import InputDataError
from .bundle import MANIFEST
from .manifest import as_int, as_number, check_keys, manifest_error

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["SOLVER_METHODS", "SOLVER_OPTIONS", "SOLVER_KEYS", "parse_solver", "read_solver_settings"]

#: The values of ``method`` (``robrel_torch.solvers.table.METHODS``).
SOLVER_METHODS = ("auto", "lp", "pdsm", "pdhg", "cutting-plane")
#: The options a ``[solver]`` table may give.
SOLVER_OPTIONS = ("iterations", "step_size", "radius", "time_limit")
SOLVER_KEYS = ("method",) + SOLVER_OPTIONS


def parse_solver(table: Any) -> dict:
    """The checked ``[solver]`` table as a dict (numbers as ``int`` / ``float``); errors name ``solver.KEY``."""
    solver = dict(check_keys(table, "solver", SOLVER_KEYS))
    if "method" in solver and solver["method"] not in SOLVER_METHODS:
        allowed = ", ".join(f'"{m}"' for m in SOLVER_METHODS)
        raise manifest_error("solver.method", f"expected one of {allowed}, got {solver['method']!r}")
    if "iterations" in solver:
        as_int(solver["iterations"], "solver.iterations", 1)
    for key in ("step_size", "radius", "time_limit"):
        if key in solver:
            if as_number(solver[key], f"solver.{key}") <= 0:
                raise manifest_error(f"solver.{key}", f"expected a positive number, got {solver[key]!r}")
            solver[key] = float(solver[key])
    return solver


def read_solver_settings(path: str | os.PathLike) -> dict:
    """A settings file holding only a ``[solver]`` table (the manifest's keys), e.g. ``audits/road_paper_settings.toml``."""
    p = Path(path)
    try:
        table = tomllib.loads(p.read_bytes().decode("utf-8-sig"))
    except FileNotFoundError:
        raise InputDataError(f"{p}: settings file not found") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputDataError(f"{p}: not a UTF-8 TOML file ({exc})") from None
    try:
        unknown = sorted(set(table) - {"solver"})
        if unknown:
            raise manifest_error(unknown[0], "unknown key; a settings file holds only a [solver] table")
        return parse_solver(table.get("solver", {}))
    except InputDataError as exc:
        raise InputDataError(str(exc).replace(f"{MANIFEST}:", f"{p}:", 1)) from None
