"""imitation runs audited end to end, on FrozenLake and on seals Random-v0.

imitation's rollouts (``generate_trajectories``), ``RandomFragmenter``, ``SyntheticGatherer``, ``PreferenceDataset``
and a ``BasicRewardNet`` trained by ``BasicRewardTrainer`` (an ensemble by ``EnsembleTrainer``), a few epochs;
then the feasible set, the trained network's table and its worst-case loss.  Reference: the bounds of an LP built
here from the fragments alone (FrozenLake: their steps from the fragmenter's replayed draws; seals: their states
read off the environment's observation matrix) and solved by scipy HiGHS, to 1e-7; the true reward must be feasible
and its verdict inside the bounds.
"""

import warnings

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from robrel_torch import RewardSpace, SlaterWarning, audit
from robrel_torch.errors import DataWarning
from robrel_torch.model.rewards import stationary_features
from robrel_torch.testing import random_policy
from robrel_torch.training.ensemble_audit import audit_ensemble
from robrel_torch.training.imitation_data import feedback_from_imitation
from robrel_torch.training.observations import ObservationEncoding
from robrel_torch.training.reward_nets import tabulate_ensemble, tabulate_reward_net

from conftest import random_fragments

pc = pytest.importorskip("imitation.algorithms.preference_comparisons",
                         reason="the optional 'imitation' extra is not installed")
rn = pytest.importorskip("imitation.rewards.reward_nets")


def _bounds(rows, t, c, lower, upper):
    """min and max of <c, r> over {rows r <= t, lower <= r <= upper} (scipy HiGHS)."""
    out = []
    for sign in (1.0, -1.0):
        res = linprog(sign * c, A_ub=np.array(rows), b_ub=np.array(t), bounds=[(lower, upper)] * len(c),
                      method="highs")
        assert res.status == 0
        out.append(sign * res.fun)
    return out


def _train(net, ds, log, trainer=None, epochs=3):
    trainer = trainer or pc.BasicRewardTrainer
    model = pc.PreferenceModel(net)
    trainer(model, pc.CrossEntropyRewardLoss(), rng=np.random.default_rng(0), epochs=epochs,
            custom_logger=log).train(ds)
    return net


def test_frozen_lake_run(frozen_lake, fragmenter_draws, quiet):
    fl = frozen_lake
    H, S, A, L, n = fl.H, fl.S, fl.A, 4, 120
    pairs = random_fragments(fl.trajectories, L, n, 21, quiet)
    ds = pc.PreferenceDataset()
    ds.push(pairs, pc.SyntheticGatherer(temperature=0, sample=False, custom_logger=quiet)(pairs).astype(np.float32))
    torch.manual_seed(0)
    net = _train(rn.BasicRewardNet(fl.venv.observation_space, fl.venv.action_space), ds, quiet)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", (DataWarning, SlaterWarning))
        fb = feedback_from_imitation(ds, horizon=H, states=S, actions=A, temperature=0, trajectories=fl.trajectories)
        space = RewardSpace.tabular(H, S, A)
        fs = fb.feasible_set(space)
        table = tabulate_reward_net(net, horizon=H, states=S, actions=A, unobserved_reward=0.0)
        d1 = fl.mdp.occupancy(fl.policy)
        d2 = fl.mdp.occupancy(random_policy(S, A, H, generator=torch.Generator().manual_seed(1)))
        rep = audit(fs, d1, d2, rewards=[table, fl.reward], method="lp")
    # the reference LP, from the fragments' own steps
    draws = fragmenter_draws(fl.trajectories, L, n, seed=21)

    def counts(k):
        e, h = draws[k]
        w = np.zeros((H, S, A))
        for j in range(L):
            w[h + j, int(fl.trajectories[e].obs[h + j]), int(fl.trajectories[e].acts[h + j])] += 1
        return w.ravel()

    rows = []
    for i, q in enumerate(ds.preferences):
        d = counts(2 * i + 1) - counts(2 * i)  # G2 - G1 as a row
        rows += ([d] if q != 0.0 else []) + ([-d] if q != 1.0 else [])  # 1: G2 <= G1, 0: G1 <= G2, a tie: both
    c = (d1 - d2).numpy().ravel()
    m, M = _bounds(rows, [0.0] * len(rows), c, 0.0, 1.0)
    assert float(rep.m) == pytest.approx(m, abs=1e-7) and float(rep.M) == pytest.approx(M, abs=1e-7)
    net_est, true_est = rep.reward_estimates
    x = float((table.numpy().ravel() * c).sum())
    assert float(net_est.x) == pytest.approx(x, abs=1e-12)
    assert float(net_est.worst_case_loss) == pytest.approx(max(x - m, M - x), abs=1e-7)
    assert bool(true_est.in_feasible_set) and m - 1e-9 <= float(true_est.x) <= M + 1e-9
    # an ensemble trained by imitation: its mean and each member audited
    torch.manual_seed(1)
    ens = rn.RewardEnsemble(fl.venv.observation_space, fl.venv.action_space,
                            [rn.BasicRewardNet(fl.venv.observation_space, fl.venv.action_space) for _ in range(3)])
    _train(ens, ds, quiet, trainer=pc.EnsembleTrainer, epochs=2)
    tabs = tabulate_ensemble(ens, horizon=H, states=S, actions=A, unobserved_reward=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SlaterWarning)
        res = audit_ensemble(fs, d1, d2, tabs, method="lp")
    xs = [float((tabs.members[k].numpy().ravel() * c).sum()) for k in range(3)]
    assert res.member_x.tolist() == pytest.approx(xs, abs=1e-12) and float(res.mean.x) == pytest.approx(np.mean(xs))
    assert [float(e.worst_case_loss) for e in res.members] == pytest.approx([max(v - m, M - v) for v in xs], abs=1e-7)
    assert res.spread == pytest.approx(max(xs) - min(xs)) and res.spread > 0


def test_seals_random_run(seals_random, quiet):
    sr = seals_random
    H, S, A, beta, tol = sr.H, sr.S, sr.A, 5.0, 1e-3
    pairs = random_fragments(sr.trajectories, 5, 100, 22, quiet)
    ds = pc.PreferenceDataset()
    ds.push(pairs, pc.SyntheticGatherer(temperature=beta, sample=False, custom_logger=quiet)(pairs).astype(np.float32))
    assert 0 < ds.preferences.min() and ds.preferences.max() < 1  # soft labels: BTL bands
    torch.manual_seed(2)
    net = _train(rn.BasicRewardNet(sr.venv.observation_space, sr.venv.action_space), ds, quiet)
    enc = ObservationEncoding.for_env(sr.env)
    fb = feedback_from_imitation(ds, horizon=H, states=S, actions=A, observations=enc, temperature=beta,
                                 tolerance=tol, stationary=True)  # the float32 labels are within tol
    lo, hi = -6.0, 6.0
    space = RewardSpace.linear(stationary_features(torch.eye(S * A, dtype=torch.float64).reshape(S, A, -1), H),
                               lower=lo, upper=hi)
    fs = fb.feasible_set(space)
    table = tabulate_reward_net(net, horizon=H, states=S, actions=A, observations=enc)
    g = torch.Generator().manual_seed(3)
    d1, d2 = (sr.mdp.occupancy(random_policy(S, A, H, generator=g)) for _ in range(2))
    rep = audit(fs, d1, d2, rewards=[table, sr.reward], method="lp")
    # the reference LP over theta = r(s, a): states read off the observation matrix here
    om = sr.env.unwrapped.observation_matrix.astype(np.float64)

    def counts(f):
        w = np.zeros(S * A)
        for o, a in zip(f.obs[:-1], f.acts):
            w[int(np.abs(om - o).max(1).argmin()) * A + int(a)] += 1
        return w

    rows, t = [], []
    for f1, f2, q in zip(ds.fragments1, ds.fragments2, ds.preferences):
        d = counts(f1) - counts(f2)  # |G1 - G2 - beta logit(q)| <= tol
        off = beta * np.log(q / (1 - q))
        rows += [d, -d]
        t += [off + tol, tol - off]
    c = (d1 - d2).sum(0).numpy().ravel()
    m, M = _bounds(rows, t, c, lo, hi)
    assert float(rep.m) == pytest.approx(m, abs=1e-7) and float(rep.M) == pytest.approx(M, abs=1e-7)
    net_est, true_est = rep.reward_estimates
    x = float(((d1 - d2) * table).sum())
    assert float(net_est.worst_case_loss) == pytest.approx(max(x - m, M - x), abs=1e-7)
    assert bool(true_est.in_feasible_set) and m - 1e-9 <= float(true_est.x) <= M + 1e-9
