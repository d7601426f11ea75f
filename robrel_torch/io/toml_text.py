"""Writing TOML values and keys (the subset :func:`~robrel_torch.io.bundle_write.write_bundle` needs)."""

from __future__ import annotations

import math
import re
from typing import Any

import torch

from ..errors import InputDataError

__all__ = ["toml_value", "toml_key", "toml_table"]


def toml_value(v: Any) -> str:
    """A bool, int, finite float (``repr``: round-trips exactly), string, list / tuple or tensor as TOML."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise InputDataError(f"write_bundle: non-finite number {v}")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if torch.is_tensor(v):
        return toml_value(v.tolist())
    raise InputDataError(f"write_bundle: cannot write {type(v).__name__} to TOML")


def toml_key(k: str) -> str:
    """A bare key when possible, else a quoted one."""
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else toml_value(k)


def toml_table(header: str, items) -> list[str]:
    """The lines of a table: ``header`` (e.g. ``"[solver]"``), ``key = value`` per item, a blank line."""
    return [header] + [f"{k} = {toml_value(v)}" for k, v in items] + [""]
