"""Reading a user's path argument: ``str`` or ``os.PathLike``, else an :class:`InputDataError` naming it.

``Path(None)`` raises ``TypeError: expected str, bytes or os.PathLike object, not NoneType``, which names neither the
argument nor the function.  Bytes are refused too (``Path(b"x")`` fails the same way; decode them first).
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import InputDataError

__all__ = ["as_path"]


def as_path(path: object, name: str) -> Path:
    """``Path(path)`` for a ``str`` or ``os.PathLike``; an empty string is refused (it would mean the current folder)."""
    if not isinstance(path, (str, os.PathLike)):
        raise InputDataError(f"{name}: expected a path (str or os.PathLike), got {type(path).__name__}")
    if isinstance(path, str) and not path.strip():
        raise InputDataError(f"{name}: empty path")
    return Path(path)
