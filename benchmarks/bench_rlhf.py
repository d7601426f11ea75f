"""Preference-log audits at scale: 10^5 pairs x 384 features by constraint generation vs the exact LP (HiGHS on
every row) where the LP finishes, peak memory, MiniLM texts per second, and the cache's zero-call second audit.

Run: ``python benchmarks/bench_rlhf.py`` (one thread; writes benchmarks/results/rlhf.json).
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def problem(n: int, k: int = 384, seed: int = 0):
    """Rows of a log labelled by a hidden theta (unit-norm embedding-like features, float32 draws)."""
    from robrel_torch.model.feasible_set import FeasibleSet
    from robrel_torch.model.feedback import LinearFeedback
    from robrel_torch.model.rewards import RewardSpace

    g = torch.Generator().manual_seed(seed)
    theta = torch.rand(k, generator=g, dtype=torch.float64) * 2 - 1
    G = torch.empty(n, k, dtype=torch.float64)
    for a in range(0, n, 10_000):  # chunks keep the draws small
        x = torch.randn(min(10_000, n - a), 2, k, generator=g)
        x = x / x.norm(dim=-1, keepdim=True)
        d = (x[:, 0] - x[:, 1]).to(torch.float64)
        G[a:a + d.shape[0]] = -torch.sign(d @ theta).unsqueeze(-1) * d
    c = (torch.randn(k, generator=g, dtype=torch.float64) * 0.05).reshape(1, 1, k)
    fs = FeasibleSet(RewardSpace.parameters(k), linear_feedback=LinearFeedback(G, torch.zeros(n, dtype=torch.float64)))
    return fs, c


def solve(n: int, method: str) -> dict:
    from robrel_torch.solvers.table import solve_bounds

    fs, c = problem(n)
    t0 = time.perf_counter()
    lo, hi = solve_bounds(fs, c, method=method)
    return {"n": n, "method": method, "m": float(lo.value), "M": float(hi.value), "seconds": time.perf_counter() - t0,
            "max_violation": float(max(lo.max_violation, hi.max_violation)),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def in_subprocess(n: int, method: str) -> dict:
    code = (f"import json, torch, sys; sys.path.insert(0, {str(ROOT)!r}); torch.set_num_threads(1); "
            f"sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); import bench_rlhf; "
            f"print(json.dumps(bench_rlhf.solve({n}, {method!r})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def minilm(n_texts: int) -> dict:
    from robrel_torch.text.cache import EmbeddingCache
    from robrel_torch.text.featurizer import embed_texts
    from robrel_torch.text.minilm import MiniLMFeaturizer

    texts = [f"Question {i}: how do I fix error {i % 97} in module {i % 13}?\n\nTry restarting step {i % 7}."
             for i in range(n_texts)]
    with tempfile.TemporaryDirectory() as d:
        f = MiniLMFeaturizer()
        f(["warm up"])
        t0 = time.perf_counter()
        embed_texts(f, texts, cache=EmbeddingCache(d))
        seconds = time.perf_counter() - t0
        again = MiniLMFeaturizer()
        t1 = time.perf_counter()
        embed_texts(again, texts, cache=EmbeddingCache(d))
        cached = time.perf_counter() - t1
    return {"texts": n_texts, "seconds": seconds, "texts_per_second": n_texts / seconds,
            "second_audit_model_calls": again.calls, "second_audit_seconds": cached}


def main() -> None:
    torch.set_num_threads(1)
    rows = []
    for n in (2_000, 10_000):  # where HiGHS on every row finishes
        cp, lp = in_subprocess(n, "cutting-plane"), in_subprocess(n, "lp")
        width = lp["M"] - lp["m"]
        rows.append({"n": n, "cutting_plane": cp, "lp": lp, "speedup": lp["seconds"] / cp["seconds"],
                     "rel_error_m": abs(cp["m"] - lp["m"]) / max(width, 1e-12),
                     "rel_error_M": abs(cp["M"] - lp["M"]) / max(width, 1e-12)})
        print(json.dumps(rows[-1]), flush=True)
    big = in_subprocess(100_000, "cutting-plane")
    print(json.dumps(big), flush=True)
    text = minilm(int(sys.argv[1]) if len(sys.argv) > 1 else 10_000)
    print(json.dumps(text), flush=True)
    out = {"threads": 1, "compared_with_lp": rows, "n_100000": big, "minilm": text}
    (ROOT / "benchmarks" / "results" / "rlhf.json").write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
