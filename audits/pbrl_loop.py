"""A seeded preference-learning loop audited after every round of labels.

    python audits/pbrl_loop.py [--rounds 12] [--per-round 6] [--threshold 0.07] [--out out/pbrl]

A small tabular environment (12 states, 3 actions, H = 5) with a reward linear in 3 state
features (theta* hidden); pi1 and pi2 are optimal for two different features. Each round,
pairs of rollouts (one of each policy, with 50% random actions) are labelled by their true return
gap to within +-0.1 (two comparisons per pair, so theta* stays feasible) and a Bradley-Terry reward model (torch, theta = sigmoid(w)) is trained on
all labels so far. After each round a :class:`~robrel_torch.training.auditor.RobustAuditor` (warm
started) reports [m_hat, M_hat], the model's verdict x = J^pi1 - J^pi2 under its reward, the
worst-case loss of x and whether the model's reward is in the feasible set; the loop stops
asking for labels once the uninformativeness (M_hat - m_hat)/2 is below the threshold.
Writes rounds.csv and interval.png into --out and says where.  A label is one annotated pair (two
comparisons in the feasible set); the screen, the plot and rounds.csv count labels alike.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from robrel_torch import RewardSpace
from robrel_torch.model.rewards import state_features
from robrel_torch.training.auditor import RobustAuditor
from robrel_torch.training.callbacks import CSVRoundLogger
from robrel_torch.testing import random_mdp, sample_trajectories

#: Accuracy of the annotators' reported return gaps.
ACCURACY = 0.1


def run(rounds: int = 12, per_round: int = 6, threshold: float = 0.07, out: Path = Path("out/pbrl"),
        seed: int = 0, plot: bool = True) -> list[dict]:
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(seed)
    S, A, H, k = 12, 3, 5, 3
    mdp = random_mdp(S, A, H, generator=g, successors=3)
    # each state shows one of the k items (one-hot features), as in the paper's road
    phi = torch.nn.functional.one_hot(torch.randint(k, (S,), generator=g), k).to(torch.float64)
    space = RewardSpace.linear(state_features(phi, H, A))
    theta_star = torch.tensor([0.8, 0.2, 0.5], dtype=torch.float64)
    # the compared policies: optimal for "feature 0 only" and for "feature 1 only"
    pi1 = mdp.solve(space.reward(torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))).policy
    pi2 = mdp.solve(space.reward(torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))).policy
    d1, d2 = mdp.occupancy(pi1), mdp.occupancy(pi2)
    # labels compare rollouts of the two candidate policies, played with 50% random actions
    onehot = lambda p: torch.nn.functional.one_hot(p, A).to(torch.float64) * 0.5 + 0.5 / A  # noqa: E731
    behaviour = [onehot(pi1), onehot(pi2)]
    true_dj = float(((d1 - d2) * space.reward(theta_star)).sum())
    auditor = RobustAuditor(space, d1, d2)
    w = torch.zeros(k, dtype=torch.float64, requires_grad=True)  # the reward model: theta = sigmoid(w)
    opt = torch.optim.Adam([w], lr=0.1)
    labels_s, labels_a = [], []
    out.mkdir(parents=True, exist_ok=True)
    n_labels = lambda: sum(int(p.shape[0]) for p, _ in labels_s)  # noqa: E731 - annotated pairs so far
    logger = CSVRoundLogger(out / "rounds.csv", estimate=lambda: float(auditor.implied_estimate(torch.sigmoid(w.detach()))),
                            labels=n_labels)
    hist = []
    steps = torch.arange(H)
    for rnd in range(1, rounds + 1):
        # new labels: pairs of rollouts of random policies, ordered by their true return
        s1, a1 = sample_trajectories(mdp, behaviour[0], per_round, generator=g)
        s2, a2 = sample_trajectories(mdp, behaviour[1], per_round, generator=g)
        s, a = torch.stack([s1, s2], 1), torch.stack([a1, a2], 1)  # (per_round, 2, H)
        G = space.reward(theta_star)[steps, s, a].sum(-1)  # (per_round, 2)
        first = (G[:, 0] >= G[:, 1])
        pref_s = torch.where(first[:, None], s[:, 0], s[:, 1]); rej_s = torch.where(first[:, None], s[:, 1], s[:, 0])
        pref_a = torch.where(first[:, None], a[:, 0], a[:, 1]); rej_a = torch.where(first[:, None], a[:, 1], a[:, 0])
        # graded labels: the annotator reports the return gap to within +-0.1, i.e. two comparisons per pair,
        # G(rej) - G(pref) <= -(gap - 0.1) and G(pref) - G(rej) <= gap + 0.1 (hard preferences alone leave
        # the reward's scale free: every lambda * theta* with lambda >= 0 would stay feasible)
        gap = (G[:, 0] - G[:, 1]).abs()
        auditor.add_trajectory_comparisons(pref_s, pref_a, rej_s, rej_a, -(gap - ACCURACY))
        auditor.add_trajectory_comparisons(rej_s, rej_a, pref_s, pref_a, gap + ACCURACY)
        labels_s.append((pref_s, rej_s)); labels_a.append((pref_a, rej_a))
        # Bradley-Terry training on every label so far
        ps = torch.cat([p for p, _ in labels_s]); rs = torch.cat([r for _, r in labels_s])
        pa = torch.cat([p for p, _ in labels_a]); ra = torch.cat([r for _, r in labels_a])
        for _ in range(60):
            r = space.reward(torch.sigmoid(w))
            margin = r[steps, ps, pa].sum(-1) - r[steps, rs, ra].sum(-1)
            loss = torch.nn.functional.softplus(-margin * 5.0).mean()
            opt.zero_grad(); loss.backward(); opt.step()
        m, M = auditor.refresh()
        theta_model = torch.sigmoid(w).detach()
        x = float(auditor.implied_estimate(theta_model))
        row = dict(round=rnd, labels=n_labels(), m=float(m), M=float(M), x=x, true=true_dj,
                   worst_case_loss=float(auditor(torch.tensor(x, dtype=torch.float64))),
                   uninformativeness=float(M - m) / 2, in_feasible_set=auditor.contains(theta_model),
                   iterations=auditor.last_iterations)
        hist.append(row)
        logger.on_round(auditor, rnd)
        print(f"round {rnd:2d} labels {row['labels']:3d} ({auditor.feasible_set.n_constraints} comparisons)  [m, M] = [{row['m']:+.3f}, {row['M']:+.3f}]  "
              f"x_model = {x:+.3f} (true {true_dj:+.3f})  worst-case loss {row['worst_case_loss']:.3f}  "
              f"model feasible: {row['in_feasible_set']}  PDSM iterations {row['iterations']}")
        if row["uninformativeness"] < threshold:
            print(f"uninformativeness {row['uninformativeness']:.3f} < {threshold}: stop asking for labels")
            break
    if plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        n = [h["labels"] for h in hist]
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.fill_between(n, [h["m"] for h in hist], [h["M"] for h in hist], alpha=0.3, label="[m̂, M̂]")
        ax.plot(n, [h["x"] for h in hist], "o-", label="reward model's x")
        ax.axhline(true_dj, color="k", ls="--", label="true ΔJ")
        ax.set_xlabel("labels"); ax.set_ylabel("J^π1 − J^π2"); ax.legend(); fig.tight_layout()
        fig.savefig(out / "interval.png", dpi=120)
        plt.close(fig)
    print(f"wrote {out / 'rounds.csv'}" + (f" and {out / 'interval.png'}" if plot else ""))
    return hist


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--per-round", type=int, default=6)
    ap.add_argument("--threshold", type=float, default=0.07)
    ap.add_argument("--out", type=Path, default=Path("out/pbrl"))
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    run(a.rounds, a.per_round, a.threshold, a.out, a.seed)


if __name__ == "__main__":
    main()
