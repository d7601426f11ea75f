"""Pieces the subcommands share: the usage error, argument types, the bundled example, bundle paths."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

__all__ = ["UsageError", "positive_int", "positive_float", "default_bundle", "bundle_root", "inside",
           "add_debug", "failure_line", "FAILURES_NAMED"]

#: The last stderr line of a run with failed audits names at most this many (the report has them all).
FAILURES_NAMED = 5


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


def thread_count(v: str) -> int:
    """An argparse type: an integer in ``1..max_threads()`` (:func:`~robrel_torch.auditing.threads.max_threads`)."""
    from ..auditing.threads import max_threads

    i = positive_int(v)
    if i > max_threads():
        raise argparse.ArgumentTypeError(f"expected at most {max_threads()} threads (8 per CPU here), got {v!r}")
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
    """The road example shipped with the package (:func:`robrel_torch.io.examples.example_bundle`).

    Raises:
        InputDataError: the package was installed without its examples.
    """
    from ..io.examples import example_bundle

    return example_bundle()


def bundle_root(arg: str | None) -> tuple[Path, str]:
    """``(directory, name shown in the report)`` of the ``BUNDLE`` argument; ``None``: the bundled example."""
    if arg is not None:
        if not arg.strip():
            raise UsageError("BUNDLE: an empty path; give the bundle directory (or none: the bundled example)")
        return Path(arg), arg
    root = default_bundle()
    return root, str(root)


def inside(p: Path, root: Path) -> bool:
    """Whether ``p`` is ``root`` or lies under it (symlinks resolved)."""
    p, root = p.resolve(), root.resolve()
    return p == root or root in p.parents


def failure_line(failures: list[tuple[str, str, str]], total: int, what: str = "failed") -> str:
    """The one stderr line that ends a run with failed audits (exit 1), whatever goes to stdout.

    ``failures``: ``(audit, error type, message)``; ``total``: the audits of the run.  E.g.
    ``robrel: 1 of 3 audits failed: monday (InfeasibleFeedbackError: preferences.csv rows 2, 7 ...)``;
    past :data:`FAILURES_NAMED` failures the rest are counted, not named.
    """
    named = [f"{name} ({kind}: {' '.join(str(msg).split())})" for name, kind, msg in failures[:FAILURES_NAMED]]
    more = len(failures) - len(named)
    tail = f"; and {more} more (see the report)" if more else ""
    noun = "audit" if total == 1 else "audits"
    return f"robrel: {len(failures)} of {total} {noun} {what}: {'; '.join(named)}{tail}"
