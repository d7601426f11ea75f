"""Scale benchmark (issue "Fast PDSM at scale"): PDHG / PDSM vs the exact LP, sparse vs dense dynamics.

Every figure is measured in this run, one thread (torch.set_num_threads(1)); the LP runs in a
subprocess with a time limit (reported ``>limit``).  Sections:

1. time to |m^ - m|, |M^ - M| <= 0.01 H (both bounds) vs the LP, dense and sparse (5 successors);
2. one iteration vs a memory-traffic floor (bytes touched / torch copy bandwidth), dense (200, 5, 20);
   sparse vs dense iteration at (500, 4, 30);
3. audits per second for batches 1 / 16 / 256 vs a Python loop (PDHG, fixed iterations;
   PDSM figures from benchmarks/bench_batch.py);
4. 10^3 / 10^4 / 10^5 trajectory comparisons (H = 50): seconds per iteration and peak RSS growth over the
   post-import RSS (VmHWM after /proc/self/clear_refs, fresh subprocess per size);
5. the road example with the paper's settings: seconds per bound;
6. iterations and seconds to the accuracy target: paper's fixed step, PDSM default, PDHG.

Usage: python benchmarks/bench_scale.py [--quick] [--lp-limit 300] [--large] [--device cuda] [--dtypes float64,float32]
Writes benchmarks/results/scale.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path

import scipy.sparse  # noqa: F401  (imported once here: PDHG's explicit operator and the LP use it; not solve time)
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from robrel_torch.solvers.lp import lp_bound  # noqa: E402
from robrel_torch.model.mdp import backward_induction  # noqa: E402
from robrel_torch.solvers.pdhg import PDHGConfig, pdhg_bounds  # noqa: E402
from robrel_torch.solvers.pdsm import PDSMConfig, pdsm_bounds  # noqa: E402
from robrel_torch.model.sparse_dynamics import SparseTransitions  # noqa: E402
from robrel_torch.testing import random_problem  # noqa: E402

FAMILY = dict(demonstrations=2, trajectory_comparisons=50, policy_comparisons=10)


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__, "python": platform.python_version(),
            "threads": torch.get_num_threads(), "date": time.strftime("%Y-%m-%d"),
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def problem(S, A, H, succ, seed=0):
    return random_problem(S, A, H, seed=seed, successors=succ, **FAMILY)


def sync(dev):
    if str(dev).startswith("cuda"):
        torch.cuda.synchronize()


# ---------------------------------------------------------------------- 1. vs LP
LP_CHILD = r"""
import json, sys, time, torch
torch.set_num_threads(1)
sys.path.insert(0, {root!r})
from robrel_torch.testing import random_problem
from robrel_torch.solvers.lp import lp_bound
pr = random_problem({S}, {A}, {H}, seed={seed}, successors={succ}, **{family!r})
t = time.perf_counter()
m = float(lp_bound(pr.feasible_set, pr.c, "min").value)
M = float(lp_bound(pr.feasible_set, pr.c, "max").value)
print(json.dumps({{"seconds": time.perf_counter() - t, "m": m, "M": M}}))
"""


def run_lp(S, A, H, succ, limit, seed=0):
    return run_code(LP_CHILD.format(root=str(ROOT), S=S, A=A, H=H, seed=seed, succ=succ, family=FAMILY), limit)


def run_code(code: str, limit: float) -> dict | None:
    """Run ``code`` in a fresh interpreter; its last stdout line as JSON, ``None`` past ``limit`` seconds,
    ``{"error": ...}`` when it fails."""
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=limit)
    except subprocess.TimeoutExpired:
        return None
    if out.returncode != 0:
        return {"error": out.stderr[-500:]}
    return json.loads(out.stdout.strip().splitlines()[-1])


#: Section 1 also times PDHG with a constant step and PDLP's primal-weight start up to this many states.
PREVIOUS_PDHG_MAX_S = 100


def bench_vs_lp(sizes, limit, dev, dtypes=()):
    """Default solver (``method="auto"``) and PDHG vs the exact LP (HiGHS, interior point above 2,000 variables);
    PDHG also in each of ``dtypes`` (e.g. ``torch.float64``; the default run is ``dtype=None``: float32
    iterations on large problems, a float64 answer and certificate)."""
    from robrel_torch.solvers.table import choose_method, solve_bounds

    rows = []
    for (S, A, H) in sizes:
        for succ in (None, 5):
            pr = problem(S, A, H, succ)
            fs = pr.feasible_set.to(dev)
            c = pr.c.to(dev)
            lp = run_lp(S, A, H, succ, limit)
            default = choose_method(fs)
            sync(dev)
            t = time.perf_counter()
            lo, hi = pdhg_bounds(fs, c, PDHGConfig(warn=False, time_limit=limit))
            sync(dev)
            tp = time.perf_counter() - t
            row = {"S": S, "A": A, "H": H, "dynamics": "dense" if succ is None else f"sparse({succ})",
                   "storage": type(fs.demo_dynamics).__name__, "default_method": default,
                   "pdhg_seconds": tp, "pdhg_iterations": lo.iterations, "pdhg_status": lo.status,
                   "lp_seconds": None if lp is None else lp.get("seconds"), "lp_limit": limit}
            if default == "pdhg":
                td, dlo, dhi = tp, lo, hi
            elif default == "lp":
                td, dlo, dhi = (lp["seconds"] if lp and "seconds" in lp else float("nan")), None, None
            else:
                t = time.perf_counter()
                dlo, dhi = solve_bounds(fs, c, method=default)
                sync(dev)
                td = time.perf_counter() - t
            row["default_seconds"] = td
            if S <= PREVIOUS_PDHG_MAX_S:  # the constant step and PDLP's primal-weight start, in the same run
                sync(dev)
                t = time.perf_counter()
                plo, phi = pdhg_bounds(fs, c, PDHGConfig(warn=False, time_limit=limit, step="constant",
                                                         primal_weight="rhs"))
                sync(dev)
                row["pdhg_constant_rhs_seconds"] = time.perf_counter() - t
                row["pdhg_constant_rhs_iterations"] = plo.iterations
                row["pdhg_adaptive_vs_constant"] = row["pdhg_constant_rhs_seconds"] / tp
            for dt in dtypes:  # other computation dtypes (the certificate stays in the set's float64)
                name = str(dt).replace("torch.", "")
                sync(dev)
                t = time.perf_counter()
                xlo, xhi = pdhg_bounds(fs, c, PDHGConfig(warn=False, time_limit=limit, dtype=dt))
                sync(dev)
                row[f"pdhg_{name}"] = {"seconds": time.perf_counter() - t, "iterations": xlo.iterations,
                                       "status": str(xlo.status)}
                if lp is not None and "m" in lp:
                    row[f"pdhg_{name}"]["err_over_H"] = max(abs(float(xlo.value) - lp["m"]),
                                                            abs(float(xhi.value) - lp["M"])) / H
                    row[f"pdhg_{name}"]["dual_bounds_valid"] = bool(float(xlo.dual_bound) <= lp["m"] + 1e-9
                                                                    and float(xhi.dual_bound) >= lp["M"] - 1e-9)
            if lp is not None and "m" in lp:
                row["pdhg_err_over_H"] = max(abs(float(lo.value) - lp["m"]), abs(float(hi.value) - lp["M"])) / H
                row["pdhg_speedup_vs_lp"] = lp["seconds"] / tp
                if dlo is not None:
                    row["default_err_over_H"] = max(abs(float(dlo.value) - lp["m"]), abs(float(dhi.value) - lp["M"])) / H
                row["default_speedup_vs_lp"] = lp["seconds"] / td
                row["dual_bounds_valid"] = bool(float(lo.dual_bound) <= lp["m"] + 1e-9
                                                and float(hi.dual_bound) >= lp["M"] - 1e-9)
            else:
                row["pdhg_speedup_vs_lp"] = f">{limit / tp:.1f}" if lo.status == "converged" else "n/a (both over the limit)"
                row["default_speedup_vs_lp"] = row["pdhg_speedup_vs_lp"] if default == "pdhg" else "n/a"
            rows.append(row)
            sp = row["pdhg_speedup_vs_lp"]
            print(f"  [1] {S:>4} {A} {H:>3} {row['dynamics']:>10} ({row['storage']}): default={default} "
                  f"pdhg {tp:7.2f}s ({lo.iterations} it, {lo.status}) "
                  f"lp {'>%ds' % limit if lp is None else '%.2fs' % lp.get('seconds', float('nan'))} "
                  f"speedup {sp if isinstance(sp, str) else '%.1f' % sp} "
                  f"err/H {row.get('pdhg_err_over_H', float('nan')):.1e}"
                  + (f" | constant step, rhs weight {row['pdhg_constant_rhs_seconds']:.2f}s "
                     f"({row['pdhg_constant_rhs_iterations']} it)" if "pdhg_constant_rhs_seconds" in row else ""),
                  flush=True)
    return rows


# ---------------------------------------------------------------------- 2. iteration vs floor
def copy_bandwidth(dev, nbytes=256 << 20, reps=5):
    src = torch.empty(nbytes // 8, dtype=torch.float64, device=dev).fill_(1.0)
    dst = torch.empty_like(src)
    times = []
    for _ in range(reps):
        sync(dev)
        t = time.perf_counter()
        dst.copy_(src)
        sync(dev)
        times.append(time.perf_counter() - t)
    return 2 * nbytes / sorted(times)[len(times) // 2]  # read + write bytes per second


def per_iteration(fn, n1=40, n2=120, reps=3):
    """Median over reps of (t(n2) - t(n1)) / (n2 - n1): the setup and final check cancel."""
    vals = []
    for _ in range(reps):
        t = time.perf_counter(); fn(n1); t1 = time.perf_counter() - t
        t = time.perf_counter(); fn(n2); t2 = time.perf_counter() - t
        vals.append((t2 - t1) / (n2 - n1))
    return sorted(vals)[len(vals) // 2]


def pdhg_runner(fs, c, sparse, dev, dtype=torch.float64):
    """PDHG for ``n`` iterations in ``dtype`` (float64 by default: the floor below counts 8-byte entries;
    the default ``dtype=None`` would iterate large problems in float32)."""
    def run(n):
        pdhg_bounds(fs, c, PDHGConfig(iterations=n, check_every=10 ** 6, warn=False, sparse=sparse, ruiz_iterations=2,
                                      dtype=dtype))
        sync(dev)
    return run


def pdsm_runner(fs, c, dev):
    def run(n):
        pdsm_bounds(fs, c, PDSMConfig(iterations=n, schedule="paper", step_size=0.01, warn=False, record_every=10 ** 6))
        sync(dev)
    return run


def bench_floor(dev, large):
    out = {}
    S, A, H = 200, 5, 20
    pr = problem(S, A, H, None)
    fs, c = pr.feasible_set.to(dev), pr.c.to(dev)
    bw = copy_bandwidth(dev)
    mD, X = fs.n_demonstrations, H * S * A
    # PDHG iteration: K and K^T each read the transitions of stages 0..H-2 once, plus the
    # policy-comparison rows twice, and read/write the primal and dual vectors a few times.
    p_bytes = mD * (H - 1) * S * A * S * 8
    pc_bytes = fs.n_policy_comparisons * X * 8
    nx, ny = X + mD * H * S, mD * H * S * A + mD + fs.n_trajectory_comparisons + fs.n_policy_comparisons
    vec_bytes = 2 * 8 * 2 * (4 * nx + 4 * ny)  # 2 senses, ~4 reads/writes of each vector per pass
    bytes_pdhg = 2 * p_bytes + 2 * pc_bytes + vec_bytes
    t_pdhg = per_iteration(pdhg_runner(fs, c, False, dev))
    # PDSM iteration: one backward induction (reads P once per sense) + occupancy pass (again).
    t_pdsm = per_iteration(pdsm_runner(fs, c, dev))
    bytes_pdsm = 2 * 2 * p_bytes + 2 * pc_bytes
    out["dense_200_5_20"] = {
        "copy_bandwidth_GBps": bw / 1e9, "pdhg_seconds_per_iteration": t_pdhg,
        "pdhg_bytes_per_iteration": bytes_pdhg, "pdhg_floor_seconds": bytes_pdhg / bw,
        "pdhg_ratio_to_floor": t_pdhg / (bytes_pdhg / bw),
        "pdsm_paper_seconds_per_iteration": t_pdsm, "pdsm_bytes_per_iteration": bytes_pdsm,
        "pdsm_ratio_to_floor": t_pdsm / (bytes_pdsm / bw),
    }
    print(f"  [2] copy bandwidth {bw / 1e9:.2f} GB/s; (200,5,20) dense: PDHG {t_pdhg * 1e3:.2f} ms/it = "
          f"{out['dense_200_5_20']['pdhg_ratio_to_floor']:.2f}x floor; PDSM(paper) {t_pdsm * 1e3:.2f} ms/it = "
          f"{out['dense_200_5_20']['pdsm_ratio_to_floor']:.2f}x floor", flush=True)
    del pr, fs
    S, A, H = (500, 4, 30) if large else (300, 4, 20)
    pr = problem(S, A, H, 5)
    fs, c = pr.feasible_set.to(dev), pr.c.to(dev)
    t_d = per_iteration(pdhg_runner(fs, c, False, dev), 10, 30)
    t_s = per_iteration(pdhg_runner(fs, c, True, dev), 20, 220)  # cheap iterations: a long window over the set-up noise
    t_d32 = per_iteration(pdhg_runner(fs, c, False, dev, torch.float32), 10, 30)  # the default's precision there
    t_s32 = per_iteration(pdhg_runner(fs, c, True, dev, torch.float32), 20, 220)
    m_d = per_iteration(pdsm_runner(fs.with_dynamics(False), c, dev), 2, 8)
    m_s = per_iteration(pdsm_runner(fs.with_dynamics(True), c, dev), 4, 24)
    P = fs.demo_transitions
    spP = SparseTransitions.from_dense(P)
    r = torch.rand(2, 1, H, S, A, dtype=P.dtype, device=dev)

    def bi(dyn):
        def run(n):
            for _ in range(n):
                backward_induction(dyn, fs.demo_initial, r)
            sync(dev)
        return run
    b_d = per_iteration(bi(P), 2, 6)
    b_s = per_iteration(bi(spP), 4, 24)
    out[f"sparse_{S}_{A}_{H}"] = {"pdhg_dense_seconds_per_iteration": t_d, "pdhg_sparse_seconds_per_iteration": t_s,
                                  "pdhg_speedup": t_d / t_s, "pdhg_float32_dense_seconds_per_iteration": t_d32,
                                  "pdhg_float32_sparse_seconds_per_iteration": t_s32,
                                  "pdhg_float32_speedup": t_d32 / t_s32, "backward_induction_dense_seconds": b_d,
                                  "backward_induction_sparse_seconds": b_s, "backward_induction_speedup": b_d / b_s,
                                  "pdsm_paper_dense_seconds_per_iteration": m_d,
                                  "pdsm_paper_sparse_seconds_per_iteration": m_s, "pdsm_paper_speedup": m_d / m_s}
    print(f"  [2] ({S},{A},{H}) 5 successors: PDHG iteration dense {t_d * 1e3:.1f} ms, sparse {t_s * 1e3:.2f} ms "
          f"({t_d / t_s:.1f}x), float32 {t_d32 * 1e3:.1f} vs {t_s32 * 1e3:.2f} ms ({t_d32 / t_s32:.1f}x); PDSM(paper) iteration {m_d * 1e3:.1f} vs {m_s * 1e3:.2f} ms ({m_d / m_s:.1f}x); "
          f"backward induction {b_d * 1e3:.1f} vs {b_s * 1e3:.2f} ms ({b_d / b_s:.1f}x)", flush=True)
    return out


# ---------------------------------------------------------------------- 3. batch throughput
def bench_batch(dev, sizes, iterations):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_batch import make_audits  # noqa: E402

    from robrel_torch import FeasibleSet
    rows = []
    cfg = PDHGConfig(iterations=iterations, check_every=iterations, warn=False)
    for B in sizes:
        sets, c = make_audits(B)
        sets = [s.to(dev) for s in sets]
        c = c.to(dev)
        batch = FeasibleSet.stack(sets)
        cb = c.expand(B, *c.shape).contiguous()
        pdhg_bounds(sets[0], c, cfg)  # warm-up
        sync(dev)
        t = time.perf_counter(); pdhg_bounds(batch, cb, cfg); sync(dev); tb = time.perf_counter() - t
        t = time.perf_counter()
        for s in sets:
            pdhg_bounds(s, c, cfg)
        sync(dev)
        tl = time.perf_counter() - t
        rows.append({"batch": B, "iterations": iterations, "batched_audits_per_s": B / tb,
                     "loop_audits_per_s": B / tl, "speedup": tl / tb})
        print(f"  [3] PDHG batch {B:>4}: {B / tb:8.1f} audits/s vs loop {B / tl:7.1f} ({tl / tb:.1f}x)", flush=True)
    return rows


# ---------------------------------------------------------------------- 4. many comparisons
TC_CHILD = r"""
import json, resource, sys, time, torch
torch.set_num_threads(1)
sys.path.insert(0, {root!r})
from robrel_torch import FeasibleSet, RewardSpace, TrajectoryComparisons
from robrel_torch.solvers.pdhg import PDHGConfig, pdhg_bounds
from robrel_torch.solvers.pdsm import PDSMConfig, pdsm_bounds
S, A, H, m = 20, 4, 50, {m}
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1])  # kB
def reset_peak():
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # resets VmHWM to the current RSS (Linux >= 4.0)
reset_peak()
rss0 = status("VmRSS")
g = torch.Generator().manual_seed(0)
space = RewardSpace.tabular(H, S, A)
theta = torch.rand(space.dim, generator=g, dtype=torch.float64)
r = theta.reshape(H, S, A)
st = torch.randint(S, (2, m, H), generator=g); ac = torch.randint(A, (2, m, H), generator=g)
G = r[torch.arange(H), st, ac].sum(-1)
pref = (G[0] >= G[1])
ps = torch.where(pref[:, None], st[0], st[1]); pa = torch.where(pref[:, None], ac[0], ac[1])
rs = torch.where(pref[:, None], st[1], st[0]); ra = torch.where(pref[:, None], ac[1], ac[0])
t = -(G[0] - G[1]).abs() + 0.1 * torch.rand(m, generator=g, dtype=torch.float64)
fs = FeasibleSet(space, (), TrajectoryComparisons(ps, pa, rs, ra, t))
del st, ac, G, ps, pa, rs, ra
c = torch.randn(H, S, A, generator=g, dtype=torch.float64) / H
rss1 = status("VmHWM"); reset_peak(); base = status("VmRSS")
def per_it(fn):  # difference of 10 and 40 iterations: the set-up cancels; median of 3
    vals = []
    for _ in range(3):
        a = time.perf_counter(); fn(10); t1 = time.perf_counter() - a
        a = time.perf_counter(); fn(40); t2 = time.perf_counter() - a
        vals.append((t2 - t1) / 30)
    return sorted(vals)[1]
pd = per_it(lambda n: pdhg_bounds(fs, c, PDHGConfig(iterations=n, check_every=10**6, warn=False, ruiz_iterations=2)))
rss2 = status("VmHWM"); reset_peak()
try:
    ps_ = per_it(lambda n: pdsm_bounds(fs, c, PDSMConfig(iterations=n, schedule="paper", warn=False, record_every=10**6)))
except Exception:
    ps_ = float("nan")
rss3 = status("VmHWM"); reset_peak()
pa = per_it(lambda n: pdsm_bounds(fs, c, PDSMConfig(iterations=n, check_every=5, warn=False, record_every=10**6)))
rss4 = status("VmHWM")
from robrel_torch.solvers.table import choose_method
print(json.dumps({{"m": m, "problem_MB": (rss1 - rss0) / 1024, "pdhg_seconds_per_iteration": pd,
                  "pdhg_peak_MB": (rss2 - rss0) / 1024, "pdsm_paper_seconds_per_iteration": ps_,
                  "pdsm_peak_MB": (rss3 - rss0) / 1024, "pdhg_solve_growth_MB": (rss2 - base) / 1024,
                  "pdsm_adaptive_seconds_per_iteration": pa, "pdsm_adaptive_peak_MB": (rss4 - rss0) / 1024,
                  "default_method": choose_method(fs)}}))
"""


def bench_comparisons(counts):
    rows = []
    for m in counts:
        out = subprocess.run([sys.executable, "-c", TC_CHILD.format(root=str(ROOT), m=m)], capture_output=True,
                             text=True, timeout=900)
        if out.returncode != 0:
            rows.append({"m": m, "error": out.stderr[-800:]})
            print(f"  [4] m={m}: error {out.stderr[-300:]}")
            continue
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"  [4] m={m:>6} H=50: PDHG {row['pdhg_seconds_per_iteration'] * 1e3:.1f} ms/it, peak +{row['pdhg_peak_MB']:.0f} MB "
              f"(problem {row['problem_MB']:.0f} MB); PDSM(paper) {row['pdsm_paper_seconds_per_iteration'] * 1e3:.1f} ms/it, "
              f"peak +{row['pdsm_peak_MB']:.0f} MB; PDSM(adaptive, check every 5) "
              f"{row['pdsm_adaptive_seconds_per_iteration'] * 1e3:.1f} ms/it, peak +{row['pdsm_adaptive_peak_MB']:.0f} MB; "
              f"default {row['default_method']}", flush=True)
    return rows


# ---------------------------------------------------------------------- 5. road + 6. schedules
def bench_road(dev):
    from robrel_torch.io import read_bundle
    b = read_bundle(ROOT / "datasets" / "road")
    fs = next(iter(b.audits.values())).to(dev)
    c = b.c.to(dev)
    H = b.H
    t = time.perf_counter(); m = float(lp_bound(fs.to("cpu"), b.c, "min").value); M = float(lp_bound(fs.to("cpu"), b.c, "max").value)
    t_lp = (time.perf_counter() - t) / 2
    out = {"H": H, "lp_seconds_per_bound": t_lp, "m": m, "M": M}
    for name, fn in (("pdsm_paper_K1200", lambda: pdsm_bounds(fs, c, PDSMConfig.paper())),
                     ("pdsm_default", lambda: pdsm_bounds(fs, c, PDSMConfig(warn=False))),
                     ("pdhg", lambda: pdhg_bounds(fs, c, PDHGConfig(warn=False)))):
        times = []
        for _ in range(3):
            sync(dev); t = time.perf_counter(); lo, hi = fn(); sync(dev); times.append(time.perf_counter() - t)
        ts = sorted(times)[1]
        out[name] = {"seconds_per_bound": ts / 2, "iterations": lo.iterations,
                     "err_over_H": max(abs(float(lo.value) - m), abs(float(hi.value) - M)) / H}
        print(f"  [5] road {name}: {ts / 2:.3f} s/bound, {lo.iterations} it, err/H {out[name]['err_over_H']:.1e} "
              f"(LP {t_lp:.3f} s/bound)", flush=True)
    return out


def first_hit(hist, target, H):
    """First recorded iteration at which the objective is within 0.01 H and the violation <= 0.01 H."""
    if hist is None:
        return None
    ok = ((hist.objective - target).abs() <= 0.01 * H) & (hist.violation.nan_to_num(float("inf")) <= 0.01 * H)
    # must stay within from then on
    for i in range(len(ok)):
        if bool(ok[i:].all()):
            return int(hist.iteration[i])
    return None


def bench_schedules(dev, seeds, cases, paper_iters):
    rows = []
    for case in cases:
        for seed in seeds:
            pr = random_problem(seed=seed, **case)
            fs, c = pr.feasible_set, pr.c
            H = case["H"]
            m = float(lp_bound(fs, c, "min").value); M = float(lp_bound(fs, c, "max").value)
            fs, c = fs.to(dev), c.to(dev)
            row = {"case": {k: v for k, v in case.items()}, "seed": seed}
            t = time.perf_counter()
            lo, hi = pdsm_bounds(fs, c, PDSMConfig.paper(iterations=paper_iters))
            tp = time.perf_counter() - t
            its = [first_hit(lo.history, m, H), first_hit(hi.history, M, H)]
            row["paper"] = {"iterations_to_target": None if None in its else max(its), "max_iterations": paper_iters,
                            "seconds_per_iteration": tp / paper_iters}
            t = time.perf_counter(); lo, hi = pdsm_bounds(fs, c, PDSMConfig(warn=False)); td = time.perf_counter() - t
            row["pdsm_default"] = {"iterations": lo.iterations, "seconds": td, "status": lo.status,
                                   "err_over_H": max(abs(float(lo.value) - m), abs(float(hi.value) - M)) / H}
            t = time.perf_counter(); lo, hi = pdhg_bounds(fs, c, PDHGConfig(warn=False)); tg = time.perf_counter() - t
            row["pdhg"] = {"iterations": lo.iterations, "seconds": tg, "status": lo.status,
                           "err_over_H": max(abs(float(lo.value) - m), abs(float(hi.value) - M)) / H}
            rows.append(row)
            p = row["paper"]["iterations_to_target"]
            print(f"  [6] {case} seed {seed}: paper {'>%d' % paper_iters if p is None else p} it; "
                  f"PDSM default {row['pdsm_default']['iterations']} it {td:.2f}s err/H {row['pdsm_default']['err_over_H']:.1e}; "
                  f"PDHG {row['pdhg']['iterations']} it {tg:.2f}s err/H {row['pdhg']['err_over_H']:.1e}", flush=True)
    return rows


def guarded(fn):
    try:
        return fn()
    except Exception as exc:  # a failing section must not lose the others
        import traceback
        traceback.print_exc()
        return {"error": repr(exc)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes and limits (about 10 minutes)")
    ap.add_argument("--large", action="store_true", help="add (500, 4, 30) to section 1 and use it in section 2")
    ap.add_argument("--lp-limit", type=float, default=None)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--dtypes", default="float64", help="section 1 extra PDHG dtypes, e.g. float64,float32 (the default dtype=None always runs)")
    ap.add_argument("--sections", default="123456")
    ap.add_argument("--comparisons", default="1000,10000,100000", help="section 4 sizes")
    ap.add_argument("--sizes", default=None, help='section 1 sizes, e.g. "12,3,5;50,4,10" (default: the issue\'s)')
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "scale.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    dev = torch.device(args.device)
    limit = args.lp_limit or (60.0 if args.quick else 300.0)
    sizes = [(12, 3, 5), (50, 4, 10), (100, 5, 20)]
    if not args.quick:
        sizes.append((200, 5, 20))
    if args.large:
        sizes.append((500, 4, 30))
    if args.sizes:
        sizes = [tuple(int(v) for v in part.split(",")) for part in args.sizes.split(";")]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res = {"machine": machine(), "device": str(dev), "quick": args.quick, "lp_limit": limit}
    print(f"machine: {res['machine']}")
    if "1" in args.sections:
        extra = [getattr(torch, d) for d in args.dtypes.split(",") if d]
        res["vs_lp"] = guarded(lambda: bench_vs_lp(sizes, limit, dev, extra))
    if "2" in args.sections:
        res["iteration_floor"] = guarded(lambda: bench_floor(dev, args.large))
    if "3" in args.sections:
        res["batch"] = guarded(lambda: bench_batch(dev, [1, 16, 256], 100 if args.quick else 300))
    if "4" in args.sections:
        res["comparisons"] = guarded(lambda: bench_comparisons([int(x) for x in args.comparisons.split(",")]))
    if "5" in args.sections:
        res["road"] = guarded(lambda: bench_road(dev))
    if "6" in args.sections:
        cases = [dict(S=5, A=3, H=4, demonstrations=1, trajectory_comparisons=5, policy_comparisons=2),
                 dict(S=12, A=3, H=5, **FAMILY)]
        res["schedules"] = guarded(lambda: bench_schedules(dev, [0, 1] if args.quick else [0, 1, 2], cases,
                                                           5000 if args.quick else 20000))
    out.write_text(json.dumps(res, indent=2, default=str) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
