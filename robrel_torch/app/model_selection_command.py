"""``robrel compare-assertions [BUNDLE]``: one audit of a bundle under several modelling assertions (model selection).

The bundle's feedback is the data; each assertion (the demonstrations as optimal or
``t``-suboptimal experts, the comparisons as hard, with a margin, relaxed, or as recorded) gives a
feasible set; each row of the table is that set's ``m``, ``M``, uninformativeness and
feasibility (:func:`robrel_torch.auditing.model_selection.compare_assertions`).  Outputs: the
table (stdout, or stderr when stdout carries ``--json -`` / ``--csv -``), ``--json`` (format
``robrel-assertions/1``), ``--csv`` and ``--figure`` (a PNG of the intervals ``[m, M]``).
Exit status 0, or 1 when some assertion's solve failed (the others are reported).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .common import UsageError, add_debug, bundle_root, inside, positive_float, positive_int
from .solver_options import METHODS, command_plan

__all__ = ["NAME", "FORMAT", "CSV_COLUMNS", "add_parser", "run", "selection_json", "selection_csv"]

#: The subcommand's name.
NAME = "compare-assertions"
#: The JSON document's format.
FORMAT = "robrel-assertions/1"
CSV_COLUMNS = ("assertion", "feasible", "slater_slack", "m", "M", "x_robust", "uninformativeness")


def _non_negative(v: str) -> float:
    try:
        x = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {v!r}") from None
    if not (math.isfinite(x) and x >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {v!r}")
    return x


def add_parser(subparsers) -> None:
    """Register ``compare-assertions`` and its options."""
    p = subparsers.add_parser(NAME, help="audit the same data under several assertions (model selection)")
    p.add_argument("bundle", nargs="?", help="bundle directory (default: the bundled road example)")
    p.add_argument("--audit", help="which audit (default: the first)")
    p.add_argument("--suboptimal", type=_non_negative, nargs="+", metavar="T",
                   help="thresholds t of the t-suboptimal expert (default 0.1, 0.2, 0.4 of H*(upper-lower))")
    p.add_argument("--margin", type=_non_negative, nargs="+", metavar="X",
                   help="margins of the comparisons (default 0.05 of H*(upper-lower))")
    p.add_argument("--relax", type=_non_negative, nargs="+", metavar="X",
                   help="relaxations of the comparisons (default 0.1 of H*(upper-lower))")
    p.add_argument("--btl", type=_probability, nargs="+", metavar="Q",
                   help="the comparisons as Bradley-Terry labels of probability at least Q (default 0.75)")
    p.add_argument("--method", choices=METHODS, help="solver (overrides [solver] method; default auto)")
    p.add_argument("--settings", metavar="TOML", help="a [solver] table overriding the manifest's")
    p.add_argument("--iterations", type=positive_int, help="pdsm, pdhg: iterations")
    p.add_argument("--step-size", type=positive_float, help="pdsm: fixed step alpha, runs the paper's schedule")
    p.add_argument("--time-limit", type=positive_float, help="lp, pdhg: time limit in seconds")
    p.add_argument("--json", metavar="FILE|-", help="write the table as JSON to FILE, or '-' for stdout")
    p.add_argument("--csv", metavar="FILE|-", help="write the table as CSV to FILE, or '-' for stdout")
    p.add_argument("--figure", metavar="PNG", help="write a figure of the intervals [m, M] (needs matplotlib)")
    add_debug(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Print (and write) the table; 0, or 1 when some assertion's solve failed."""
    import json

    from ..auditing.model_selection import compare_assertions, default_assertions
    from ..io.bundle_read import read_bundle
    from ..io.journal import atomic_write, check_writable

    if args.json == "-" and args.csv == "-":
        raise UsageError("--json - and --csv - cannot both write to stdout")
    root, shown = bundle_root(args.bundle)
    for opt, val in (("--json", args.json), ("--csv", args.csv), ("--figure", args.figure)):
        if val not in (None, "-") and inside(Path(val), root):
            raise UsageError(f"{opt} {val}: refusing to write inside the bundle directory {root}")
    bundle = read_bundle(root)
    for what, val in (("the JSON table", args.json), ("the CSV table", args.csv), ("the figure", args.figure)):
        if val not in (None, "-"):
            check_writable(Path(val), what)  # before any solving (creates the folder)
    if bundle.application == "reward":
        raise UsageError(f"{NAME} tabulates m and M: it needs [application] kind \"policy\" or \"trajectory\", "
                         "not \"reward\"")
    name = args.audit or next(iter(bundle.audits))
    if name not in bundle.audits:
        raise UsageError(f"--audit {name}: no such audit (audits: {', '.join(bundle.audits)})")
    data = bundle.audits[name]
    plan = command_plan(bundle, args.settings, {"method": args.method, "iterations": args.iterations,
                                                "step_size": args.step_size, "time_limit": args.time_limit})
    assertions = default_assertions(data, suboptimal=args.suboptimal, margins=args.margin, relaxations=args.relax,
                                    btl=args.btl)
    selection = compare_assertions(data, bundle.c, assertions, method=plan.method, config=plan.config)
    if args.json == "-":
        sys.stdout.write(json.dumps(selection_json(shown, name, selection), indent=2) + "\n")
    elif args.json is not None:
        atomic_write(Path(args.json), json.dumps(selection_json(shown, name, selection), indent=2) + "\n",
                     "the JSON table")
    if args.csv == "-":
        sys.stdout.write(selection_csv(selection))
    elif args.csv is not None:
        atomic_write(Path(args.csv), selection_csv(selection), "the CSV table")
    if args.figure is not None:
        from ..plots import plot_assertions

        plot_assertions(selection, args.figure, title=f"{shown}: audit {name}")
    out = sys.stderr if "-" in (args.json, args.csv) else sys.stdout
    print(f"audit {name} under {len(assertions)} assertions ({selection.method}, {selection.seconds:.3g} s)", file=out)
    print(selection.table(), file=out)
    return 1 if any(r.error for r in selection.rows) else 0


def _num(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def selection_json(bundle: str, audit: str, selection) -> dict:
    """``{"format", "bundle", "audit", "method", "seconds", "assertions": [row, ...]}``; a row's bounds are
    ``null`` when its feasible set is empty (or its solve failed, then with an ``error``)."""
    rows = [{"assertion": r.name, "feasible": r.feasible, "slater_slack": float(r.slater_slack), "m": _num(r.m),
             "M": _num(r.M), "x_robust": _num(r.x_robust), "uninformativeness": _num(r.uninformativeness),
             "constraints": r.n_constraints, **({"error": r.error} if r.error else {})} for r in selection.rows]
    return {"format": FORMAT, "bundle": str(bundle), "audit": audit, "method": selection.method,
            "seconds": float(selection.seconds), "assertions": rows}


def selection_csv(selection) -> str:
    """One row per assertion (:data:`CSV_COLUMNS`; empty bound cells for an empty set)."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in selection.rows:
        cells = [repr(float(v)) if not math.isnan(v) else "" for v in (r.m, r.M, r.x_robust, r.uninformativeness)]
        w.writerow([r.name, "true" if r.feasible else "false", repr(float(r.slater_slack)), *cells])
    return buf.getvalue()


def _probability(v: str) -> float:
    """A probability strictly between 0.5 and 1 (an argparse type)."""
    try:
        q = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a probability in (0.5, 1), got {v!r}") from None
    if not 0.5 < q < 1:
        raise argparse.ArgumentTypeError(f"expected a probability in (0.5, 1), got {v!r}")
    return q
