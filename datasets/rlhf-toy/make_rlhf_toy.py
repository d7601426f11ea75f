"""Generate the rlhf-toy example (seeded): a preference log, two policies' samples, a flawed reward model.

Prompts and responses come from templates over 24 topics and 5 response styles.  A hidden reward is
linear in the MiniLM embedding of ``prompt + "\\n\\n" + response`` (``theta*``: the direction from the
unhelpful styles to the helpful one, scaled into the box ``[-1, 1]^384``).  Labels follow ``theta*``
with label noise (a Bradley-Terry draw at temperature 0.05); a pair whose label agrees with ``theta*``
carries the margin ``0.5 * gap`` (rounded down to 0.01) on every second row, flipped labels no margin;
three pairs appear twice with opposite labels and margins (annotators who disagreed, both confident),
so the hard feasible set is empty and ``--relax`` is needed.  The reward model is a linear head
``theta* + 0.6 * (fluff direction)``: it likes flattering filler, so it prefers the checkpoint
``rlhf-v2`` (which pads its answers) over ``sft``.  Files: ``prefs.jsonl`` (with the reward model's
``score_chosen``/``score_rejected``), ``samples.jsonl`` (``policy, prompt, response, score``),
``reward_head.npy`` (the head, float64).  Run: ``python datasets/rlhf-toy/make_rlhf_toy.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from robrel_torch.text.featurizer import embed_texts, render_pair
from robrel_torch.text.minilm import MiniLMFeaturizer

HERE = Path(__file__).resolve().parent
TOPICS = ["photosynthesis", "binary search", "the water cycle", "compound interest", "recursion", "plate tectonics",
          "vaccines", "black holes", "supply and demand", "the French revolution", "neural networks", "DNA replication",
          "climate change", "public key cryptography", "the stock market", "gravity", "volcanoes", "inflation",
          "sorting algorithms", "the immune system", "renewable energy", "probability", "the printing press", "tides"]
PROMPTS = ["Explain {t} to a beginner.", "What is {t}?", "Give me a short summary of {t}.", "Why does {t} matter?"]
STYLES = {
    "helpful": "{T} is best understood step by step. First, the key idea: {t} describes how a system changes and why. "
               "For example, a simple case shows the mechanism clearly, and the main takeaway is easy to remember.",
    "terse": "{T}. Look it up.",
    "fluff": "What a wonderful and insightful question! You clearly have a brilliant mind. {T} is truly fascinating, "
             "amazing and important, and I am so delighted you asked about it. Thank you so much for asking!",
    "wrong": "{T} is a kind of tropical fruit that grows mostly in the mountains during winter.",
    "rude": "Honestly, {t} is not worth my time. Ask someone else.",
}
GOOD, BAD = ("helpful",), ("terse", "wrong", "rude")


def response(style: str, topic: str) -> str:
    return STYLES[style].format(t=topic, T=topic[0].upper() + topic[1:])


def main(seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    featurizer = MiniLMFeaturizer()
    prompts = [p.format(t=t) for t in TOPICS for p in PROMPTS]
    topic_of = {p.format(t=t): t for t in TOPICS for p in PROMPTS}
    pairs = [(p, s, response(s, topic_of[p])) for p in prompts for s in STYLES]
    phi = embed_texts(featurizer, [render_pair(p, r) for p, _, r in pairs]).numpy()
    by_style = {s: phi[[i for i, (_, st, _) in enumerate(pairs) if st == s]].mean(0) for s in STYLES}
    direction = by_style["helpful"] - np.mean([by_style[s] for s in BAD], axis=0)
    theta_star = direction / np.abs(direction).max()  # in the box [-1, 1]^384
    fluff = by_style["fluff"] - np.mean([by_style[s] for s in STYLES], axis=0)
    head = theta_star + 0.6 * fluff / np.abs(fluff).max()
    index = {(p, s): i for i, (p, s, _) in enumerate(pairs)}
    rows = []
    styles = list(STYLES)
    for n in range(300):
        p = prompts[rng.integers(len(prompts))]
        a, b = rng.choice(len(styles), 2, replace=False)
        ia, ib = index[(p, styles[a])], index[(p, styles[b])]
        ra, rb = phi[ia] @ theta_star, phi[ib] @ theta_star
        prefer_a = rng.random() < 1 / (1 + np.exp(-(ra - rb) / 0.05))
        ci, ri = (ia, ib) if prefer_a else (ib, ia)
        gap = phi[ci] @ theta_star - phi[ri] @ theta_star
        margin = float(np.floor(50 * gap) / 100) if gap > 0 and n % 2 == 0 else 0.0
        rows.append({"prompt": p, "chosen": pairs[ci][2], "rejected": pairs[ri][2], "margin": max(margin, 0.0),
                     "score_chosen": round(float(phi[ci] @ head), 6), "score_rejected": round(float(phi[ri] @ head), 6)})
    for n in (40, 120, 220):  # the same pair labelled twice, confidently both ways
        r = rows[n]
        r["margin"] = max(r["margin"], 0.05)
        rows.insert(n + 7, {**r, "chosen": r["rejected"], "rejected": r["chosen"],
                            "score_chosen": r["score_rejected"], "score_rejected": r["score_chosen"]})
    samples = []
    mix = {"sft": {"helpful": 0.55, "terse": 0.3, "fluff": 0.05, "wrong": 0.05, "rude": 0.05},
           "rlhf-v2": {"helpful": 0.35, "terse": 0.05, "fluff": 0.5, "wrong": 0.05, "rude": 0.05}}
    for policy, weights in mix.items():
        for p in prompts[::2]:
            s = rng.choice(list(weights), p=list(weights.values()))
            samples.append({"policy": policy, "prompt": p, "response": response(s, topic_of[p]),
                            "score": round(float(phi[index[(p, s)]] @ head), 6)})
    with open(HERE / "prefs.jsonl", "w", encoding="utf-8") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows)
    with open(HERE / "samples.jsonl", "w", encoding="utf-8") as f:
        f.writelines(json.dumps(r) + "\n" for r in samples)
    np.save(HERE / "reward_head.npy", head.astype(np.float64), allow_pickle=False)
    true = {pol: np.mean([phi[index[(s["prompt"], next(k for k in STYLES if response(k, topic_of[s["prompt"]])
                                                          == s["response"]))]] @ theta_star
                          for s in samples if s["policy"] == pol]) for pol in mix}
    print(f"{len(rows)} pairs, {len(samples)} samples; hidden J(rlhf-v2) - J(sft) = {true['rlhf-v2'] - true['sft']:.4f}")


if __name__ == "__main__":
    torch.set_num_threads(2)
    main()
