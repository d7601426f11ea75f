"""``robrel audit-prefs PREFS --samples SAMPLES``: audit a reward model's verdict on a preference log.

::

    robrel audit-prefs PREFS --samples SAMPLES [--policies P1,P2] [--featurizer minilm|table:FILE|callable:MODULE:NAME]
        [--reward box|l2] [--lower L] [--upper U] [--radius R] [--relax none|uniform|drop]
        [--certify] [--json FILE|-] [--csv FILE|-] [--scheduler ADDRESS|local[:N]] [--quiet]

``PREFS`` and ``SAMPLES`` as :mod:`~robrel_torch.io.preference_log` and :mod:`~robrel_torch.io.policy_samples`
read them.  Without ``--featurizer``: the files' precomputed embeddings when both have them, else
``minilm``.  Embeddings are cached under ``$ROBREL_CACHE_DIR`` (:func:`~robrel_torch.text.cache.default_cache_dir`).
Exit status as ``robrel audit``: 0 every audit solved, 1 some audit failed (an empty feasible set
without ``--relax``: the last stderr line names the conflicting rows), 2 bad input (one line).
``--scheduler`` solves the audits on a dask cluster (:mod:`~robrel_torch.app.scheduler_option`): the log,
samples and features are sent to the workers once, the audits go in chunks by name, the progress counts
audits done; every audit is solved alone either way, so the report is the one a single process writes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .common import UsageError, add_debug
from .scheduler_option import add_scheduler, require_dask

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> None:
    """Register ``audit-prefs`` and its options."""
    a = subparsers.add_parser("audit-prefs", help="audit a reward model's verdict on a prompt/chosen/rejected log")
    a.add_argument("prefs", metavar="PREFS", help="preference log (.jsonl, .parquet or .csv): prompt, chosen, rejected")
    a.add_argument("--samples", metavar="SAMPLES", required=True,
                   help="policy samples (.jsonl, .parquet or .csv): policy, prompt, response[, score]")
    a.add_argument("--policies", metavar="P1,P2", help="the compared policies (default: the first two in SAMPLES)")
    a.add_argument("--featurizer", metavar="minilm|table:FILE|callable:MODULE:NAME",
                   help="features of (prompt, response) pairs (default: precomputed embeddings if present, else minilm)")
    a.add_argument("--reward", choices=("box", "l2"), default="box", help="reward class of theta (default box)")
    a.add_argument("--lower", type=float, help="box: lower bound L (default -1)")
    a.add_argument("--upper", type=float, help="box: upper bound U (default 1)")
    a.add_argument("--radius", type=float, help="l2: radius R (default 1)")
    a.add_argument("--relax", choices=("none", "uniform", "drop"), default="none",
                   help="an empty feasible set: fail (none, default), raise every threshold by the same amount "
                        "(uniform), or drop a minimal set of conflicting pairs (drop)")
    a.add_argument("--certify", action="store_true", help="certify every audit: intervals that provably contain m "
                   "and M (the report's \"certificate\"), and certified worst-case losses")
    a.add_argument("--json", metavar="FILE|-", help="write the JSON report to FILE, or '-' for stdout")
    a.add_argument("--csv", metavar="FILE|-", help="write one CSV row per (audit, estimate) to FILE or '-'")
    a.add_argument("--quiet", action="store_true", help="no progress bars")
    add_scheduler(a)
    add_debug(a)
    a.set_defaults(run=run)


def _reward_class(args: argparse.Namespace):
    import math

    from ..io.preference_audit import RewardClass

    for opt in ("lower", "upper", "radius"):
        v = getattr(args, opt)
        if v is not None and not math.isfinite(v):
            raise UsageError(f"--{opt}: expected a finite number, got {v}")
    if args.reward == "box":
        if args.radius is not None:
            raise UsageError("--radius applies to --reward l2, not to the box")
        return RewardClass("box", lower=-1.0 if args.lower is None else args.lower,
                           upper=1.0 if args.upper is None else args.upper)
    if args.lower is not None or args.upper is not None:
        raise UsageError("--lower/--upper apply to --reward box, not to the L2 ball")
    return RewardClass("l2", radius=1.0 if args.radius is None else args.radius)


def _policies(arg: str | None) -> tuple[str, str] | None:
    if arg is None:
        return None
    parts = [p.strip() for p in arg.split(",")]
    if len(parts) != 2 or not all(parts):
        raise UsageError(f"--policies: expected two policy names P1,P2, got {arg!r}")
    return parts[0], parts[1]


def _featurizer(spec: str | None, log, samples):
    """The featurizer of ``--featurizer`` (``None``: the precomputed embeddings)."""
    from ..io.embedding_table import read_embedding_table
    from ..text.featurizer import load_callable

    if spec is None:
        if log.chosen_embedding is not None and samples.embedding is not None:
            return None
        spec = "minilm"
    if spec == "minilm":
        from ..text.minilm import MiniLMFeaturizer

        return MiniLMFeaturizer()
    if spec.startswith("table:") and spec[6:]:
        return read_embedding_table(spec[6:])
    if spec.startswith("callable:"):
        return load_callable(spec[len("callable:"):])
    raise UsageError(f"--featurizer: expected minilm, table:FILE or callable:MODULE:NAME, got {spec!r}")


def run(args: argparse.Namespace) -> int:
    """Audit the log; 0: every audit solved, 1: some failed (reported), errors raise (exit 2)."""
    from ..io.policy_samples import read_policy_samples
    from ..io.preference_audit import audit_preferences, log_features
    from ..io.preference_log import read_preference_log
    from ..io.report_format import build_report
    from ..text.cache import EmbeddingCache
    from .progress import ProgressBar

    t0 = time.perf_counter()
    if args.json == "-" and args.csv == "-":
        raise UsageError("--json - and --csv - cannot both write to stdout")
    if args.scheduler is not None:
        require_dask()
    reward, policies = _reward_class(args), _policies(args.policies)
    _check_outputs(args)
    log, samples = read_preference_log(args.prefs), read_policy_samples(args.samples)
    featurizer = _featurizer(args.featurizer, log, samples)
    show = not args.quiet and sys.stderr.isatty()
    bar = ProgressBar(show, "embedding")
    try:
        feats = log_features(log, samples, featurizer, cache=EmbeddingCache(),
                             progress=None if bar.bar is None else lambda done, total: bar(_Count(done, total)))
    finally:
        bar.close()
    kwargs = {"policies": policies, "reward": reward, "relax": args.relax, "certify": args.certify}
    if args.scheduler is not None:
        entries = _solve_on_cluster(args, log, samples, feats, kwargs, show)
    else:
        bar = ProgressBar(show, "solving")
        try:
            entries = audit_preferences(log, samples, feats, callback=bar, **kwargs)
        finally:
            bar.close()
    report = build_report(args.prefs, entries, time.perf_counter() - t0)
    report["samples"] = str(args.samples)
    _write_outputs(args, report)
    failed = [e for e in entries if "error" in e]
    if failed:
        last = failed[-1]["error"]
        rows = last.get("conflicting")
        detail = f"conflicting rows: {', '.join(rows)}" if rows else last["message"]
        print(f"robrel: audit {failed[-1]['audit']} failed ({last['type']}): {detail}", file=sys.stderr)
    return 1 if failed else 0


#: ``--scheduler``: at most this many audits a task (and about four tasks a worker).
CLUSTER_CHUNK = 64


def _solve_on_cluster(args: argparse.Namespace, log, samples, feats, kwargs: dict, show: bool) -> list[dict]:
    """``--scheduler``: the log's audits in chunks by name on the cluster (at most :data:`CLUSTER_CHUNK` a task,
    about four tasks a worker); entries in the log's audit order."""
    from ..distributed import audit_prefs_chunk
    from ..io.preference_audit import audit_names
    from .scheduler_option import solve_on_cluster

    names = audit_names(log)
    solved: dict[str, dict] = {}

    def chunks(workers: int) -> list[list[str]]:
        size = max(1, min(CLUSTER_CHUNK, -(-len(names) // (4 * workers))))
        return [names[i:i + size] for i in range(0, len(names), size)]

    solve_on_cluster(args.scheduler, chunks, audit_prefs_chunk,
                     {"log": log, "samples": samples, "features": feats, "kwargs": kwargs},
                     lambda entries: solved.update((e["audit"], e) for e in entries), len(names),
                     f"solving {len(names)} audit(s)", show)
    return [solved[n] for n in names]


class _Count:
    """A progress record for :class:`~robrel_torch.app.progress.ProgressBar`: texts embedded of the total."""

    def __init__(self, done: int, total: int) -> None:
        self.iteration, self.max_iterations = done, max(total, 1)


def _check_outputs(args: argparse.Namespace) -> None:
    from ..io.journal import check_writable

    for opt, val in (("--json", args.json), ("--csv", args.csv)):
        if val not in (None, "-"):
            check_writable(Path(val), "the report" if opt == "--json" else "the CSV report")


def _summary(entry: dict) -> list[str]:
    """The lines a preference audit adds to the readable table of an entry."""
    lines = [f"audit {entry['audit']}: {entry.get('pairs', '?')} pairs, policies {' vs '.join(entry['policies'])}, "
             f"features {entry['featurizer']}"]
    if "error" in entry:
        return lines
    agr = entry.get("agreement")
    if agr:
        lines.append(f"  agreement with the labels (reward-bench accuracy): {100 * agr['accuracy']:.1f}% of "
                     f"{agr['pairs']} pairs ({agr['ties']} ties count as misses)")
    rel = entry["relax"]
    if rel["empty"] and rel["mode"] == "uniform":
        lines.append(f"  relax uniform: the feasible set was empty; every threshold raised by {rel['raised_by']:.4g}")
    elif rel["empty"] and rel["mode"] == "drop":
        lines.append(f"  relax drop: the feasible set was empty; dropped {len(rel['dropped'])} pair(s): "
                     f"{', '.join(rel['dropped'][:10])}{' ...' if len(rel['dropped']) > 10 else ''}")
    else:
        lines.append(f"  feasible set not empty (Slater slack {rel['slater_slack']:.4g}); nothing relaxed")
    if "head" in entry:
        h = entry["head"]
        lines.append(f"  linear head: {'inside' if h['in_feasible_set'] else 'outside'} the feasible set, "
                     f"violates {h['violated']} preference(s)")
    return lines


def _write_outputs(args: argparse.Namespace, report: dict) -> None:
    from ..io.journal import atomic_write
    from ..io.report_format import csv_text, format_tables

    text = json.dumps(report, indent=2) + "\n"
    if args.json == "-":
        sys.stdout.write(text)
    elif args.json is not None:
        atomic_write(Path(args.json), text, "the report")
    if args.csv == "-":
        sys.stdout.write(csv_text(report))
    elif args.csv is not None:
        atomic_write(Path(args.csv), csv_text(report), "the CSV report")
    out = sys.stderr if "-" in (args.json, args.csv) else sys.stdout
    print(format_tables(report), file=out)
    for entry in report["audits"]:
        print("\n".join(_summary(entry)), file=out)
