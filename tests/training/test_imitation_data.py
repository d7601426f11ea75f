"""imitation's preference data read as it really comes: labels, fragments, start steps, terminal flags, short episodes.

Everything here runs the real library (rollouts, RandomFragmenter, SyntheticGatherer, PreferenceDataset) on
FrozenLake and seals Random-v0.  References, all independent of the reader: the fragments' own ``rews`` (the
judge's returns), imitation's RandomFragmenter replayed from its seed (start steps, source episodes), FrozenLake's
map (which cells end an episode), plain Python sums over the fragments' steps (row values), and the exact LP.
"""

import warnings

import numpy as np
import pytest
import torch

from robrel_torch import InputDataError, RewardSpace, SlaterWarning
from robrel_torch.errors import DataWarning
from robrel_torch.model.rewards import stationary_features
from robrel_torch.solvers.lp import lp_bounds
from robrel_torch.training.imitation_data import (
    HARD_LABEL_CUTOFF,
    feedback_from_imitation,
    fragment_starts,
)
from robrel_torch.training.interop import comparisons_from_imitation
from robrel_torch.training.observations import ObservationEncoding

from conftest import random_fragments

pc = pytest.importorskip("imitation.algorithms.preference_comparisons",
                         reason="the optional 'imitation' extra is not installed")


def _dataset(pairs, gatherer):
    ds = pc.PreferenceDataset()
    ds.push(pairs, gatherer(pairs).astype(np.float32))
    return ds


def _returns(ds):
    return (np.array([f.rews.astype(np.float64).sum() for f in ds.fragments1]),
            np.array([f.rews.astype(np.float64).sum() for f in ds.fragments2]))


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", (SlaterWarning, DataWarning))
        return fn(*args, **kwargs)


def _quiet_data(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        return fn(*args, **kwargs)


def test_ties_are_equalities_that_shrink_the_interval_and_keep_the_true_reward(frozen_lake, quiet):
    """SyntheticGatherer(temperature=0) labels equal returns 0.5: each is the two-sided G1 = G2 (not dropped); the
    true reward satisfies every row, and the exact bounds with the ties lie inside those without them."""
    fl = frozen_lake
    pairs = random_fragments(fl.trajectories, 4, 120, 3, quiet)
    ds = _dataset(pairs, pc.SyntheticGatherer(temperature=0, sample=False, custom_logger=quiet))
    g1, g2 = _returns(ds)
    with pytest.warns(SlaterWarning, match=f"{int((g1 == g2).sum())} BTL comparison"):
        fb = _quiet_data(feedback_from_imitation, ds, horizon=fl.H, states=fl.S, actions=fl.A, temperature=0,
                         trajectories=fl.trajectories)
    s = fb.summary
    assert (s.ties, s.hard, s.soft) == (int((g1 == g2).sum()), int((g1 != g2).sum()), 0) and 0 < s.hard < s.ties
    assert len(fb) == 2 * s.ties + s.hard and not bool(fb.hard[fb.pairs == int(np.flatnonzero(g1 == g2)[0])].any())
    space = RewardSpace.tabular(fl.H, fl.S, fl.A)
    fs = fb.feasible_set(space)
    assert float(fs.violation(space.parameters_of(fl.reward))) == 0.0
    c = fl.mdp.occupancy(fl.policy) - fl.mdp.occupancy(torch.full((fl.H, fl.S, fl.A), 0.25, dtype=torch.float64))
    x = float((c * fl.reward).sum())
    lo, hi = (float(b.value) for b in lp_bounds(fs, c))
    lo_h, hi_h = (float(b.value) for b in lp_bounds(fs.select(fb.hard), c))
    assert lo_h - 1e-9 <= lo <= x + 1e-9 and x <= hi + 1e-9 <= hi_h + 2e-9
    assert hi - lo < 0.9 * (hi_h - lo_h)


def test_a_tiny_temperature_gives_hard_labels_on_both_sides(frozen_lake, quiet):
    """temperature 1e-3: imitation's labels are 1.0 or ~2e-22 (its clipping) for unequal returns: both are hard
    (the cut-off is symmetric), each row prefers the fragment of the larger return; equal returns are 0.5."""
    fl = frozen_lake
    pairs = random_fragments(fl.trajectories, 4, 150, 5, quiet)
    ds = _dataset(pairs, pc.SyntheticGatherer(temperature=1e-3, sample=False, custom_logger=quiet))
    g1, g2 = _returns(ds)
    q = ds.preferences
    assert (q[g1 < g2] <= HARD_LABEL_CUTOFF).all() and (q[g1 < g2] > 0).all() and (q[g1 > g2] == 1).all()
    fb = _quiet(feedback_from_imitation, ds, horizon=fl.H, states=fl.S, actions=fl.A, temperature=1e-3,
                trajectories=fl.trajectories)
    assert fb.summary.hard == int((g1 != g2).sum()) and fb.summary.ties == int((g1 == g2).sum())
    fs = fb.feasible_set(RewardSpace.tabular(fl.H, fl.S, fl.A))
    values = fs.values(fl.reward.reshape(-1))  # G(rejected) - G(preferred) under the true reward
    gap = np.where(g1 > g2, g2 - g1, g1 - g2)
    hard_pairs = fb.pairs[fb.hard].numpy()
    np.testing.assert_allclose(values[fb.hard].numpy(), gap[hard_pairs], atol=1e-12)
    assert bool((values[fb.hard] < 0).all())
    with pytest.raises(InputDataError, match=r"pair 0: label 0\.3 with temperature 0"):
        feedback_from_imitation([pairs[0]], [0.3], horizon=fl.H, states=fl.S, actions=fl.A,
                                temperature=0, trajectories=fl.trajectories)


def test_start_steps_are_recovered_from_the_trajectories(frozen_lake, fragmenter_draws, quiet):
    """RandomFragmenter's fragments are slices of the episodes: their start steps come back exactly (compared with
    the fragmenter's own draws, replayed), and each row's value is the return difference at those steps."""
    fl = frozen_lake
    pairs = random_fragments(fl.trajectories, 3, 60, 7, quiet)
    ref = fragmenter_draws(fl.trajectories, 3, 60, seed=7)
    frags = [f for p in pairs for f in p]
    np.testing.assert_array_equal(fragment_starts(frags, fl.trajectories), ref)
    ds = _dataset(pairs, pc.SyntheticGatherer(temperature=1.0, sample=False, custom_logger=quiet))
    fb = _quiet(feedback_from_imitation, ds, horizon=fl.H, states=fl.S, actions=fl.A, temperature=1.0,
                trajectories=fl.trajectories)
    assert fb.summary.placement == "trajectories" and fb.comparisons.is_segments
    r = torch.rand(fl.H, fl.S, fl.A, generator=torch.Generator().manual_seed(0), dtype=torch.float64)

    def ret(k):  # the return of fragment k at its replayed steps, from its episode's own states and actions
        e, h = ref[k]
        tr = fl.trajectories[e]
        return sum(float(r[h + j, int(tr.obs[h + j]), int(tr.acts[h + j])]) for j in range(3))

    fs = fb.feasible_set(RewardSpace.tabular(fl.H, fl.S, fl.A))
    values, t = fs.values(r.reshape(-1)), fs.tensors.thresholds()
    for row in range(0, len(fb), 7):  # every 7th row: G(rejected) - G(preferred) - t
        i, lab = int(fb.pairs[row]), fb.labels[row]
        d = ret(2 * i + 1) - ret(2 * i) if "upper" in lab else ret(2 * i) - ret(2 * i + 1)
        assert float(values[row] + t[row]) == pytest.approx(-d, abs=1e-12)
    # copies are found by their content, unless the content occurs at different steps (then: an error naming it)
    copies = [pc.TrajectoryWithRew(obs=f.obs.copy(), acts=f.acts.copy(), infos=None, terminal=f.terminal,
                                   rews=f.rews.copy()) for f in frags]
    with pytest.raises(InputDataError, match=r"pair \d+ fragment [12]\): found at start steps \[\d+, \d+.*ambiguous"):
        fragment_starts(copies, fl.trajectories)


def test_copied_fragments_of_unique_content_are_found(seals_random, fragmenter_draws, quiet):
    sr = seals_random
    pairs = random_fragments(sr.trajectories, 10, 20, 2, quiet)
    copies = [pc.TrajectoryWithRew(obs=f.obs.copy(), acts=f.acts.copy(), infos=None, terminal=f.terminal,
                                   rews=f.rews.copy()) for p in pairs for f in p]
    ref = fragmenter_draws(sr.trajectories, 10, 20, seed=2)
    np.testing.assert_array_equal(fragment_starts(copies, sr.trajectories)[:, 1], ref[:, 1])
    with pytest.raises(InputDataError, match="not found in the given trajectories"):
        fragment_starts(copies[:1], sr.trajectories[:0])


def test_short_episodes_and_terminal_flags_are_counted(frozen_lake, fragmenter_draws, quiet):
    """Episodes shorter than the fragments (RandomFragmenter drops them with a log line) are counted with a
    DataWarning; fragments that end their episode are counted, and those cut by the TimeLimit told apart (by
    FrozenLake's map: an episode that ends elsewhere than in a hole or the goal was truncated)."""
    fl = frozen_lake
    L, n = 4, 80
    pairs = random_fragments(fl.trajectories, L, n, 11, quiet)
    ds = _dataset(pairs, pc.SyntheticGatherer(temperature=1.0, sample=False, custom_logger=quiet))
    lens = np.array([len(t) for t in fl.trajectories])
    with pytest.warns(DataWarning, match=f"{int((lens < L).sum())} of {len(lens)} episodes are shorter than the "
                                         f"fragments \\({L} actions\\)"):
        fb = feedback_from_imitation(ds, horizon=fl.H, states=fl.S, actions=fl.A, trajectories=fl.trajectories,
                                     tolerance=1e-4)
    ref = fragmenter_draws(fl.trajectories, L, n, seed=11)
    ends = [(h + L == len(fl.trajectories[e])) for e, h in ref]
    cut = [end and int(fl.trajectories[e].obs[-1]) not in fl.terminal_cells for (e, _), end in zip(ref, ends)]
    s = fb.summary
    assert 0 < (lens < L).sum() and s.too_short == int((lens < L).sum())
    assert s.short_episodes == int((lens < fl.H).sum())
    assert s.episodes == 150 and s.terminal == sum(ends) and 0 < s.truncated == sum(cut) < s.terminal
    assert f"{s.terminal} fragments end their episode (terminal), {s.truncated} of them by a TimeLimit" in str(s)


def test_stationary_fragments_of_any_length_are_sums(seals_random):
    """With a stationary reward a pair of unequal lengths, or longer than H, is a linear row of (s, a) counts; its
    value is the difference of the plain sums.  A stage-indexed reward places them at their start steps."""
    sr = seals_random
    enc = ObservationEncoding.for_env(sr.env)
    t0, t1, t2 = sr.trajectories[:3]

    def cut(tr, h, T):
        return pc.TrajectoryWithRew(obs=tr.obs[h:h + T + 1], acts=tr.acts[h:h + T], infos=None, terminal=False,
                                    rews=tr.rews[h:h + T])

    pairs = [(t0, cut(t1, 3, 7)), (cut(t2, 0, 12), cut(t1, 5, 12)), (cut(t0, 2, 4), cut(t2, 9, 4))]
    H = 10  # shorter than the 20-step episodes
    fb = feedback_from_imitation(pairs, [1.0, 0.0, 1.0], horizon=H, states=sr.S, actions=sr.A, observations=enc,
                                 stationary=True)
    assert len(fb.comparisons) == 1 and fb.linear_t.shape == (2,) and fb.summary.unequal_pairs == 1
    g = torch.Generator().manual_seed(1)
    r_sa = torch.randn(sr.S, sr.A, generator=g, dtype=torch.float64)
    space = RewardSpace.linear(stationary_features(torch.eye(sr.S * sr.A, dtype=torch.float64)
                                                   .reshape(sr.S, sr.A, -1), H), lower=-5, upper=5)
    states = {id(f): enc.states(f.obs[:-1]).tolist() for p in pairs for f in p}

    def G(f):
        return sum(float(r_sa[s, int(a)]) for s, a in zip(states[id(f)], f.acts))

    values = fb.feasible_set(space).values(r_sa.reshape(-1))
    expect = {0: G(pairs[0][1]) - G(pairs[0][0]), 1: G(pairs[1][0]) - G(pairs[1][1]),
              2: G(pairs[2][1]) - G(pairs[2][0])}
    for row, i in enumerate(fb.pairs.tolist()):
        assert float(values[row]) == pytest.approx(expect[i], abs=1e-9)
    with pytest.raises(InputDataError, match="pair 0: fragments of 20 and 7 actions are no index row"):
        comparisons_from_imitation(pairs, [1.0, 0.0, 1.0], horizon=H, states=sr.S, actions=sr.A, observations=enc,
                                   stationary=True)
    # stage-indexed: the unequal pair at its start steps (H = 20)
    fb2 = feedback_from_imitation(pairs[:1], [1.0], horizon=20, states=sr.S, actions=sr.A, observations=enc,
                                  starts=[(0, 3)])
    r = torch.randn(20, sr.S, sr.A, generator=g, dtype=torch.float64)
    s0, s1 = states[id(t0)], states[id(pairs[0][1])]
    want = (sum(float(r[3 + j, s1[j], int(pairs[0][1].acts[j])]) for j in range(7))
            - sum(float(r[j, s0[j], int(t0.acts[j])]) for j in range(20)))
    assert float(fb2.feasible_set(RewardSpace.tabular(20, sr.S, sr.A)).values(r.reshape(-1))[0]) == pytest.approx(want)
    with pytest.raises(InputDataError, match=r"pair 0: fragments of 20 and 7 actions are shorter than H=20.*"
                                             r"trajectories="):
        feedback_from_imitation(pairs[:1], [1.0], horizon=20, states=sr.S, actions=sr.A, observations=enc)
