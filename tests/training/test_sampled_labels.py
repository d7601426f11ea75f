"""Sampled labels that contradict each other are named, with the threshold that keeps the judge's reward feasible.

References: an independent strict-feasibility LP (scipy HiGHS on rows built here from the fragments: maximise the
margin m with G(rej) - G(pref) + m <= 0 in the box) says that every named conflict is an irreducible infeasible
subset; the threshold is checked against its closed form and by sampling imitation's own SyntheticGatherer.
"""

import math
import warnings

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from robrel_torch import RewardSpace, SlaterWarning
from robrel_torch.errors import DataWarning
from robrel_torch.model.rewards import state_features, stationary_features
from robrel_torch.training.imitation_data import feedback_from_imitation
from robrel_torch.training.observations import ObservationEncoding
from robrel_torch.training.sampled_labels import (
    label_conflicts,
    sampled_label_threshold,
)

from conftest import random_fragments

pc = pytest.importorskip("imitation.algorithms.preference_comparisons",
                         reason="the optional 'imitation' extra is not installed")


def _frag(states, actions, rews=None):
    rews = np.zeros(len(actions), np.float32) if rews is None else np.asarray(rews, np.float32)
    return pc.TrajectoryWithRew(obs=np.array(list(states) + [0]), acts=np.array(actions), infos=None, terminal=False,
                                rews=rews)


def _margin(rows, k, lower, upper):
    """Largest m with <g, r> + m <= 0 for every row g (k-vectors) and lower <= r <= upper (capped at 1)."""
    if not rows:
        return 1.0
    A = np.hstack([np.array(rows), np.ones((len(rows), 1))])
    res = linprog(np.r_[np.zeros(k), -1.0], A_ub=A, b_ub=np.zeros(len(rows)),
                  bounds=[(lower, upper)] * k + [(None, 1.0)], method="highs")
    assert res.status == 0
    return -res.fun


def _stationary_row(pair, label, S, A, *, by_state=False):
    """G(rejected) - G(preferred) as (S * A,) counts (or (S,) with by_state), built from the fragments' own states
    and actions."""
    g = np.zeros(S if by_state else S * A)
    pref, rej = (pair[0], pair[1]) if label == 1 else (pair[1], pair[0])
    for f, sign in ((rej, 1.0), (pref, -1.0)):
        for s, a in zip(f.obs[:-1], f.acts):
            g[int(s) if by_state else int(s) * A + int(a)] += sign
    return g


def _assert_irreducible(conflicts, rows_of, k, lower, upper):
    for c in conflicts:
        rows = [rows_of[i] for i in c]
        assert _margin(rows, k, lower, upper) <= 1e-9, c
        for j in range(len(rows)):
            assert _margin(rows[:j] + rows[j + 1:], k, lower, upper) > 1e-7, (c, j)


def test_cycles_and_linear_contradictions_are_named():
    S, A, H = 4, 1, 2
    f = {n: _frag(s, [0, 0]) for n, s in {"xx": [0, 0], "zz": [2, 2], "yy": [1, 1], "ww": [3, 3], "zw": [2, 3],
                                          "xy": [0, 1], "yz": [1, 2], "wx": [3, 0]}.items()}
    pairs = [(f["xx"], f["zz"]), (f["yy"], f["ww"]),  # x > z, y > w
             (f["zw"], f["xy"]),                      # z + w > x + y: contradicts the two above, and is no cycle
             (f["yz"], f["wx"]), (f["wx"], f["yz"])]  # a 2-cycle
    labels = [1.0] * 5
    fb = feedback_from_imitation(pairs, labels, horizon=H, states=S, actions=A, stationary=True)
    space = RewardSpace.linear(stationary_features(torch.eye(S * A, dtype=torch.float64).reshape(S, A, -1), H),
                               lower=-1.0, upper=1.0)
    lc = label_conflicts(fb, space, temperature=0.5)
    assert lc and lc.complete and lc.slack <= 1e-9
    assert lc.conflicts == ((3, 4), (0, 1, 2)) and lc.pairs == (0, 1, 2, 3, 4)
    assert lc.labels[0] == ("pair 3", "pair 4")
    rows = {i: _stationary_row(pairs[i], 1, S, A) for i in range(5)}
    _assert_irreducible(lc.conflicts, rows, S * A, -1.0, 1.0)
    msg = str(lc)
    assert "2 conflict(s) among the 5 hard labels: [pair 3, pair 4]; [pair 0, pair 1, pair 2]" in msg
    assert f"t = sampled_label_threshold(temperature, 5, confidence=0.95) = {0.5 * math.log(5 / 0.05 - 1):.4g}" in msg
    clean = feedback_from_imitation(pairs[:2] + pairs[3:4], labels[:3], horizon=H, states=S, actions=A,
                                    stationary=True)
    assert not label_conflicts(clean, space) and "no conflict" in str(label_conflicts(clean, space))


def test_the_threshold_is_the_union_bound(quiet):
    for beta, m, conf in ((0.5, 300, 0.95), (2.0, 10, 0.9), (1.0, 1, 0.99)):
        t = sampled_label_threshold(beta, m, confidence=conf)
        p_wrong = 1 / (1 + math.exp(t / beta))  # a label against a gap just above t
        assert m * p_wrong == pytest.approx(1 - conf, rel=1e-12)
        assert 1 - (1 - p_wrong) ** m <= 1 - conf  # the chance that some row is violated, gaps at the worst
    # imitation's gatherer, with every gap just above t against the label: few runs violate any row
    beta, m = 0.5, 40
    t = sampled_label_threshold(beta, m)
    pairs = [(_frag([0], [0], [0.0]), _frag([1], [0], [t + 1e-6])) for _ in range(m)]
    runs = 400
    gatherers = [pc.SyntheticGatherer(temperature=beta, sample=True, rng=np.random.default_rng(seed),
                                      custom_logger=quiet) for seed in range(runs)]
    bad = sum(bool((g(pairs) == 1).any()) for g in gatherers)
    assert bad / runs <= 0.05 + 3 * math.sqrt(0.05 * 0.95 / runs)


def test_sampled_labels_of_seals_random(seals_random, quiet):
    """imitation's sampled labels on seals Random-v0, audited with state rewards (the judge's reward is one): the
    conflicts are named, each an irreducible subset with a row the judge's reward does not satisfy strictly; with
    the threshold the judge's reward is feasible and nothing conflicts."""
    sr = seals_random
    H, S, A = sr.H, sr.S, sr.A
    pairs = random_fragments(sr.trajectories, 5, 150, 12, quiet)
    gatherer = pc.SyntheticGatherer(temperature=1.0, sample=True, rng=np.random.default_rng(2), custom_logger=quiet)
    ds = pc.PreferenceDataset()
    ds.push(pairs, gatherer(pairs).astype(np.float32))
    enc = ObservationEncoding.for_env(sr.env)
    space = RewardSpace.linear(state_features(torch.eye(S, dtype=torch.float64), H, A), lower=-6.0, upper=6.0)
    theta = sr.reward[0, :, 0]
    fb = feedback_from_imitation(ds, horizon=H, states=S, actions=A, observations=enc, stationary=True)
    values = fb.feasible_set(space).values(theta)
    assert int((values > 1e-6).sum()) > 0  # some sampled labels went the wrong way
    lc = label_conflicts(fb, space, temperature=1.0)
    assert len(lc.conflicts) >= 3 and lc.complete and max(len(c) for c in lc.conflicts) <= S + 1
    rows = {i: _stationary_row((_states(ds.fragments1[i], enc), _states(ds.fragments2[i], enc)), ds.preferences[i],
                               S, A, by_state=True) for i in lc.pairs}
    _assert_irreducible(lc.conflicts, rows, S, -6.0, 6.0)
    eps = 1e-6 * H
    for c in lc.conflicts:
        assert max(float(values[int((fb.pairs == i).nonzero())]) for i in c) > -2 * eps
    t = sampled_label_threshold(1.0, len(ds))
    relaxed = feedback_from_imitation(ds, horizon=H, states=S, actions=A, observations=enc, stationary=True, t=t)
    assert float(relaxed.feasible_set(space).violation(theta)) == 0.0
    assert not label_conflicts(relaxed, space, temperature=1.0)


def _states(f, enc):
    """The fragment with its observation vectors replaced by their states (read by the encoding)."""
    return pc.TrajectoryWithRew(obs=enc.states(f.obs).numpy(), acts=f.acts, infos=None,
                                terminal=f.terminal, rews=f.rews)


def test_sampled_labels_of_frozen_lake_tie_in_cycles(frozen_lake, quiet):
    """FrozenLake's returns are mostly 0: imitation samples ties 50/50, and the same fragments come back with
    opposite labels.  These cycles are named; the judge's reward ties on them, so it is still feasible."""
    fl = frozen_lake
    pairs = random_fragments(fl.trajectories, 4, 100, 8, quiet)
    ds = pc.PreferenceDataset()
    gatherer = pc.SyntheticGatherer(temperature=0.2, sample=True, rng=np.random.default_rng(9), custom_logger=quiet)
    ds.push(pairs, gatherer(pairs).astype(np.float32))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", (DataWarning, SlaterWarning))
        fb = feedback_from_imitation(ds, horizon=fl.H, states=fl.S, actions=fl.A, trajectories=fl.trajectories)
    space = RewardSpace.tabular(fl.H, fl.S, fl.A)
    lc = label_conflicts(fb, space, temperature=0.2)
    assert len(lc.conflicts) >= 2
    theta = space.parameters_of(fl.reward)
    values = fb.feasible_set(space).values(theta)
    assert float(values.max()) <= 1e-9  # feasible: it ties on every conflict
    for c in lc.conflicts:
        assert all(abs(float(values[int((fb.pairs == i).nonzero())])) <= 1e-9 for i in c)


def test_the_threshold_is_exact_where_delta_rounds_to_one():
    """`beta log(m / delta - 1)` with `delta = 1 - confidence`: for one pair and `confidence = 1e-17`, `delta` rounds
    to 1 and `log(0)` raised "math domain error"; the closed form is `beta log(confidence / (1 - confidence))`."""
    import math

    from robrel_torch.training.sampled_labels import sampled_label_threshold

    assert sampled_label_threshold(2.0, 1, confidence=1e-17) == pytest.approx(2.0 * math.log(1e-17), rel=1e-15)
    assert sampled_label_threshold(1.0, 1, confidence=0.5) == 0.0
    for m, conf in ((1, 0.95), (7, 0.95), (1000, 0.999999)):  # against the formula where it is exact
        assert sampled_label_threshold(1.5, m, confidence=conf) == pytest.approx(
            1.5 * math.log(m / (1 - conf) - 1), rel=1e-12)
