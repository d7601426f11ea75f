"""``robrel audit [BUNDLE]``: every audit of a bundle, solved in batches, journaled, reported.

The audits are cut into chunks by position (``--chunk-size`` for the first-order methods, one
audit per chunk for the LP); a chunk is solved as one batch and journaled when it is done, so a
resumed run solves exactly the batches of an uninterrupted one.  Outputs: the JSON report
(``--json``), the CSV rows (``--csv``) and readable tables (stdout, or stderr when stdout carries
``--json -`` / ``--csv -``); when an audit failed (exit 1) the last stderr line names the failed
audits and why, whatever the outputs.  ``--relax uniform|total`` audits an empty feasible set's
smallest relaxation instead of failing it; ``--threads N`` overrides the thread count chosen
from the problem's size.  ``--certify`` certifies every audit (``audit(certify=True)``): each JSON
entry gains ``"certificate"``, the CSV the certificate's columns, the tables a ``certified:`` line,
and the worst-case losses are the certified ones.  ``--scheduler ADDRESS|local[:N]`` solves the same
chunks as tasks on a dask cluster (:mod:`~robrel_torch.app.scheduler_option`): each finished chunk is
journaled here as it comes back, the progress counts audits done, and the report is the one a single
process writes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .common import UsageError, add_debug, bundle_root, failure_line, inside, positive_float, positive_int, thread_count
from .scheduler_option import add_scheduler, require_dask
from .solver_options import DEFAULT_CHUNK, METHODS, SolverPlan, command_plan

__all__ = ["add_parser", "run", "RELAX_CHOICES"]

#: ``--relax`` values (the keys of :data:`robrel_torch.io.report_format.RELAX_MODES`; kept here so that
#: building the parser does not import torch).
RELAX_CHOICES = ("uniform", "total")


def add_parser(subparsers) -> None:
    """Register ``audit`` and its options."""
    a = subparsers.add_parser("audit", help="audit a bundle (default: the bundled road example)")
    a.add_argument("bundle", nargs="?", help="bundle directory (default: the bundled road example)")
    a.add_argument("--json", metavar="FILE|-", help="write the JSON report to FILE, or '-' for stdout")
    a.add_argument("--csv", metavar="FILE|-", help="write one CSV row per (audit, estimate) to FILE or '-'")
    a.add_argument("--method", choices=METHODS, help="solver (overrides [solver] method; default auto)")
    a.add_argument("--iterations", type=positive_int, help="pdsm, pdhg: iterations (the maximum, or K with "
                                                            "--step-size)")
    a.add_argument("--step-size", type=positive_float, help="pdsm: fixed step alpha, runs the paper's schedule")
    a.add_argument("--radius", type=positive_float, help="pdsm: dual radius")
    a.add_argument("--time-limit", type=positive_float, help="lp, pdhg: time limit in seconds")
    a.add_argument("--settings", metavar="TOML", help="a [solver] table overriding the manifest's (e.g. "
                   "audits/road_paper_settings.toml); command-line options override it in turn")
    a.add_argument("--certify", action="store_true", help="certify every audit: intervals that provably contain m "
                   "and M (each audit's \"certificate\" in the JSON report); worst-case losses become the certified "
                   "ones; a first-order solver stops on the certified gap")
    a.add_argument("--device", choices=("cpu", "cuda"), help="torch device")
    a.add_argument("--threads", type=thread_count, metavar="N", help="intra-op threads of the solves (default: "
                   "chosen from the problem's size, one for small problems; OMP_NUM_THREADS, when set, is kept)")
    a.add_argument("--relax", choices=RELAX_CHOICES, help="audit an empty feasible set's smallest relaxation "
                   "instead of failing: every threshold raised by the same amount (uniform), or by the least "
                   "total amount (total); the report says what was relaxed and by how much")
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    a.add_argument("--chunk-size", type=positive_int, help="pdsm, pdhg: audits per batched solve, journaled "
                   f"together (default {DEFAULT_CHUNK})")
    a.add_argument("--resume", action="store_true", help="skip audits already in FILE.partial.jsonl (needs --json FILE)")
    add_scheduler(a)
    add_debug(a)
    a.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Audit the bundle; 0: every audit solved, 1: some failed (reported), errors raise (exit 2)."""
    from ..io.bundle_read import read_bundle
    from ..io.report_format import build_report

    t_start = time.perf_counter()
    _check_usage(args)
    root, shown = bundle_root(args.bundle)
    bundle = read_bundle(root)
    _check_outputs(args, root)
    plan = command_plan(bundle, args.settings, {"method": args.method, "iterations": args.iterations,
                                                "step_size": args.step_size, "radius": args.radius,
                                                "time_limit": args.time_limit}, args.chunk_size)
    names = list(bundle.audits)
    chunks = [names[i:i + plan.chunk_size] for i in range(0, len(names), plan.chunk_size)]
    journal = _journal(args, root, plan, args.certify, bundle.application)
    try:
        done = _resume(journal, chunks, args.resume)
        by_name = {**done, **_solve(bundle, chunks, done, plan, journal, args)}
        entries = [by_name[n] for n in names]
        report = build_report(shown, entries, time.perf_counter() - t_start)
        _write_outputs(args, report, journal)
    finally:
        if journal is not None:  # a failed run keeps its journal for --resume, and frees the report
            journal.unlock()
    failed = [(e["audit"], e["error"]["type"], e["error"]["message"]) for e in entries if "error" in e]
    if failed:  # the last stderr line, whatever --json, --csv or --quiet send where
        print(failure_line(failed, len(entries)), file=sys.stderr)
    return 1 if failed else 0


def _check_usage(args: argparse.Namespace) -> None:
    if args.json == "-" and args.csv == "-":
        raise UsageError("--json - and --csv - cannot both write to stdout")
    if args.resume and (args.json is None or args.json == "-"):
        raise UsageError("--resume needs --json FILE (the journal is FILE.partial.jsonl)")
    if args.device is not None:
        from ..model.device import check_device

        check_device(args.device)
    if args.scheduler is not None:
        require_dask()


def _check_outputs(args: argparse.Namespace, root: Path) -> None:
    """Outputs may not lie inside the bundle, and their folders must take a file (before any solving)."""
    from ..io.journal import check_writable

    outputs = [(opt, val) for opt, val in (("--json", args.json), ("--csv", args.csv)) if val not in (None, "-")]
    for opt, val in outputs:
        if inside(Path(val), root):
            raise UsageError(f"{opt} {val}: refusing to write inside the bundle directory {root}")
    for opt, val in outputs:
        check_writable(Path(val), "the report" if opt == "--json" else "the CSV report")


def _journal(args: argparse.Namespace, root: Path, plan: SolverPlan, certify: bool, application: str):
    """The journal of ``--json FILE`` (``None`` without one); ``--certify`` is part of its settings, and its
    entries are checked as report entries of the bundle's ``application`` when resumed."""
    from functools import partial

    from ..io.bundle_paths import bundle_digest
    from ..io.journal import Journal
    from ..io.report_entry import entry_problem

    if args.json in (None, "-"):
        return None
    settings = plan.settings() if args.relax is None else {**plan.settings(), "relax": args.relax}
    if certify:
        settings = {**settings, "certify": True}
    journal = Journal(Path(args.json), bundle_digest(root), settings,
                      check_entry=partial(entry_problem, application=application))
    if inside(journal.path, root):
        raise UsageError(f"journal {journal.path}: refusing to write inside the bundle directory {root}")
    return journal


def _resume(journal, chunks: list[list[str]], resume: bool) -> dict[str, dict]:
    """The journaled entries kept (whole chunks only: a chunk is always solved as one batch); starts the journal."""
    if journal is None:
        return {}
    got = journal.load() if resume else {}
    done = {n: got[n] for ch in chunks if all(n in got for n in ch) for n in ch}
    journal.start([done[n] for ch in chunks for n in ch if n in done])
    return done


def _solve(bundle, chunks: list[list[str]], done: dict, plan: SolverPlan, journal, args) -> dict[str, dict]:
    """Solve the chunks not done; each finished entry goes to the journal.  Returns entries by audit name."""
    from ..io import named_audits
    from .progress import ProgressBar

    todo = [[(n, bundle.audits[n]) for n in ch] for ch in chunks if not all(n in done for n in ch)]
    if args.scheduler is not None:
        return _solve_on_cluster(bundle, todo, plan, journal, args)
    if plan.method == "lp" and todo:  # one call; the LP solves (and journals) audit by audit
        todo = [[item for ch in todo for item in ch]]
    n_todo = sum(len(ch) for ch in todo)
    bar = ProgressBar(not args.quiet and sys.stderr.isatty() and bool(n_todo), f"auditing {n_todo} audit(s)")
    solved: dict[str, dict] = {}
    common = {"method": plan.method, "config": plan.config, "device": args.device,
              "reward_models": bundle.reward_models, "callback": bar,
              "on_entry": None if journal is None else journal.record, "chunk_size": plan.chunk_size}
    try:
        for part in todo:
            if bundle.application == "reward":  # [application] kind = "reward": the Chebyshev centre
                entries = named_audits.solve_reward_audits(part, loss=bundle.loss, **common)
            else:
                entries = named_audits.solve_audits(part, bundle.c, estimates=bundle.estimates, relax=args.relax,
                                                     threads=args.threads, certify=args.certify, **common)
            for entry in entries:
                solved[entry["audit"]] = entry
    finally:
        bar.close()
        if journal is not None:
            journal.close()
    return solved


def _solve_on_cluster(bundle, todo: list[list[tuple]], plan: SolverPlan, journal, args) -> dict[str, dict]:
    """``--scheduler``: the chunks ``todo`` as tasks on the cluster (the very chunks one process solves, so the
    same batches), each chunk's entries journaled as it comes back; the progress counts audits done."""
    from ..distributed import audit_chunk
    from .scheduler_option import solve_on_cluster

    n_todo = sum(len(ch) for ch in todo)
    kwargs = {"method": plan.method, "config": plan.config, "device": args.device,
              "reward_models": bundle.reward_models, "chunk_size": plan.chunk_size}
    if bundle.application == "reward":
        job = {"reward": True, "kwargs": {**kwargs, "loss": bundle.loss}}
    else:
        job = {"reward": False, "c": bundle.c, "kwargs": {**kwargs, "estimates": bundle.estimates, "relax": args.relax,
                                                          "threads": args.threads, "certify": args.certify}}
    job["torch_threads"] = args.threads
    solved: dict[str, dict] = {}

    def on_entries(entries: list[dict]) -> None:
        for entry in entries:
            solved[entry["audit"]] = entry
            if journal is not None:
                journal.record(entry)

    try:
        solve_on_cluster(args.scheduler, lambda workers: todo, audit_chunk, job, on_entries, n_todo,
                         f"auditing {n_todo} audit(s)", not args.quiet and sys.stderr.isatty() and bool(n_todo))
    finally:
        if journal is not None:
            journal.close()
    return solved


def _write_outputs(args: argparse.Namespace, report: dict, journal) -> None:
    """The JSON report, the CSV and the tables; then the journal is removed."""
    from ..io.journal import atomic_write, clean_temps
    from ..io.report_format import csv_text, format_tables

    if args.json == "-":
        sys.stdout.write(json.dumps(report, indent=2) + "\n")
    elif journal is not None:
        journal.write_report(json.dumps(report, indent=2) + "\n")
    if args.csv == "-":
        sys.stdout.write(csv_text(report))
    elif args.csv is not None:
        clean_temps(Path(args.csv))
        atomic_write(Path(args.csv), csv_text(report), "the CSV report")
    print(format_tables(report), file=sys.stderr if "-" in (args.json, args.csv) else sys.stdout)
    if journal is not None:
        journal.finish()
