"""The manifest ``bundle.toml``: loading it, and typed values whose errors name the key.

Every error is an :class:`~robrel_torch.errors.InputDataError` reading
``bundle.toml: KEY: what was expected`` (``KEY`` dotted, with list indices: ``demonstration[0].t``).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any, Sequence

from ..errors import InputDataError
from .bundle import FORMAT, MANIFEST

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["TOP_KEYS", "manifest_error", "check_keys", "as_int", "as_number", "as_text", "load_toml",
           "load_manifest"]

#: The manifest's top-level keys and tables.
TOP_KEYS = ("format", "horizon", "states", "actions", "reward", "environment", "application", "demonstration",
            "policy_comparison", "linear_feedback", "feedback", "solver")
REQUIRED_KEYS = ("format", "horizon", "states", "actions", "application")


def manifest_error(key: str, message: str) -> InputDataError:
    """``bundle.toml: KEY: MESSAGE``."""
    return InputDataError(f"{MANIFEST}: {key}: {message}")


def check_keys(table: Any, key: str, allowed: Sequence[str], required: Sequence[str] = ()) -> dict:
    """``table`` itself after checking that it is a table with only ``allowed`` and every ``required`` key."""
    if not isinstance(table, dict):
        raise manifest_error(key, f"expected a table, got {type(table).__name__}")
    for k in table:
        if k not in allowed:
            raise manifest_error(f"{key}.{k}" if key else k, f"unknown key; allowed keys: {', '.join(allowed)}")
    for k in required:
        if k not in table:
            raise manifest_error(f"{key}.{k}" if key else k, "missing required key")
    return table


def as_int(v: Any, key: str, lo: int = 0, hi: int | None = None) -> int:
    """An integer (not a bool) in ``lo..hi-1`` (``hi=None``: no upper bound)."""
    if isinstance(v, bool) or not isinstance(v, int):
        raise manifest_error(key, f"expected an integer, got {v!r}")
    if v < lo or (hi is not None and v >= hi):
        raise manifest_error(key, f"{v} out of range {lo}..{hi - 1}" if hi is not None
                             else f"expected an integer >= {lo}, got {v}")
    return v


def as_number(v: Any, key: str) -> float:
    """A finite number (int or float, not a bool) as a float."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise manifest_error(key, f"expected a number, got {v!r}")
    if not math.isfinite(v):
        raise manifest_error(key, f"expected a finite number, got {v!r}")
    return float(v)


def as_text(v: Any, key: str) -> str:
    """A non-empty string."""
    if not isinstance(v, str) or v.strip() == "":
        raise manifest_error(key, f"expected a non-empty string, got {v!r}")
    return v


def load_toml(path: Path, shown: str) -> dict:
    """Parse the UTF-8 (BOM accepted) TOML file ``path``; errors name it as ``shown``."""
    try:
        return tomllib.loads(path.read_bytes().decode("utf-8-sig"))
    except FileNotFoundError:
        raise InputDataError(f"{shown}: not found") from None
    except OSError as exc:
        raise InputDataError(f"{shown}: cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise InputDataError(f"{shown}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputDataError(f"{shown}: invalid TOML ({exc})") from None


def load_manifest(root: Path) -> dict:
    """The manifest of the bundle directory ``root``, its top-level keys and ``format`` checked."""
    if not root.exists():
        raise InputDataError(f"{root}: bundle directory not found")
    if not root.is_dir():
        raise InputDataError(f"{root}: not a directory (a bundle is a directory holding {MANIFEST})")
    path = root / MANIFEST
    if not path.is_file():
        raise InputDataError(f"{MANIFEST}: not found in {root}")
    man = load_toml(path, MANIFEST)
    check_keys(man, "", sorted(TOP_KEYS), REQUIRED_KEYS)
    if man["format"] != FORMAT:
        raise manifest_error("format", f"expected \"{FORMAT}\", got {man['format']!r}")
    return man
