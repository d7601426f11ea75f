"""imitation-style preference data and reward modules (duck-typed stand-ins; the real library when installed)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from robrel_torch import FeasibleSet, InputDataError, RewardSpace, SlaterWarning
from robrel_torch.solvers.lp import lp_bounds
from robrel_torch.training.interop import (
    comparisons_from_imitation,
    reward_from_imitation_net,
    reward_from_module,
)


def frag(states, actions):
    return SimpleNamespace(obs=np.array(list(states) + [0]), acts=np.array(actions))


def test_hard_labels_are_rows_and_soft_labels_are_btl_bands():
    pairs = [(frag([0, 1, 2], [1, 0, 1]), frag([2, 2, 2], [0, 0, 0])),
             (frag([1, 1, 1], [1, 1, 1]), frag([0, 0, 0], [0, 1, 0])),
             (frag([1, 1, 1], [1, 1, 1]), frag([0, 0, 0], [0, 1, 0])),
             (frag([0, 1, 2], [1, 0, 1]), frag([0, 0, 0], [0, 1, 0]))]
    tc = comparisons_from_imitation(pairs, [1.0, 0.0, 0.8, 1 - 1e-13], horizon=3, states=3, actions=2, t=0.1,
                                    temperature=2.0, tolerance=0.05)
    assert len(tc) == 5  # hard, hard, the soft label's two rows, hard (within the cut-off of 1)
    assert tc.preferred_states[0].tolist() == [0, 1, 2] and tc.rejected_states[0].tolist() == [2, 2, 2]
    assert tc.preferred_states[1].tolist() == [0, 0, 0]  # preference 0: the second fragment wins
    c = 2.0 * math.log(0.8 / 0.2)
    assert tc.t.tolist() == pytest.approx([0.1, 0.1, 0.05 - c, 0.05 + c, 0.1])
    assert tc.preferred_states[2].tolist() == [1, 1, 1] and tc.preferred_states[3].tolist() == [0, 0, 0]
    # a tie is an equality G1 = G2 (two rows with t = 0), with a Slater warning
    with pytest.warns(SlaterWarning, match="1 BTL comparison"):
        tie = comparisons_from_imitation(pairs[:1], [0.5], horizon=3, states=3, actions=2)
    assert tie.t.tolist() == [0.0, 0.0] and tie.preferred_states[1].tolist() == [2, 2, 2]
    ds = SimpleNamespace(fragments1=[p[0] for p in pairs[:2]], fragments2=[p[1] for p in pairs[:2]],
                         preferences=np.array([1.0, 1e-13]))
    assert len(comparisons_from_imitation(ds, horizon=3, states=3, actions=2)) == 2


def test_fragments_shorter_than_the_horizon_are_segments():
    pairs = [(frag([0, 1], [1, 0]), frag([2, 2], [0, 1])), (frag([1], [1]), frag([0], [0]))]
    tc = comparisons_from_imitation(pairs, [1.0, 0.0], horizon=4, states=3, actions=2, starts=[(0, 2), (3, 1)])
    assert tc.is_segments and tc.preferred_start.tolist() == [0, 1] and tc.rejected_start.tolist() == [2, 3]
    assert tc.length.tolist() == [2, 1]
    stat = comparisons_from_imitation(pairs, [1.0, 0.0], horizon=4, states=3, actions=2, stationary=True)
    assert stat.preferred_start.tolist() == [0, 0]
    fs = FeasibleSet(RewardSpace.tabular(4, 3, 2), (), tc)
    r = torch.arange(24, dtype=torch.float64)
    # row 1: G(fragment 2 at steps 2..3) - G(fragment 1 at steps 0..1), flat index h * 6 + s * 2 + a
    assert float(fs.values(r)[0]) == (12 + 4 + 18 + 5) - (0 + 1 + 6 + 2 + 0)


def test_fragment_errors():
    with pytest.raises(InputDataError, match=r"shorter than H=3, and stage-indexed rewards need each fragment's start"):
        comparisons_from_imitation([(frag([0, 1], [0, 0]), frag([0, 1], [0, 0]))], [1.0], horizon=3, states=3, actions=2)
    with pytest.raises(InputDataError, match="out of range"):
        comparisons_from_imitation([(frag([0, 5, 1], [0, 0, 0]), frag([0, 1, 1], [0, 0, 0]))], [1.0], horizon=3,
                                   states=3, actions=2)
    with pytest.raises(InputDataError, match="pair 0: fragments of 2 and 1 actions"):
        comparisons_from_imitation([(frag([0, 1], [0, 0]), frag([0], [0]))], [1.0], horizon=3, states=3, actions=2,
                                   stationary=True)
    with pytest.raises(InputDataError, match=r"pair 0 fragment 2: start step 2 with 2 actions does not fit"):
        comparisons_from_imitation([(frag([0, 1], [0, 0]), frag([0, 1], [0, 0]))], [1.0], horizon=3, states=3,
                                   actions=2, starts=[(0, 2)])
    with pytest.raises(InputDataError, match="not a probability"):
        comparisons_from_imitation([(frag([0], [0]), frag([0], [0]))], [1.2], horizon=1, states=3, actions=2)
    with pytest.raises(InputDataError, match="tolerance must be a finite number >= 0"):
        comparisons_from_imitation([(frag([0], [0]), frag([0], [0]))], [0.3], horizon=1, states=3, actions=2,
                                   tolerance=-1.0)


def test_reward_modules_are_tabulated():
    table = reward_from_module(lambda h, s, a: h * 100 + s * 10 + a, 2, 3, 2)
    assert table.shape == (2, 3, 2) and float(table[1, 2, 1]) == 121.0
    net = lambda s, a, ns, done: (s * torch.arange(3.0)).sum(-1) + a[:, 1]
    t2 = reward_from_imitation_net(net, 2, 3, 2)
    assert float(t2[0, 2, 1]) == 3.0 and torch.equal(t2[0], t2[1])


def test_with_the_real_imitation_types():
    types = pytest.importorskip("imitation.data.types", reason="the optional 'imitation' extra is not installed")
    t1 = types.TrajectoryWithRew(obs=np.array([0, 1, 2, 0]), acts=np.array([1, 0, 1]), infos=None, terminal=True,
                                 rews=np.zeros(3, dtype=np.float32))
    t2 = types.TrajectoryWithRew(obs=np.array([2, 2, 2, 0]), acts=np.array([0, 0, 0]), infos=None, terminal=True,
                                 rews=np.zeros(3, dtype=np.float32))
    tc = comparisons_from_imitation([(t1, t2)], [1.0], horizon=3, states=3, actions=2)
    assert tc.preferred_states[0].tolist() == [0, 1, 2]


def test_soft_labels_of_the_real_imitation_pipeline_hold_for_the_target_reward():
    """Fragments from imitation's RandomFragmenter, labelled by its SyntheticGatherer (sample=False: BTL
    probabilities of the target reward's returns, float32) and stored in a PreferenceDataset, become bands that
    contain the target reward; the exact LP's bounds then contain its value, and are tighter than the hard rows'."""
    pc = pytest.importorskip("imitation.algorithms.preference_comparisons",
                             reason="the optional 'imitation' extra is not installed")
    types = pytest.importorskip("imitation.data.types")
    from robrel_torch.model.rewards import stationary_features
    from robrel_torch.testing import random_mdp, random_policy, sample_trajectories

    H, S, A, beta = 6, 4, 2, 0.5
    g = torch.Generator().manual_seed(0)
    space = RewardSpace.linear(stationary_features(torch.eye(S * A, dtype=torch.float64).reshape(S, A, -1), H))
    # a stationary reward: fragments need no start step
    theta = torch.rand(space.dim, generator=g, dtype=torch.float64)
    r = space.reward(theta)
    mdp = random_mdp(S, A, H, generator=g)
    st, ac = sample_trajectories(mdp, random_policy(S, A, H, generator=g), 10, generator=g)
    trajs = [types.TrajectoryWithRew(obs=np.append(st[i].numpy(), 0), acts=ac[i].numpy(), infos=None, terminal=True,
                                     rews=r[torch.arange(H), st[i], ac[i]].numpy().astype(np.float32))
             for i in range(10)]
    pairs = pc.RandomFragmenter(rng=np.random.default_rng(0), warning_threshold=0)(trajs, 3, 12)
    ds = pc.PreferenceDataset()
    ds.push(pairs, pc.SyntheticGatherer(temperature=beta, sample=False)(pairs))
    assert ds.preferences.dtype == np.float64 and 0 < ds.preferences.min() and ds.preferences.max() < 1
    tc = comparisons_from_imitation(ds, horizon=H, states=S, actions=A, temperature=beta, stationary=True,
                                    tolerance=1e-4 * beta)  # absorbs the float32 labels
    assert len(tc) == 24 and tc.is_segments and tc.length.tolist() == [3] * 24
    fs = FeasibleSet(space, (), tc)
    assert float(fs.violation(theta)) == 0.0
    d1, d2 = (mdp.occupancy(random_policy(S, A, H, generator=g)) for _ in range(2))
    x = float(((d1 - d2) * r).sum())
    lo, hi = lp_bounds(fs, d1 - d2)
    assert float(lo.value) <= x + 1e-9 and x <= float(hi.value) + 1e-9
    hard = comparisons_from_imitation(ds, np.round(ds.preferences), horizon=H, states=S, actions=A, stationary=True)
    lo_h, hi_h = lp_bounds(FeasibleSet(space, (), hard), d1 - d2)
    assert float(hi.value - lo.value) < float(hi_h.value - lo_h.value)


def test_the_hard_label_cut_off_is_symmetric_and_ties_take_a_tolerance():
    """q within HARD_LABEL_CUTOFF of 1 or of 0 is hard on either side (the mirror of a kept label is kept); just
    outside it, on either side, a BTL band; 0.5 is a tie: G1 = G2, or |G1 - G2| <= tolerance (reference: the two
    rows' thresholds written out, and their values G(rej) - G(pref) under a reward summed by hand)."""
    from robrel_torch.model.btl import btl_offset
    from robrel_torch.training.imitation_data import (
        HARD_LABEL_CUTOFF,
        feedback_from_imitation,
        label_kinds,
    )

    eps = HARD_LABEL_CUTOFF
    q = np.array([1.0, 0.0, 1 - eps, eps, 1.9e-22, 1 - 2 * eps, 2 * eps, 0.5])
    assert label_kinds(q, 1.0).tolist() == [0, 1, 0, 1, 1, 3, 3, 2]
    assert label_kinds(1 - q, 1.0).tolist() == [1, 0, 1, 0, 0, 3, 3, 2]  # the mirror labels: the mirror kinds
    pair = (frag([0, 1], [1, 0]), frag([2, 2], [0, 1]))
    fb = feedback_from_imitation([pair] * 4, [1 - eps, eps, 1 - 2 * eps, 2 * eps], horizon=2, states=3, actions=2,
                                 tolerance=0.1)
    assert fb.hard.tolist() == [True, True, False, False, False, False]
    assert (fb.summary.hard, fb.summary.soft, fb.summary.ties) == (2, 2, 0)
    # logit(1 - 2e-12) ~ 26.9 and logit(2e-12) ~ -26.9: bands far out, not hard rows (the two differ by 2e-5, as
    # 1 - 2e-12 is no float64 number)
    up, down = float(btl_offset(1 - 2 * eps)), float(btl_offset(2 * eps))
    assert up == pytest.approx(-down, abs=1e-4) and up > 26
    assert fb.comparisons.t[2:].tolist() == pytest.approx([0.1 - up, 0.1 + up, 0.1 - down, 0.1 + down], rel=1e-12)
    r = torch.arange(12, dtype=torch.float64)  # flat index h * 6 + s * 2 + a
    g1, g2 = (0 * 6 + 0 * 2 + 1) + (6 + 1 * 2 + 0), (0 + 2 * 2 + 0) + (6 + 2 * 2 + 1)
    space = RewardSpace.tabular(2, 3, 2, lower=0.0, upper=11.0)
    values = fb.feasible_set(space).values(r)
    assert values[:2].tolist() == [g2 - g1, g1 - g2]  # 1 - eps prefers fragment 1, eps fragment 2
    with pytest.warns(SlaterWarning, match="1 BTL comparison"):
        tie0 = feedback_from_imitation([pair], [0.5], horizon=2, states=3, actions=2)
    tie = feedback_from_imitation([pair], [0.5], horizon=2, states=3, actions=2, tolerance=0.25)
    assert tie0.comparisons.t.tolist() == [0.0, 0.0] and tie.comparisons.t.tolist() == [0.25, 0.25]
    assert sorted(tie.feasible_set(space).values(r).tolist()) == sorted([g2 - g1 - 0.25, g1 - g2 - 0.25])
    assert tie.labels == ("pair 0 (BTL lower)", "pair 0 (BTL upper)") and not bool(tie.hard.any())
