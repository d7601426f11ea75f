"""The ``robrel`` command: ``robrel audit [BUNDLE]`` and ``robrel validate BUNDLE``.

Exit status: 0 every audit succeeded; 1 some audit failed (the others are reported);
2 bad input or usage, or an output file that cannot be written (disk full, permission): no
report is written then (solved audits stay in the journal, so ``--resume`` redoes nothing).  Errors are one line on stderr (``--debug``: traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any, Sequence

__all__ = ["main", "default_bundle"]

JOURNAL_FORMAT = "robrel-journal/1"
#: PDSM audits per batched solve (``--chunk-size``); a chunk is journaled and resumed as a whole.
DEFAULT_CHUNK = 64


class _Usage(Exception):
    """A usage error (exit 2)."""


def default_bundle() -> Path:
    """The road example bundled with the package (repository layout: ``datasets/road``)."""
    import robrel_torch

    pkg = Path(robrel_torch.__file__).resolve().parent
    for cand in (pkg.parent / "datasets" / "road", pkg / "data" / "road"):
        if (cand / "bundle.toml").is_file():
            return cand
    return pkg.parent / "datasets" / "road"


def _positive_int(v: str) -> int:
    try:
        i = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v!r}") from None
    if i < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v!r}")
    return i


def _positive_float(v: str) -> float:
    import math
    try:
        x = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {v!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {v!r}")
    return x


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        self.print_usage(sys.stderr)
        raise _Usage(f"{self.prog}: {message}")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="robrel", description="Robust audits of rewards learned from feedback (Rob-ReL).")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    a = sub.add_parser("audit", help="audit a bundle (default: the bundled road example)")
    a.add_argument("bundle", nargs="?", help="bundle directory (default: the bundled road example)")
    a.add_argument("--json", metavar="FILE|-", help="write the JSON report to FILE, or '-' for stdout")
    a.add_argument("--csv", metavar="FILE|-", help="write one CSV row per (audit, estimate) to FILE or '-'")
    a.add_argument("--method", choices=("lp", "pdsm"), help="solver (overrides [solver] method)")
    a.add_argument("--iterations", type=_positive_int, help="PDSM iterations (the maximum, or K with --step-size)")
    a.add_argument("--step-size", type=_positive_float, help="PDSM fixed step alpha: runs the paper's schedule")
    a.add_argument("--radius", type=_positive_float, help="PDSM dual radius")
    a.add_argument("--settings", metavar="TOML", help="a [solver] table overriding the manifest's (e.g. "
                   "audits/road_paper_settings.toml); command-line options override it in turn")
    a.add_argument("--device", choices=("cpu", "cuda"), help="torch device")
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    a.add_argument("--chunk-size", type=_positive_int, help="PDSM: audits per batched solve, journaled together "
                   f"(default {DEFAULT_CHUNK})")
    a.add_argument("--resume", action="store_true", help="skip audits already in FILE.partial.jsonl (needs --json FILE)")
    a.add_argument("--debug", action="store_true", help="show tracebacks")
    pl = sub.add_parser("plot", help="write the figures of an audit as PNG (default: the bundled road example)")
    pl.add_argument("bundle", nargs="?", help="bundle directory (default: the bundled road example)")
    pl.add_argument("--out", default="figures", help="output folder (default: ./figures)")
    pl.add_argument("--audit", help="which audit (default: the first)")
    pl.add_argument("--settings", metavar="TOML", help="a [solver] table (e.g. audits/road_paper_settings.toml)")
    pl.add_argument("--iterations", type=_positive_int, help="PDSM iterations")
    pl.add_argument("--step-size", type=_positive_float, help="PDSM fixed step alpha: the paper's schedule")
    pl.add_argument("--grid-step", type=_positive_float, default=0.02, help="grid step of the feasible-set figure")
    pl.add_argument("--debug", action="store_true", help="show tracebacks")
    v = sub.add_parser("validate", help="check a bundle without solving")
    v.add_argument("bundle", help="bundle directory")
    v.add_argument("--feasibility", action="store_true", help="also decide whether each audit's feasible set is empty")
    v.add_argument("--debug", action="store_true", help="show tracebacks")
    return p


def _one_line(msg: str) -> str:
    return " ".join(str(msg).split())


def _fail(msg: str) -> int:
    print(f"robrel: error: {_one_line(msg)}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    parser = _parser()
    raw = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in raw
    try:
        args = parser.parse_args(raw)
    except _Usage as exc:
        return _fail(str(exc))
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    if args.command is None:
        parser.print_usage(sys.stderr)
        return _fail("robrel: a command is required (audit, plot or validate)")

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"robrel: warning: {_one_line(str(message))}", file=sys.stderr)

    from .errors import RobrelError

    old = warnings.showwarning
    warnings.showwarning = show
    try:
        if args.command == "audit":
            return _audit(args)
        if args.command == "plot":
            return _plot(args)
        return _validate(args)
    except _Usage as exc:
        if debug:
            raise
        return _fail(str(exc))
    except (RobrelError, OSError) as exc:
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
    finally:
        warnings.showwarning = old


# ---------------------------------------------------------------------------------------- helpers
def _inside(p: Path, root: Path) -> bool:
    p, root = p.resolve(), root.resolve()
    return p == root or root in p.parents


class OutputError(OSError):
    """An output file could not be written (exit 2, no partial file left)."""


def _output_error(what: str, path: Path, exc: OSError) -> OutputError:
    reason = exc.strerror or str(exc) or type(exc).__name__
    return OutputError(f"cannot write {what} {path}: {reason}")


def _atomic_write(path: Path, text: str, what: str = "the output file") -> None:
    """Write ``text`` to a temporary file in ``path``'s folder, fsync it, rename it over ``path``.

    On any failure (disk full, permission, interruption) the temporary file is removed, ``path``
    is untouched, and an :class:`OutputError` names the file and the reason.
    """
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise _output_error(what, path, exc) from exc
    finally:
        _remove_quietly(tmp)


def _remove_quietly(path: str | None) -> None:
    if path is not None:
        try:
            os.unlink(path)
        except OSError:
            pass


def _check_writable(path: Path, what: str) -> None:
    """Fail before solving when ``path``'s folder cannot take a new file."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
    except OSError as exc:
        raise _output_error(what, path, exc) from exc
    finally:
        _remove_quietly(tmp)


def _clean_temps(path: Path) -> None:
    for q in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            q.unlink()
        except OSError:
            pass


def _load_journal(journal: Path, header: dict) -> dict[str, dict]:
    text = journal.read_text(encoding="utf-8")
    lines = text.split("\n")
    complete = text.endswith("\n")
    body = lines[:-1] if complete else lines  # the last piece is torn when there is no final newline
    parsed = []
    for i, line in enumerate(body):
        torn_candidate = i == len(body) - 1
        if not line.strip():
            continue
        try:
            parsed.append(json.loads(line))
        except json.JSONDecodeError:
            if torn_candidate:
                break  # a torn last line is redone
            raise _Usage(f"{journal} line {i + 1}: not a journal line (corrupted journal; delete it or run without --resume)")
    if not complete and parsed and len(parsed) == len([b for b in body if b.strip()]):
        parsed = parsed[:-1] if len(parsed) > 1 else parsed  # unterminated last line: redo it
    if not parsed:
        return {}
    head = parsed[0]
    if head.get("journal") != JOURNAL_FORMAT:
        raise _Usage(f"{journal} line 1: not a robrel journal (expected \"journal\": \"{JOURNAL_FORMAT}\")")
    if head.get("bundle_sha256") != header["bundle_sha256"]:
        raise _Usage(f"refusing to resume: the bundle changed since the journal {journal} was started "
                     "(delete the journal or run without --resume)")
    if head.get("settings") != header["settings"]:
        raise _Usage(f"refusing to resume: the settings changed since the journal {journal} was started "
                     f"(journal {json.dumps(head.get('settings'), sort_keys=True)}, now "
                     f"{json.dumps(header['settings'], sort_keys=True)}; delete the journal or run without --resume)")
    done = {}
    for rec in parsed[1:]:
        if isinstance(rec, dict) and isinstance(rec.get("entry"), dict) and "audit" in rec["entry"]:
            done[rec["entry"]["audit"]] = rec["entry"]
    return done


class _Progress:
    def __init__(self, enabled: bool, desc: str) -> None:
        self.bar = None
        if enabled:
            from tqdm import tqdm
            self.bar = tqdm(total=1, file=sys.stderr, desc=desc, leave=False, dynamic_ncols=True)

    def __call__(self, progress) -> None:
        """A :class:`~robrel_torch.solvers.result.SolverProgress`: iterations done of the budget."""
        if self.bar is not None:
            self.bar.total = progress.max_iterations
            self.bar.n = progress.iteration
            self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _solver_table(args: argparse.Namespace, bundle) -> dict:
    """The manifest's ``[solver]`` table overridden by ``--settings TOML`` (command-line options come later)."""
    from .io.bundle import read_solver_settings

    solver = dict(bundle.solver)
    if args.settings is not None:
        solver.update(read_solver_settings(Path(args.settings)))
    return solver


# ---------------------------------------------------------------------------------------- plot
def _plot(args: argparse.Namespace) -> int:
    from .errors import InputDataError
    from .io.bundle import read_bundle
    from .solvers.pdsm import PDSMConfig
    from .plots import bundle_figures

    root = default_bundle() if args.bundle is None else Path(args.bundle)
    if not (root / "bundle.toml").is_file() and args.bundle is None:
        raise InputDataError(f"bundled example not found at {root}")
    out = Path(args.out)
    if _inside(out, root):
        raise _Usage(f"--out {out}: refusing to write inside the bundle directory {root}")
    bundle = read_bundle(root)
    solver = _solver_table(args, bundle)
    opts = {k: solver[k] for k in ("iterations", "step_size", "radius") if k in solver}
    opts.update({k: v for k, v in (("iterations", args.iterations), ("step_size", args.step_size)) if v is not None})
    for path in bundle_figures(bundle, out, audit=args.audit, config=PDSMConfig.from_options(**opts),
                               grid_step=args.grid_step):
        print(path)
    return 0


# ---------------------------------------------------------------------------------------- audit
def _audit(args: argparse.Namespace) -> int:
    import torch

    from .io.named_audits import solve_audits
    from .errors import InputDataError
    from .io.bundle import bundle_digest, read_bundle
    from .solvers.pdsm import PDSMConfig
    from .io.report_format import build_report, csv_text, format_tables

    t_start = time.perf_counter()
    if args.json == "-" and args.csv == "-":
        raise _Usage("--json - and --csv - cannot both write to stdout")
    if args.resume and (args.json is None or args.json == "-"):
        raise _Usage("--resume needs --json FILE (the journal is FILE.partial.jsonl)")
    if args.device == "cuda" and not torch.cuda.is_available():
        raise _Usage("--device cuda: CUDA is not available on this machine (torch.cuda.is_available() is False)")
    if args.bundle is None:
        root = default_bundle()
        if not (root / "bundle.toml").is_file():
            raise InputDataError(f"bundled example not found at {root}")
        shown = str(root)
    else:
        root = Path(args.bundle)
        shown = args.bundle
    bundle = read_bundle(root)
    for opt, val in (("--json", args.json), ("--csv", args.csv)):
        if val not in (None, "-") and _inside(Path(val), root):
            raise _Usage(f"{opt} {val}: refusing to write inside the bundle directory {root}")
    for opt, val in (("--json", args.json), ("--csv", args.csv)):
        if val not in (None, "-"):
            _check_writable(Path(val), "the report" if opt == "--json" else "the CSV report")

    solver = _solver_table(args, bundle)
    method = args.method or solver.get("method", "pdsm")
    cfg_opts: dict[str, Any] = {k: solver[k] for k in ("iterations", "step_size", "radius") if k in solver}
    cli_opts = {k: v for k, v in (("iterations", args.iterations), ("step_size", args.step_size),
                                  ("radius", args.radius)) if v is not None}
    cfg_opts.update(cli_opts)
    if method == "lp":
        if cli_opts:
            names = ", ".join("--" + k.replace("_", "-") for k in cli_opts)
            print(f"robrel: warning: {names} ignored with --method lp", file=sys.stderr)
        config = None
        settings = {"method": "lp"}
    else:
        config = PDSMConfig.from_options(**cfg_opts)
        settings = {"method": "pdsm", "iterations": config.iterations, "step_size": config.step_size,
                    "radius": config.radius, "schedule": config.schedule, "tol": config.tol,
                    "chunk_size": args.chunk_size or DEFAULT_CHUNK}
    # audits solved (and journaled) together; PDSM chunks are fixed by position, so a resumed run
    # solves exactly the batches of an uninterrupted one (a batch stops when all its audits converge)
    names_all = list(bundle.audits)
    size = 1 if method == "lp" else (args.chunk_size or DEFAULT_CHUNK)
    chunks = [names_all[i:i + size] for i in range(0, len(names_all), size)]

    names = list(bundle.audits)
    done: dict[str, dict] = {}
    journal = None
    jf = None
    if args.json not in (None, "-"):
        out = Path(args.json)
        journal = out.with_name(out.name + ".partial.jsonl")
        if _inside(journal, root):
            raise _Usage(f"journal {journal}: refusing to write inside the bundle directory {root}")
        _clean_temps(out)
        _clean_temps(journal)
        header = {"journal": JOURNAL_FORMAT, "bundle_sha256": bundle_digest(root), "settings": settings}
        if args.resume and journal.exists():
            try:
                got = _load_journal(journal, header)
            except UnicodeDecodeError:
                raise _Usage(f"{journal}: not UTF-8 text (corrupted journal; delete it or run without --resume)") from None
            # only whole chunks count as done: a chunk is always solved as one batch
            done = {n: got[n] for ch in chunks if all(n in got for n in ch) for n in ch}
        lines = [json.dumps(header)] + [json.dumps({"entry": done[n]}) for n in names if n in done]
        _atomic_write(journal, "\n".join(lines) + "\n", "the journal")
        try:
            jf = open(journal, "a", encoding="utf-8")
        except OSError as exc:
            raise _output_error("the journal", journal, exc) from exc

    def on_entry(entry: dict) -> None:
        if jf is not None:
            try:
                jf.write(json.dumps({"entry": entry}) + "\n")
                jf.flush()
            except OSError as exc:
                raise _output_error("the journal", journal, exc) from exc

    todo_chunks = [[(n, bundle.audits[n]) for n in ch] for ch in chunks if not all(n in done for n in ch)]
    n_todo = sum(len(ch) for ch in todo_chunks)
    bar = _Progress(not args.quiet and sys.stderr.isatty() and bool(n_todo), f"auditing {n_todo} audit(s)")
    solved: list[dict] = []
    try:
        if method == "lp":  # one exact LP per audit, each journaled as it finishes
            todo_chunks = [[it for ch in todo_chunks for it in ch]] if todo_chunks else []
        for part in todo_chunks:
            solved += solve_audits(part, bundle.c, method=method, config=config, device=args.device,
                                   estimates=bundle.estimates, reward_models=bundle.reward_models,
                                   callback=bar, on_entry=on_entry, chunk_size=len(part))
    finally:
        bar.close()
        if jf is not None:
            try:
                jf.close()
            except OSError:
                pass
    by_name = {**done, **{e["audit"]: e for e in solved}}
    entries = [by_name[n] for n in names]
    report = build_report(shown, entries, time.perf_counter() - t_start)

    text_json = json.dumps(report, indent=2) + "\n"
    if args.json == "-":
        sys.stdout.write(text_json)
    elif args.json is not None:
        _atomic_write(Path(args.json), text_json, "the report")
    if args.csv == "-":
        sys.stdout.write(csv_text(report))
    elif args.csv is not None:
        _clean_temps(Path(args.csv))
        _atomic_write(Path(args.csv), csv_text(report), "the CSV report")
    tables = format_tables(report)
    print(tables, file=sys.stderr if "-" in (args.json, args.csv) else sys.stdout)
    if journal is not None:
        try:
            journal.unlink()
        except FileNotFoundError:
            pass
    return 1 if any("error" in e for e in entries) else 0


# ---------------------------------------------------------------------------------------- validate
def _validate(args: argparse.Namespace) -> int:
    from .auditing.diagnosis import infeasible_error
    from .io.bundle import read_bundle
    from .solvers.lp import slater_slack

    b = read_bundle(args.bundle)
    sp = b.space
    print(f"bundle {args.bundle}: valid (robrel-bundle/1)")
    print(f"  horizon H={b.H}, states S={b.S}, actions A={b.A}")
    lo, hi = sp.lower, sp.upper
    kind = "tabular" if sp.is_tabular else f"linear, {sp.dim} features"
    print(f"  reward: {kind}, box [{float(lo.min()):g}, {float(hi.max()):g}]")
    print(f"  environments: {', '.join(b.environments) or 'none'}")
    print("  datasets: " + (", ".join(f"{n} ({int(st.shape[0])} trajectories)" for n, (st, _) in b.datasets.items())
                             or "none"))
    print(f"  policies: {', '.join(b.policies) or 'none'}")
    print(f"  application: {b.manifest['application']['policy1']} vs {b.manifest['application']['policy2']}, "
          f"{len(b.estimates)} estimate(s), {len(b.reward_models)} reward model(s)")
    print(f"  audits: {len(b.audits)}")
    status = 0
    for name, fs in b.audits.items():
        line = (f"    {name}: {fs.n_demonstrations} demonstration(s), {fs.n_trajectory_comparisons} trajectory "
                f"comparison(s), {fs.n_policy_comparisons} policy comparison(s)")
        if args.feasibility:
            xi = slater_slack(fs).xi
            if xi < -1e-9:
                status = 1
                line += f" -- EMPTY feasible set: {infeasible_error(fs)}"
            else:
                line += f" -- feasible (Slater slack {xi:.3g})"
        print(line)
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
