"""The ``robrel`` command: the parser, :func:`main`, one-line errors and the exit codes.

Exit status: 0 every audit succeeded; 1 some audit failed (the others are reported; the last stderr
line names the failed audits); 2 bad input
or usage, or an output file that cannot be written (disk full, permission): no report is written
then (solved audits stay in the journal, so ``--resume`` redoes nothing); 130 interrupted.  Errors
are one line on stderr (``--debug``: the traceback).

A subcommand is a module with ``add_parser(subparsers) -> None`` (which sets the ``run`` default)
and ``run(args) -> int`` (and, when its name is not the module's, ``NAME``); adding one is an import and an
entry in :data:`COMMANDS`.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from typing import Sequence

from . import audit_command, audit_prefs_command, model_selection_command, plot_command, validate_command
from .common import UsageError, default_bundle

__all__ = ["main", "build_parser", "default_bundle", "COMMANDS"]

#: The subcommands, in the order of ``robrel --help``.
COMMANDS = (audit_command, audit_prefs_command, model_selection_command, plot_command, validate_command)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        self.print_usage(sys.stderr)
        raise UsageError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    """The ``robrel`` parser with every subcommand of :data:`COMMANDS`."""
    p = _Parser(prog="robrel", description="Robust audits of rewards learned from feedback (Rob-ReL).")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    for command in COMMANDS:
        command.add_parser(sub)
    return p


def _one_line(msg: str) -> str:
    return " ".join(str(msg).split())


def _fail(msg: str) -> int:
    print(f"robrel: error: {_one_line(msg)}", file=sys.stderr)
    return 2


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"robrel: warning: {_one_line(str(message))}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` (default: ``sys.argv[1:]``); return the exit status."""
    parser = build_parser()
    raw = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(raw)
    except UsageError as exc:
        return _fail(str(exc))
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    if args.command is None:
        parser.print_usage(sys.stderr)
        names = [getattr(c, "NAME", c.__name__.rsplit(".", 1)[-1].removesuffix("_command").replace("_", "-"))
                 for c in COMMANDS]
        return _fail(f"robrel: a command is required ({', '.join(names)})")
    old = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        return _run(args, "--debug" in raw)
    finally:
        warnings.showwarning = old


def _run(args: argparse.Namespace, debug: bool) -> int:
    from ..errors import RobrelError

    try:
        return args.run(args)
    except (UsageError, RobrelError, OSError) as exc:
        if debug:
            raise
        return _fail(str(exc))
    except KeyboardInterrupt:
        print("robrel: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - one line unless --debug
        if debug:
            raise
        return _fail(f"internal error {type(exc).__name__}: {exc} (run with --debug for a traceback)")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
