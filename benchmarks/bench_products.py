"""The dense continuation product in its two layouts (``model/stage_product.py``: PDHG's operator, backward induction).

``P V_{h+1}`` for every demonstration and stage at once, ``P (mD*(H-1), S*A, S)`` and ``n`` vectors a stage:

- rows: ``V (b, n, S)`` times ``P^T`` (a strided view), the form kept on the Intel Xeon;
- columns: ``P`` times ``V^T`` (a transposed view), the form :data:`~robrel_torch.model.stage_product.COLUMN_FORM_VENDORS`
  CPUs take from :data:`~robrel_torch.model.stage_product.COLUMN_FORM_FROM_BYTES` of transitions and at most
  :data:`~robrel_torch.model.stage_product.COLUMN_FORM_MAX_COLUMNS` columns;

each with the layout copy after it, timed through ``stage_product.rows_layout`` / ``columns_layout`` (the code the
solvers run), median of repeated calls, both in this run; ``rows / columns`` above 1 means the columns are faster.
The last column says which form the operator takes here, so a new machine shows at once whether the gate picks the
faster one.  ``read`` is one ``sum`` over ``P`` (the memory floor).

Usage: python benchmarks/bench_products.py [--out benchmarks/results/products.json]
One intra-op thread (torch.set_num_threads(1)).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_scale import machine  # noqa: E402
from robrel_torch.model import stage_product  # noqa: E402
from robrel_torch.model.stage_product import columns_layout, rows_layout  # noqa: E402

#: (S, A, H, demonstrations): the families' sizes (dense), with one and two demonstrations at the largest.
SIZES = [(6, 3, 5, 2), (50, 4, 10, 2), (100, 5, 20, 2), (200, 5, 20, 1), (200, 5, 20, 2)]
COLUMNS = [1, 2, 4, 16, 64]


def median_seconds(fn, budget: float = 0.2) -> float:
    fn(); fn()
    t = time.perf_counter(); fn(); one = time.perf_counter() - t
    times = []
    for _ in range(max(5, min(200, int(budget / max(one, 1e-6))))):
        t = time.perf_counter(); fn(); times.append(time.perf_counter() - t)
    return sorted(times)[len(times) // 2]


def bench(dtype: torch.dtype, S: int, A: int, H: int, mD: int, n: int) -> dict:
    g = torch.Generator().manual_seed(0)
    b = mD * (H - 1)
    P = torch.rand(b, S * A, S, generator=g, dtype=dtype)
    V = torch.rand(b, n, S, generator=g, dtype=dtype)
    err = float((rows_layout(P, V) - columns_layout(P, V)).abs().max())
    t_read = median_seconds(lambda: P.sum())
    t_rows = median_seconds(lambda: rows_layout(P, V))
    t_cols = median_seconds(lambda: columns_layout(P, V))
    return {"dtype": str(dtype).replace("torch.", ""), "S": S, "A": A, "H": H, "demonstrations": mD, "columns": n,
            "P_MB": P.numel() * P.element_size() / 1e6, "read_us": t_read * 1e6, "rows_us": t_rows * 1e6,
            "columns_us": t_cols * 1e6, "rows_over_columns": t_rows / t_cols, "max_abs_diff": err,
            "operator_takes": "columns" if stage_product.column_form(P, n) else "rows"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    info = machine()
    info["cpu_vendor"] = stage_product.CPU_VENDOR
    print(f"# {info}", flush=True)
    rows = []
    for dtype in (torch.float32, torch.float64):
        for S, A, H, mD in SIZES:
            for n in COLUMNS:
                r = bench(dtype, S, A, H, mD, n)
                rows.append(r)
                best = "columns" if r["rows_over_columns"] > 1 else "rows"
                print(f"{r['dtype']:7s} ({S},{A},{H}) mD={mD} n={n:3d} P {r['P_MB']:6.1f} MB: read {r['read_us']:8.1f} "
                      f"rows {r['rows_us']:8.1f} columns {r['columns_us']:8.1f} us  rows/columns "
                      f"{r['rows_over_columns']:5.2f}  faster: {best:7s} takes: {r['operator_takes']}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"machine": info, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
