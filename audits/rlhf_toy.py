"""The rlhf-toy audit: is checkpoint ``sft`` really worse than ``rlhf-v2``, as the reward model says?

Runs the audit of ``datasets/rlhf-toy`` (MiniLM features, cached; ``--relax drop``, since three pairs were
labelled both ways), audits the reward model's linear head, and plots the uninformativeness against the
number of pairs (nested prefixes of the log): ``docs/figures/rlhf_toy_uninformativeness.png``.
Run: ``python audits/rlhf_toy.py`` (about a minute on 2 cores; the second run reuses the cached embeddings).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from robrel_torch.io.policy_samples import read_policy_samples
from robrel_torch.io.preference_audit import audit_preferences, log_features
from robrel_torch.io.preference_log import read_preference_log
from robrel_torch.text.cache import EmbeddingCache
from robrel_torch.text.minilm import MiniLMFeaturizer

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets" / "rlhf-toy"
FIGURE = ROOT / "docs" / "figures" / "rlhf_toy_uninformativeness.png"
SIZES = (25, 50, 100, 150, 200, 250, 303)


def prefix(log, n: int):
    """The first ``n`` rows of the log."""
    cut = {f.name: getattr(log, f.name) for f in dataclasses.fields(log)}
    for name, value in cut.items():
        if isinstance(value, (tuple, torch.Tensor)) and name != "ignored":
            cut[name] = value[:n]
    return dataclasses.replace(log, **cut)


def curve(log, samples, feats) -> list[tuple[int, float]]:
    """Uninformativeness of the audit of each prefix of the log (``--relax drop``)."""
    out = []
    for n in SIZES:
        sub = prefix(log, n)
        f = dataclasses.replace(feats, chosen=feats.chosen[:n], rejected=feats.rejected[:n])
        entry = audit_preferences(sub, samples, f, relax="drop")[0]
        out.append((n, entry["uninformativeness"]))
    return out


def main() -> None:
    torch.set_num_threads(2)
    log = read_preference_log(DATA / "prefs.jsonl")
    samples = read_policy_samples(DATA / "samples.jsonl")
    feats = log_features(log, samples, MiniLMFeaturizer(), cache=EmbeddingCache())
    head = torch.from_numpy(np.load(DATA / "reward_head.npy", allow_pickle=False))
    entry = audit_preferences(log, samples, feats, relax="drop", head=head)[0]
    print(f"P1 - P2 = {' - '.join(entry['policies'])}: m = {entry['m']:.4f}, M = {entry['M']:.4f}, "
          f"x_robust = {entry['x_robust']:.4f}, uninformativeness = {entry['uninformativeness']:.4f}")
    for e in entry["estimates"]:
        print(f"  {e['source']}: x = {e['x']:.4f}, worst-case loss {e['worst_case_loss']:.4f}")
    print(f"  reward-bench accuracy on the log: {entry['agreement']['accuracy']:.3f}")
    print(f"  dropped: {', '.join(entry['relax']['dropped'])}")
    h = entry["head"]
    print(f"  linear head in the feasible set: {h['in_feasible_set']}; violates {h['violated']} preference(s)")
    points = curve(log, samples, feats)
    for n, u in points:
        print(f"  {n:4d} pairs: uninformativeness {u:.4f}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot([n for n, _ in points], [u for _, u in points], marker="o")
    ax.set_xlabel("preference pairs in the log")
    ax.set_ylabel("uninformativeness (M - m) / 2")
    ax.set_title("rlhf-toy: sft vs rlhf-v2, MiniLM features, box [-1, 1]")
    fig.tight_layout()
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=120)
    print(f"wrote {FIGURE.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
