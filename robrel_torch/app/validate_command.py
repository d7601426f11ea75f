"""``robrel validate BUNDLE [--feasibility]``: check a bundle without solving, print a summary."""

from __future__ import annotations

import argparse
import sys

from .common import add_debug, bundle_root, failure_line

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> None:
    """Register ``validate`` and its options."""
    v = subparsers.add_parser("validate", help="check a bundle without solving")
    v.add_argument("bundle", help="bundle directory")
    v.add_argument("--feasibility", action="store_true", help="also decide whether each audit's feasible set is empty")
    add_debug(v)
    v.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """0: valid (and, with ``--feasibility``, every feasible set non-empty); 1: some feasible set is empty
    (the last stderr line names those audits and why)."""
    from ..io.bundle_read import read_bundle
    from ..plots import bundle_item_maps  # the road bundle's extra maps.csv, read as robrel plot reads it

    root = bundle_root(args.bundle)[0]
    b = read_bundle(root)
    maps = bundle_item_maps(root, b.H)
    sp = b.space
    print(f"bundle {args.bundle}: valid (robrel-bundle/1)")
    print(f"  horizon H={b.H}, states S={b.S}, actions A={b.A}")
    kind = "tabular" if sp.is_tabular else f"linear, {sp.dim} features"
    print(f"  reward: {kind}, box [{float(sp.lower.min()):g}, {float(sp.upper.max()):g}]")
    print(f"  environments: {', '.join(b.environments) or 'none'}")
    print("  datasets: " + (", ".join(f"{n} ({int(st.shape[0])} trajectories)" for n, (st, _) in b.datasets.items())
                             or "none"))
    print(f"  policies: {', '.join(b.policies) or 'none'}")
    print(f"  application: {_application(b)}, {len(b.estimates)} estimate(s), {len(b.reward_models)} reward model(s)")
    if maps is not None:
        print(f"  maps (maps.csv, for robrel plot): {', '.join(maps)}")
    print(f"  audits: {len(b.audits)}")
    failed = []
    for name, fs in b.audits.items():
        line, error = _audit_line(name, fs, args.feasibility)
        print(line)
        if error is not None:
            failed.append((name, type(error).__name__, str(error)))
    if failed:
        print(failure_line(failed, len(b.audits), "failed the feasibility check"), file=sys.stderr)
    return 1 if failed else 0


def _application(b) -> str:
    """``policy1 vs policy2``, ``trajectory w1 vs w2`` or ``deploy a reward (loss linf)``."""
    app = b.manifest["application"]
    if b.application == "reward":
        return f"deploy a reward (loss {b.loss})"
    if b.application == "trajectory":
        return f"trajectory {app['trajectory1']} vs {app['trajectory2']}"
    return f"{app['policy1']} vs {app['policy2']}"


def _audit_line(name: str, fs, feasibility: bool):
    """The audit's summary line and, when its feasible set is empty (checked only with ``feasibility``),
    the :class:`~robrel_torch.errors.InfeasibleFeedbackError` naming the conflict (else ``None``)."""
    line = (f"    {name}: {fs.n_demonstrations} demonstration(s), {fs.n_trajectory_comparisons} trajectory "
            f"comparison(s), {fs.n_policy_comparisons} policy comparison(s)")
    if fs.n_linear_feedback:
        line += f", {fs.n_linear_feedback} linear feedback row(s)"
    if not feasibility:
        return line, None
    from ..auditing.diagnosis import infeasible_error
    from ..solvers.lp import slater_slack

    xi = slater_slack(fs).xi
    if xi < -1e-9:
        error = infeasible_error(fs)
        return line + f" -- EMPTY feasible set: {error}", error
    return line + f" -- feasible (Slater slack {xi:.3g})", None
