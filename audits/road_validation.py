"""The road experiment: the paper's numbers against ours (paper settings, converged PDSM, exact LP, grid).

    python audits/road_validation.py [--grid-step 0.01] [--figures docs/figures]

Audits the bundled reconstruction ``datasets/road`` five ways and prints a Markdown table:
the paper's reported numbers; PDSM with the paper's settings (K = 1200, alpha = 0.01,
r_0 = 0, lambda_0 = 0); the default (converged) PDSM; the exact LP; and the validation
through discretization of appendix G.4 (a grid over [0, 1]^3).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from robrel_torch import PDSMConfig
from robrel_torch.solvers.lp import lp_bound
from robrel_torch.solvers.pdsm import pdsm_bounds
from robrel_torch.auditing.discretization import grid_bounds
from robrel_torch.io import read_bundle

ROOT = Path(__file__).resolve().parents[1]
PAPER = dict(m=-0.62, M=1.02)


def rows(grid_step: float = 0.01) -> list[dict]:
    torch.set_num_threads(1)
    b = read_bundle(ROOT / "datasets" / "road")
    fs = b.audits["default"]
    c = b.d1 - b.d2
    out = [dict(name="paper (K=1200, alpha=0.01)", m=PAPER["m"], M=PAPER["M"], seconds=None, iterations=1200)]
    t0 = time.perf_counter()
    lo, hi = pdsm_bounds(fs, c, PDSMConfig.paper(iterations=1200, step_size=0.01))
    out.append(dict(name="ours, paper settings (PDSM K=1200, alpha=0.01)", m=float(lo.value), M=float(hi.value),
                    seconds=time.perf_counter() - t0, iterations=lo.iterations,
                    violation=max(float(lo.max_violation), float(hi.max_violation))))
    t0 = time.perf_counter()
    lo, hi = pdsm_bounds(fs, c)
    out.append(dict(name="ours, converged (default PDSM)", m=float(lo.value), M=float(hi.value),
                    seconds=time.perf_counter() - t0, iterations=lo.iterations,
                    violation=max(float(lo.max_violation), float(hi.max_violation)),
                    theta_min=lo.theta.tolist(), theta_max=hi.theta.tolist()))
    t0 = time.perf_counter()
    lo, hi = lp_bound(fs, c, "min"), lp_bound(fs, c, "max")
    out.append(dict(name="exact LP (HiGHS)", m=float(lo.value), M=float(hi.value), seconds=time.perf_counter() - t0,
                    theta_min=lo.theta.tolist(), theta_max=hi.theta.tolist()))
    t0 = time.perf_counter()
    g = grid_bounds(fs, c, step=grid_step)
    out.append(dict(name=f"grid over [0,1]^3, step {grid_step} ({g.n_feasible} of {g.n_points} points feasible)",
                    m=g.m, M=g.M, seconds=time.perf_counter() - t0, resolution=g.resolution,
                    theta_min=g.theta_min.tolist(), theta_max=g.theta_max.tolist()))
    for r in out:
        r["x_robust"] = (r["M"] + r["m"]) / 2
        r["uninformativeness"] = (r["M"] - r["m"]) / 2
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid-step", type=float, default=0.01)
    ap.add_argument("--figures", type=Path, help="also write the figures into this folder")
    a = ap.parse_args()
    table = rows(a.grid_step)
    theta_star = torch.tensor([0.7, 0.1, 0.2], dtype=torch.float64)
    b = read_bundle(ROOT / "datasets" / "road")
    dj = float(((b.d1 - b.d2) * b.space.reward(theta_star)).sum())
    print(f"Delta J(r*) = {dj:.4f} (paper 0.39)\n")
    print("| run | m | M | x_robust = (M+m)/2 | I = (M-m)/2 | seconds |")
    print("|---|---|---|---|---|---|")
    for r in table:
        sec = "" if r["seconds"] is None else f"{r['seconds']:.2f}"
        print(f"| {r['name']} | {r['m']:.4f} | {r['M']:.4f} | {r['x_robust']:.4f} | {r['uninformativeness']:.4f} | {sec} |")
    if a.figures is not None:
        from robrel_torch.solvers.pdsm import PDSMConfig as Cfg
        from robrel_torch.plots import bundle_figures

        for p in bundle_figures(b, a.figures, method="pdsm", grid_step=0.02):
            print(p)
        paper_dir = a.figures / "paper_settings"
        bundle_figures(b, paper_dir, config=Cfg.paper(iterations=1200, step_size=0.01), grid_step=0.02)


if __name__ == "__main__":
    main()
