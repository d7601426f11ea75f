"""Family benchmark (issue "Fast on every problem family"): the default solver and PDHG vs the exact LP and PDLP.

For every family of :data:`robrel_torch.testing.FAMILIES` and every size, in this run:

- the exact LP (HiGHS interior point, ``LPConfig(solver="auto")``, both bounds), in a child process;
- OR-Tools PDLP (one thread, relative tolerance 1e-4, both bounds) on the same LP, in a child
  process (a benchmark-only dependency);
- PDHG with its defaults (``PDHGConfig()``), per requested dtype (``auto``: the default's
  ``dtype=None``, float32 iterations on large problems with a float64 answer and certificate), and
  the default solver (``method="auto"``: when it is the LP its time is the LP's, when it is PDHG the
  run of the first dtype);

each with its iterations, seconds, error ``max(|m^ - m|, |M^ - M|) / H`` against the LP and the
ratio ``LP seconds / solver seconds``; then per size the median and the worst family.  Time
limits bound every solve (``--lp-limit``, ``--pdlp-limit``, ``--pdhg-limit``); a solve over its
limit is reported as such and its ratio as a bound (``">x"``).  Each row also records the host's copy
bandwidth just before its LP and just before its PDHG solves (``copy_GBps``): on a shared machine the two sides
of a ratio can run at different speeds, and this shows when they did.

Usage::

    python benchmarks/bench_families.py [--sizes "50,4,10;100,5,20"] [--families optimal,tight]
        [--lp-limit 600] [--pdlp-limit 600] [--pdhg-limit 600] [--device cuda] [--dtypes auto,float64,float32]
        [--no-pdlp] [--out benchmarks/results/families.json]

The rows are written to the JSON file after each one, so an interrupted run keeps what it measured.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import scipy.sparse  # noqa: F401  (imported once here: PDHG's explicit operator and the LP use it; not solve time)
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_scale import copy_bandwidth, machine, sync  # noqa: E402
from robrel_torch.solvers.pdhg import PDHGConfig, pdhg_bounds  # noqa: E402
from robrel_torch.testing import FAMILIES, family_problem  # noqa: E402

SIZES = [(50, 4, 10), (100, 5, 20), (200, 5, 20), (500, 4, 30)]
#: Families skipped at a size, with the reason (the issue's largest size is sparse).
SKIP = {("dense_random", (500, 4, 30)): "dense (500, 4, 30): 6e7 transition non-zeros; the issue's size is sparse"}
#: ``--dtypes`` names: ``auto`` is ``PDHGConfig(dtype=None)`` (float32 iterations from
#: :data:`~robrel_torch.solvers.pdhg_precision.FLOAT32_FROM` Bellman rows, float64 below), the default's.
DTYPES = {"auto": None, "float64": torch.float64, "float32": torch.float32}


# ---------------------------------------------------------------------- child processes: LP and PDLP
def child_lp(family: str, S: int, A: int, H: int, seed: int, limit: float) -> dict:
    from robrel_torch.errors import RobrelError
    from robrel_torch.solvers.lp import LPConfig, lp_bounds

    pr = family_problem(family, S, A, H, seed=seed)
    t = time.perf_counter()
    try:
        lo, hi = lp_bounds(pr.feasible_set, pr.c, LPConfig(solver="auto", time_limit=limit))
    except RobrelError as exc:  # HiGHS' own time limit (per bound)
        if "Time limit" in str(exc):
            return {"timeout": True, "seconds_before_limit": time.perf_counter() - t}
        raise
    return {"seconds": time.perf_counter() - t, "m": float(lo.value), "M": float(hi.value)}


def child_pdlp(family: str, S: int, A: int, H: int, seed: int, limit: float) -> dict:
    """OR-Tools PDLP on the LP of :mod:`robrel_torch.solvers.lp` (theta boxed, values free), one thread."""
    import numpy as np
    from ortools.pdlp import solve_log_pb2, solvers_pb2
    from ortools.pdlp.python import pdlp

    from robrel_torch.solvers.lp import _bounds, _build

    pr = family_problem(family, S, A, H, seed=seed)
    fs = pr.feasible_set
    t = time.perf_counter()
    data = _build(fs)
    box = np.array(_bounds(fs, data.n_vars), dtype=object)
    lo = np.array([-np.inf if v is None else v for v in box[:, 0]], dtype=float)
    hi = np.array([np.inf if v is None else v for v in box[:, 1]], dtype=float)
    c_theta = fs.space.pullback(pr.c.to(fs.space.dtype)).numpy()
    out = {"seconds": 0.0, "iterations": 0, "status": []}
    for sense, sign in (("m", 1.0), ("M", -1.0)):
        qp = pdlp.QuadraticProgram()
        qp.objective_vector = np.concatenate([sign * c_theta, np.zeros(data.n_vars - data.k)])
        qp.constraint_matrix = data.A.tocsc()
        qp.constraint_lower_bounds = np.full(data.A.shape[0], -np.inf)
        qp.constraint_upper_bounds = data.b
        qp.variable_lower_bounds, qp.variable_upper_bounds = lo, hi
        params = solvers_pb2.PrimalDualHybridGradientParams()
        params.num_threads = 1
        params.termination_criteria.simple_optimality_criteria.eps_optimal_relative = 1e-4
        params.termination_criteria.simple_optimality_criteria.eps_optimal_absolute = 1e-4
        params.termination_criteria.time_sec_limit = float(limit)
        res = pdlp.primal_dual_hybrid_gradient(qp, params)
        out[sense] = sign * float(np.dot(qp.objective_vector, res.primal_solution))
        out["iterations"] = max(out["iterations"], int(res.solve_log.iteration_count))
        out["status"].append(solve_log_pb2.TerminationReason.Name(res.solve_log.termination_reason))
    out["seconds"] = time.perf_counter() - t
    return out


def run_child(kind: str, family: str, size: tuple[int, int, int], seed: int, limit: float) -> dict:
    """``kind`` in a fresh one-thread process; ``{"timeout": True}`` past twice the limit plus set-up time."""
    S, A, H = size
    cmd = [sys.executable, __file__, "--child", kind, "--families", family, "--sizes", f"{S},{A},{H}",
           "--seed", str(seed), "--lp-limit", str(limit), "--pdlp-limit", str(limit)]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=2 * limit + 120)
    except subprocess.TimeoutExpired:
        return {"timeout": True}
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1][:300] if out.stderr.strip() else f"rc {out.returncode}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------- in-process: PDHG, default
def timed(fn, dev) -> tuple[float, object]:
    sync(dev)
    t = time.perf_counter()
    res = fn()
    sync(dev)
    return time.perf_counter() - t, res


def summary(lo, hi, seconds: float, ref: dict | None, H: int) -> dict:
    """Iterations, seconds, status, error against the LP ``ref`` and the certificate's validity."""
    row = {"seconds": seconds, "iterations": lo.iterations, "status": str(lo.status),
           "max_violation_over_H": max(float(lo.max_violation), float(hi.max_violation)) / H}
    if ref is not None and "m" in ref:
        row["err_over_H"] = max(abs(float(lo.value) - ref["m"]), abs(float(hi.value) - ref["M"])) / H
        tol = 1e-9 + 1e-6 * max(1.0, abs(ref["m"]), abs(ref["M"]))  # float32 runs round the bound
        row["dual_bound_valid"] = bool(float(lo.dual_bound) <= ref["m"] + tol and float(hi.dual_bound) >= ref["M"] - tol)
    return row


def ratio(lp: dict, seconds: float | None, limit: float):
    """LP seconds over ``seconds``; a lower bound ``">x"`` when the LP ran past its limit."""
    if seconds is None:
        return None
    if "seconds" in lp:
        return lp["seconds"] / seconds
    return f">{limit / seconds:.1f}" if lp.get("timeout") else None


def host_bandwidth(dev) -> float:
    """This moment's copy bandwidth in GB/s (64 MiB, past the L3), so each row shows how fast the shared host ran
    before its LP and before its PDHG solves: the ratios of a row measured at different speeds mean less."""
    return copy_bandwidth(dev, 64 << 20, 5) / 1e9


def bench_row(family: str, size, args, dev) -> dict:
    from robrel_torch.solvers.table import choose_method, solve_bounds

    S, A, H = size
    t = time.perf_counter()
    pr = family_problem(family, S, A, H, seed=args.seed)
    fs, c = pr.feasible_set.to(dev), pr.c.to(dev)
    row = {"family": family, "S": S, "A": A, "H": H, "generate_seconds": time.perf_counter() - t,
           "storage": type(fs.demo_dynamics).__name__, "default_method": choose_method(fs)}
    row["copy_GBps"] = {"before_lp": host_bandwidth(dev)}
    lp = run_child("lp", family, size, args.seed, args.lp_limit)
    row["lp"] = lp
    if not args.no_pdlp:
        pdlp = run_child("pdlp", family, size, args.seed, args.pdlp_limit)
        if "m" in pdlp and "m" in lp:
            pdlp["err_over_H"] = max(abs(pdlp["m"] - lp["m"]), abs(pdlp["M"] - lp["M"])) / H
        row["pdlp"] = pdlp
    row["copy_GBps"]["before_pdhg"] = host_bandwidth(dev)
    for name in args.dtypes.split(","):
        cfg = PDHGConfig(warn=False, time_limit=args.pdhg_limit, dtype=DTYPES[name])
        sec, (lo, hi) = timed(lambda: pdhg_bounds(fs, c, cfg), dev)
        row[f"pdhg_{name}"] = summary(lo, hi, sec, lp, H)
        row[f"pdhg_{name}"]["vs_lp"] = ratio(lp, sec, args.lp_limit)
        if "pdlp" in row and "seconds" in row["pdlp"]:
            row[f"pdhg_{name}"]["vs_pdlp"] = row["pdlp"]["seconds"] / sec
    first = f"pdhg_{args.dtypes.split(',')[0]}"
    if row["default_method"] == "lp":
        row["default"] = {"seconds": lp.get("seconds"), "err_over_H": 0.0 if "seconds" in lp else None}
    elif row["default_method"] == "pdhg":
        row["default"] = dict(row[first])
    else:
        sec, (lo, hi) = timed(lambda: solve_bounds(fs, c, method=row["default_method"]), dev)
        row["default"] = summary(lo, hi, sec, lp, H)
    row["default"]["vs_lp"] = ratio(lp, row["default"]["seconds"], args.lp_limit)
    if "pdlp" in row and "seconds" in row["pdlp"] and row["default"].get("seconds"):
        row["default"]["vs_pdlp"] = row["pdlp"]["seconds"] / row["default"]["seconds"]
    return row


def _num(v):
    return v if isinstance(v, (int, float)) else None


def median_with_bounds(values: list) -> float | str | None:
    """The median over every family of ratios that are numbers or lower bounds ``">x"`` (the LP ran past its
    limit: the ratio is at least ``x``), ranked at their value: a number where every family at or below the
    middle is exact (a bound ranked above it is at least as large, so the middle stays where it is), else
    ``">m"``, a lower bound on the median."""
    items = sorted((float(v[1:]), True) if isinstance(v, str) else (float(v), False) for v in values if v is not None)
    if not items:
        return None
    n = len(items)
    mid = [n // 2] if n % 2 else [n // 2 - 1, n // 2]
    value = sum(items[i][0] for i in mid) / len(mid)
    return f">{value:.1f}" if any(bound for _, bound in items[: mid[-1] + 1]) else value


def size_summary(rows: list[dict], dtype: str) -> dict:
    """Median and worst family of each ratio (numbers only; bounds ``">x"`` are listed apart), and
    ``median_all``, the median over every family with the bounds ranked (:func:`median_with_bounds`)."""
    out = {}
    for key in ("default", f"pdhg_{dtype}"):
        for what in ("vs_lp", "vs_pdlp"):
            raw = [(r.get(key, {}).get(what), r["family"]) for r in rows]
            nums = [(_num(v), f) for v, f in raw if _num(v) is not None]
            if nums:
                worst = min(nums)
                out[f"{key}_{what}"] = {"median": statistics.median(v for v, _ in nums), "worst": worst[0],
                                        "worst_family": worst[1], "families": len(nums),
                                        "median_all": median_with_bounds([v for v, _ in raw]),
                                        "bounds": {f: v for v, f in raw if isinstance(v, str)}}
    return out


def fmt(row: dict, dtype: str) -> str:
    p, lp = row[f"pdhg_{dtype}"], row["lp"]
    lp_s = f"{lp['seconds']:.1f}s" if "seconds" in lp else ("timeout" if lp.get("timeout") else "error")
    pdlp = row.get("pdlp", {})
    pdlp_s = f"{pdlp['seconds']:.1f}s ({pdlp.get('iterations')} it)" if "seconds" in pdlp else "-"
    vs = p.get("vs_lp")
    return (f"{row['family']:>15} ({row['S']},{row['A']},{row['H']}) {row['storage'][:6]:>6} default={row['default_method']}"
            f" | PDHG {p['seconds']:.2f}s {p['iterations']} it err/H {p.get('err_over_H', float('nan')):.1e}"
            f" dual {'ok' if p.get('dual_bound_valid') else p.get('dual_bound_valid')}"
            f" | LP {lp_s} x{vs if isinstance(vs, str) or vs is None else f'{vs:.1f}'} | PDLP {pdlp_s}"
            f"{_bandwidths(row.get('copy_GBps'))}")


def _bandwidths(bw: dict | None) -> str:
    """`` | copy GB/s before LP 38.1, before PDHG 36.9`` (empty for a row without the probe)."""
    if not bw:
        return ""
    return " | copy GB/s " + ", ".join(f"before {k.split('_', 1)[1].upper()} {v:.1f}" for k, v in bw.items())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default=None, help='e.g. "50,4,10;100,5,20" (default: the issue\'s four)')
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lp-limit", type=float, default=600.0)
    ap.add_argument("--pdlp-limit", type=float, default=600.0)
    ap.add_argument("--pdhg-limit", type=float, default=600.0)
    ap.add_argument("--no-pdlp", action="store_true")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--dtypes", default="auto,float64",
                    help="PDHG dtypes among auto,float64,float32 (the first is the default's; auto: PDHGConfig(dtype=None))")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "families.json"))
    ap.add_argument("--child", choices=("lp", "pdlp"), default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    sizes = SIZES if not args.sizes else [tuple(int(v) for v in p.split(",")) for p in args.sizes.split(";")]
    families = args.families.split(",")
    if args.child:
        fn = child_lp if args.child == "lp" else child_pdlp
        print(json.dumps(fn(families[0], *sizes[0], args.seed, args.lp_limit if args.child == "lp" else args.pdlp_limit)))
        return
    dev = torch.device(args.device)
    res = {"machine": machine(), "device": str(dev), "seed": args.seed, "limits": {
        "lp": args.lp_limit, "pdlp": args.pdlp_limit, "pdhg": args.pdhg_limit}, "rows": [], "summary": {}, "skipped": []}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    print(f"machine: {res['machine']}", flush=True)
    dtype = args.dtypes.split(",")[0]
    for size in sizes:
        rows = []
        for fam in families:
            if (fam, tuple(size)) in SKIP:
                res["skipped"].append({"family": fam, "size": size, "reason": SKIP[(fam, tuple(size))]})
                continue
            row = bench_row(fam, tuple(size), args, dev)
            rows.append(row)
            res["rows"].append(row)
            print("  " + fmt(row, dtype), flush=True)
            res["summary"][",".join(map(str, size))] = size_summary(rows, dtype)
            out.write_text(json.dumps(res, indent=2, default=str) + "\n")
        print(f"  ({','.join(map(str, size))}) summary: {json.dumps(res['summary'].get(','.join(map(str, size))))}",
              flush=True)
    out.write_text(json.dumps(res, indent=2, default=str) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
