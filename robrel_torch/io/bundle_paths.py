"""Paths inside a bundle: every file a bundle names must stay inside its directory (symlinks
resolved), and :func:`bundle_digest` fingerprints the directory's files."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

from ..errors import InputDataError
from .bundle import MANIFEST
from .manifest import as_text, manifest_error

__all__ = ["resolve_in_bundle", "fixed_file", "bundle_digest"]


def _real(p: Path, what: str) -> Path:
    """``p.resolve()``; a symlink loop, a NUL byte or an over-long name is an :class:`InputDataError`."""
    try:
        return p.resolve()
    except RuntimeError:  # Python < 3.13: symlink loop
        raise InputDataError(f"{what}: symlink loop") from None
    except ValueError as exc:  # embedded NUL byte
        raise InputDataError(f"{what}: invalid path ({exc})") from None
    except OSError as exc:
        raise InputDataError(f"{what}: invalid path ({exc.strerror or exc})") from None


def _is_file(p: Path) -> bool:
    try:
        return p.is_file()
    except (OSError, ValueError):
        return False


def _is_dir(p: Path) -> bool:
    try:
        return p.is_dir()
    except (OSError, ValueError):
        return False


def resolve_in_bundle(root: Path, rel: Any, key: str) -> Path:
    """``root / rel`` after checking that it stays inside the bundle (symlinks resolved) and is a file.

    ``key`` is the manifest key that names the file (for the error messages).
    """
    rel = as_text(rel, key)
    if "\x00" in rel:
        raise manifest_error(key, f"path {rel!r} contains a NUL character")
    if Path(rel).is_absolute():
        raise manifest_error(key, f"path '{rel}' is absolute; expected a path relative to the bundle directory")
    base = _real(root, str(root))
    p = _real(root / rel, f"{MANIFEST}: {key}: path '{rel}'")
    if p != base and base not in p.parents:
        raise manifest_error(key, f"path '{rel}' leaves the bundle directory")
    if not _is_file(p):
        raise manifest_error(key, f"file '{rel}' not found in the bundle" + (" (it is a directory)" if _is_dir(p) else ""))
    return p


def fixed_file(root: Path, name: str) -> Path | None:
    """The resolved path of the fixed-name file ``root / name``, ``None`` when absent; a symlink out of
    the bundle is an error."""
    p = root / name
    if not (p.exists() or p.is_symlink()):
        return None
    base = _real(root, str(root))
    rp = _real(p, name)
    if base not in rp.parents:
        raise InputDataError(f"{name}: the file leaves the bundle directory (symlink to {rp})")
    return rp


def bundle_digest(path: str | os.PathLike) -> str:
    """SHA-256 over every file of the bundle directory (relative paths and contents)."""
    root = Path(path)
    h = hashlib.sha256()
    for p in sorted(q for q in root.rglob("*") if q.is_file()):
        rel = p.relative_to(root).as_posix()
        if "__pycache__" in rel:
            continue
        h.update(rel.encode() + b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()
