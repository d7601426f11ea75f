"""Pieces the subcommands share: the usage error, argument types, the bundled example, bundle paths."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

__all__ = ["UsageError", "positive_int", "positive_float", "default_bundle", "bundle_root", "inside",
           "add_debug"]


class UsageError(Exception):
    """A usage error: ``robrel`` prints it as one line and exits 2."""


def positive_int(v: str) -> int:
    """An argparse type: an integer >= 1."""
    try:
        i = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v!r}") from None
    if i < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v!r}")
    return i


def positive_float(v: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        x = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {v!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {v!r}")
    return x


def add_debug(parser: argparse.ArgumentParser) -> None:
    """``--debug``: tracebacks instead of one-line errors (read by :func:`robrel_torch.app.cli.main`)."""
    parser.add_argument("--debug", action="store_true", help="show tracebacks")


def default_bundle() -> Path:
    """The road example bundled with the package (repository layout: ``datasets/road``)."""
    import robrel_torch

    pkg = Path(robrel_torch.__file__).resolve().parent
    for cand in (pkg.parent / "datasets" / "road", pkg / "data" / "road"):
        if (cand / "bundle.toml").is_file():
            return cand
    return pkg.parent / "datasets" / "road"


def bundle_root(arg: str | None) -> tuple[Path, str]:
    """``(directory, name shown in the report)`` of the ``BUNDLE`` argument; ``None``: the bundled example."""
    from ..errors import InputDataError

    if arg is not None:
        return Path(arg), arg
    root = default_bundle()
    if not (root / "bundle.toml").is_file():
        raise InputDataError(f"bundled example not found at {root}")
    return root, str(root)


def inside(p: Path, root: Path) -> bool:
    """Whether ``p`` is ``root`` or lies under it (symlinks resolved)."""
    p, root = p.resolve(), root.resolve()
    return p == root or root in p.parents
