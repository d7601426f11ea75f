"""A generated bundle of many audits (tests, benchmarks, the batch-audit docs): :func:`write_many_audits`.

Every audit shares the bundle's demonstrations and policy comparisons and has its own trajectory
comparisons (``preferences.csv`` rows with its ``audit`` name), all consistent with a hidden
reward ``r* ~ U[0, 1]^(H S A)`` (so no audit is empty):

- demonstration ``d``: trajectories of the ``r*``-optimal policy of environment ``demo_d`` mixed
  with uniform actions (``1 - expert_noise`` / ``expert_noise``), ``t = J*(r*) - <d^E, r*> + u``;
- policy comparison: two random policies in ``main``, the better under ``r*`` preferred,
  ``t = J^rej(r*) - J^pref(r*) + u``;
- trajectory comparison: two of the ``logs`` rollouts, ``t = G(rej; r*) - G(pref; r*) + u``;

``u ~ U[0, slack H]`` each.  The number of comparisons of an audit is drawn in
``comparisons`` (a range), so audits differ in size and in how fast a solver converges on them.
"""

from __future__ import annotations

import random
from pathlib import Path

import torch

from ..errors import InputDataError
from ..model.mdp import backward_induction
from ..model.tensor_input import is_integer
from ..model.scalar_input import check_int, check_real, check_seed
from ..model.path_input import as_path
from .bundle_write import BundleSpec, trajectory_id, write_bundle

__all__ = ["write_many_audits", "audit_name"]


def audit_name(i: int) -> str:
    """The name of audit ``i`` (0-based) of a generated bundle: ``a0000``, ``a0001``, ..."""
    return f"a{i:04d}"


def _empirical(st: torch.Tensor, ac: torch.Tensor, S: int, A: int) -> torch.Tensor:
    n, H = st.shape
    d = torch.zeros(H, S, A, dtype=torch.float64)
    d.index_put_((torch.arange(H).expand(n, H), st, ac), torch.full((n, H), 1.0 / n, dtype=torch.float64),
                 accumulate=True)
    return d


def write_many_audits(path: str | Path, n_audits: int, *, S: int = 6, A: int = 3, H: int = 5,
                      demonstrations: int = 2, policy_comparisons: int = 2, comparisons: tuple[int, int] = (4, 10),
                      trajectories: int = 80, slack: float = 0.1, expert_noise: float = 0.2, seed: int = 0,
                      solver: dict | None = None) -> Path:
    """Write a bundle of ``n_audits`` audits (named :func:`audit_name`) at ``path`` (a folder, created if
    missing; files of the same names are replaced).

    ``comparisons = (lo, hi)``: each audit gets ``lo..hi`` trajectory comparisons (uniform).  ``solver``:
    the manifest's ``[solver]`` table.  Deterministic in ``seed``.  Returns the bundle's path.
    """
    from ..testing import random_mdp, random_policy, sample_trajectories

    path = as_path(path, "write_many_audits: path")
    if not (isinstance(comparisons, (tuple, list)) and len(comparisons) == 2 and all(is_integer(v) for v in comparisons)):
        raise InputDataError(f"write_many_audits: comparisons must be (lo, hi), two integers, got {comparisons!r}")
    lo, hi = (int(v) for v in comparisons)
    n_audits = check_int(n_audits, "write_many_audits: n_audits")
    S, A, H, trajectories = (check_int(v, f"write_many_audits: {name}")
                             for v, name in ((S, "S"), (A, "A"), (H, "H"), (trajectories, "trajectories")))
    demonstrations, policy_comparisons = (check_int(v, f"write_many_audits: {name}", low=0) for v, name in
                                          ((demonstrations, "demonstrations"), (policy_comparisons, "policy_comparisons")))
    slack = check_real(slack, "write_many_audits: slack", low_open=False)
    expert_noise = check_real(expert_noise, "write_many_audits: expert_noise", low_open=False, high=1.0)
    seed = check_seed(seed, "write_many_audits: seed")
    if not 1 <= lo <= hi:
        raise InputDataError(f"write_many_audits: need n_audits >= 1 and 1 <= lo <= hi, got {n_audits}, {comparisons}")
    g = torch.Generator().manual_seed(seed)
    rng = random.Random(seed)
    r_star = torch.rand(H, S, A, generator=g, dtype=torch.float64)
    main = random_mdp(S, A, H, generator=g)
    envs = {"main": main}
    datasets, demos = {}, []
    for d in range(demonstrations):
        env = random_mdp(S, A, H, generator=g)
        opt = backward_induction(env.transitions, env.initial, r_star)
        greedy = torch.nn.functional.one_hot(opt.policy, A).to(torch.float64)
        st, ac = sample_trajectories(env, (1 - expert_noise) * greedy + expert_noise / A, 40, generator=g)
        gap = float(opt.value) - float((_empirical(st, ac, S, A) * r_star).sum())
        envs[f"demo{d}"], datasets[f"expert{d}"] = env, (st, ac)
        demos.append({"expert": f"expert{d}", "environment": f"demo{d}",
                      "t": gap + float(torch.rand(1, generator=g, dtype=torch.float32)) * slack * H})
    policies, pcs = {}, []
    for j in range(policy_comparisons):
        p, q = random_policy(S, A, H, generator=g), random_policy(S, A, H, generator=g)
        Jp, Jq = float((main.occupancy(p) * r_star).sum()), float((main.occupancy(q) * r_star).sum())
        policies[f"p{j}"], policies[f"q{j}"] = p, q
        pref, rej = (f"p{j}", f"q{j}") if Jp >= Jq else (f"q{j}", f"p{j}")
        pcs.append({"preferred": pref, "rejected": rej, "environment": "main",
                    "t": -abs(Jp - Jq) + float(torch.rand(1, generator=g, dtype=torch.float32)) * slack * H})
    policies["pi1"], policies["pi2"] = random_policy(S, A, H, generator=g), random_policy(S, A, H, generator=g)
    st, ac = sample_trajectories(main, random_policy(S, A, H, generator=g), trajectories, generator=g)
    datasets["logs"] = (st, ac)
    G = r_star[torch.arange(H), st, ac].sum(-1)  # (trajectories,) returns under r*
    prefs = []
    for i in range(n_audits):
        for _ in range(rng.randint(lo, hi)):
            a, b = rng.sample(range(trajectories), 2)
            pref, rej = (a, b) if G[a] >= G[b] else (b, a)
            prefs.append({"preferred": trajectory_id("logs", pref), "rejected": trajectory_id("logs", rej),
                          "t": float(G[rej] - G[pref]) + rng.uniform(0.0, slack * H), "audit": audit_name(i)})
    return write_bundle(path, BundleSpec(
        environments=envs, policies=policies, datasets=datasets, preferences=prefs, demonstrations=demos,
        policy_comparisons=pcs, application={"policy1": "pi1", "policy2": "pi2", "environment": "main",
                                             "estimates": [0.0]}, solver=solver))
