"""``robrel plot [BUNDLE]``: the figures of one audit as PNG files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import UsageError, add_debug, bundle_root, inside, positive_float, positive_int, thread_count
from .solver_options import METHODS, command_plan

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> None:
    """Register ``plot`` and its options."""
    pl = subparsers.add_parser("plot", help="write the figures of an audit as PNG (default: the bundled road example)")
    pl.add_argument("bundle", nargs="?", help="bundle directory (default: the bundled road example)")
    pl.add_argument("--out", default="figures", help="output folder (default: ./figures)")
    pl.add_argument("--audit", help="which audit (default: the first)")
    pl.add_argument("--method", choices=METHODS, help="solver of the bounds (overrides [solver] method; default "
                                                      "auto); the iterate figure needs pdsm")
    pl.add_argument("--settings", metavar="TOML", help="a [solver] table (e.g. audits/road_paper_settings.toml)")
    pl.add_argument("--iterations", type=positive_int, help="pdsm, pdhg: iterations")
    pl.add_argument("--step-size", type=positive_float, help="pdsm: fixed step alpha, the paper's schedule")
    pl.add_argument("--grid-step", type=positive_float, default=0.02, help="grid step of the feasible-set figure")
    pl.add_argument("--threads", type=thread_count, metavar="N", help="intra-op threads (default: chosen from the "
                    "problem's size; OMP_NUM_THREADS, when set, is kept)")
    add_debug(pl)
    pl.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Write the figures; print one path per line."""
    from ..io.bundle_read import read_bundle
    from ..plots import bundle_figures

    root, _ = bundle_root(args.bundle)
    out = Path(args.out)
    if inside(out, root):
        raise UsageError(f"--out {out}: refusing to write inside the bundle directory {root}")
    _check_out(out)
    existed = out.exists()
    bundle = read_bundle(root)
    plan = command_plan(bundle, args.settings, {"method": args.method, "iterations": args.iterations,
                                                "step_size": args.step_size})
    try:
        paths = bundle_figures(bundle, out, audit=args.audit, method=plan.method, config=plan.config,
                               grid_step=args.grid_step, threads=args.threads)
    except BaseException:
        _remove_if_new_and_empty(out, existed)  # e.g. a bad maps.csv, found before any figure is drawn
        raise
    if not paths:
        _remove_if_new_and_empty(out, existed)  # created for figures none of which applies: leave nothing behind
        raise UsageError(_nothing_to_plot(bundle, plan.method))
    if not any(Path(p).name == "pdsm_trajectories.png" for p in paths):
        print(f"robrel: note: no pdsm_trajectories.png: method {plan.method} records no iterates (--method pdsm "
              "does)", file=sys.stderr)
    for path in paths:
        print(path)
    return 0


def _remove_if_new_and_empty(out: Path, existed: bool) -> None:
    if not existed and out.is_dir() and not any(out.iterdir()):
        out.rmdir()


def _nothing_to_plot(bundle, method: str) -> str:
    """Why no figure applies to this bundle with ``method``: what each figure needs."""
    space = bundle.space
    rewards = "tabular rewards" if space.features is None else f"{space.dim} feature parameters"
    trajectories = "" if method == "pdsm" else "pdsm_trajectories.png needs --method pdsm; "
    return (f"no figure applies (method {method}, {rewards}): {trajectories}feasible_set.png needs rewards "
            "linear in 3 features; maps.png needs the bundle's maps.csv")


def _check_out(out: Path) -> None:
    """``--out`` is an existing folder, or a new one in an existing folder (created then; never its parents)."""
    from ..io.journal import OutputError, check_folder

    if out.is_dir():
        return
    if out.exists():
        raise OutputError(f"cannot write the figures to --out {out}: {out} is not a folder")
    check_folder(out.parent, "the figures folder", out)
