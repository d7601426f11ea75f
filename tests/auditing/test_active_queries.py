"""Active query selection (auditing/active_queries.py): worst-case information gains against brute force (one exact
LP audit per candidate and answer), PDSM warm-started, the guarantee on the true answer, a seeded experiment."""

import math
import warnings

import pytest
import torch

from robrel_torch import (FeasibleSet, InfeasibleFeedbackError, InputDataError, PDSMConfig, PolicyComparison,
                          TrajectoryComparisons)
from robrel_torch.auditing.active_queries import _tiled_state, rank_queries, true_answers, with_answer
from robrel_torch.auditing.pipeline import audit_objective
from robrel_torch.solvers.lp import slater_slack
from robrel_torch.solvers.pdsm import pdsm_solve
from robrel_torch.testing import random_policy, random_problem, sample_trajectories


def _setup(seed=0, n=8, features=3, demonstrations=1):
    pr = random_problem(4, 2, 3, seed=seed, demonstrations=demonstrations, trajectory_comparisons=2,
                        policy_comparisons=1, features=features)
    g = torch.Generator().manual_seed(100 + seed)
    st, ac = sample_trajectories(pr.mdp, random_policy(4, 2, 3, generator=g), 2 * n, generator=g)
    pool = TrajectoryComparisons(st[:n], ac[:n], st[n:], ac[n:], torch.zeros(n, dtype=torch.float64))
    return pr, pool


def _brute_gains(fs, c, pool, n):
    """I_F - max over possible answers of I_{F + answer}, each by its own exact LP audit (NaN: no answer possible)."""
    I_F = float(audit_objective(fs, c, method="lp").uninformativeness)
    out = []
    for j in range(n):
        worst = -math.inf
        for first in (True, False):
            f2 = with_answer(fs, pool, j, first)
            if slater_slack(f2).xi < -1e-9:
                continue  # this answer is ruled out by F
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                worst = max(worst, float(audit_objective(f2, c, method="lp", feasibility="skip").uninformativeness))
        out.append(I_F - worst if worst > -math.inf else math.nan)
    return torch.tensor(out, dtype=torch.float64), I_F


@pytest.mark.parametrize("features", [None, 3])
def test_trajectory_gains_match_brute_force(features):
    pr, pool = _setup(features=features)
    fs = pr.feasible_set
    rank = rank_queries(fs, pr.c, pool, method="lp")
    brute, I_F = _brute_gains(fs, pr.c, pool, 8)
    assert float(rank.uninformativeness) == pytest.approx(I_F, abs=1e-9)
    assert torch.allclose(rank.gains, brute, atol=1e-8)
    assert bool((rank.gains >= -1e-9).all())  # IG >= 0: more feedback never widens
    g, best = rank.gains[rank.order], rank.best_gains[rank.order]
    assert bool((g[:-1] >= g[1:] - 1e-9).all())  # by decreasing worst-case gain ...
    ties = (g[:-1] - g[1:]).abs() <= 1e-10
    assert bool((best[:-1][ties] >= best[1:][ties]).all())  # ... ties by decreasing best-case gain
    assert bool((rank.best_gains >= rank.gains - 1e-12).all())
    assert rank.answer_possible.any(-1).all()  # hard answers: at least one of the two is always possible
    assert rank.solved <= 16


def test_policy_gains_match_brute_force_and_ruled_out_answers_are_skipped():
    pr, _ = _setup(seed=3, features=None)
    mdp = pr.mdp
    g = torch.Generator().manual_seed(7)
    occ = [mdp.occupancy(random_policy(4, 2, 3, generator=g)) for _ in range(6)]
    # F also says J^a - J^b >= 0.05 (a margin): asking (a, b) again can only be answered "a > b"
    fs = pr.feasible_set.with_feedback(policy_comparisons=[PolicyComparison(occ[0], occ[1], -0.05)])
    pool = [PolicyComparison(occ[i], occ[i + 3], 0.0) for i in range(3)]
    pool += [PolicyComparison(occ[0], occ[1], 0.0), PolicyComparison(occ[2], occ[2], 0.0)]
    rank = rank_queries(fs, pr.c, pool, method="lp")
    brute, _ = _brute_gains(fs, pr.c, pool, 5)
    assert torch.allclose(rank.gains, brute, atol=1e-8)
    assert rank.answer_possible[3].tolist() == [True, False] and bool(rank.answer_implied[3, 0])
    assert float(rank.gains[3]) == pytest.approx(0.0, abs=1e-12)
    # a policy compared with itself: <q, r> = 0, both answers implied, nothing learnt
    assert bool(rank.answer_implied[4].all()) and float(rank.gains[4]) == 0.0
    assert rank.solved <= 6


def test_answers_already_given_are_implied_and_margins_can_rule_out_both():
    pr, pool = _setup(seed=5)
    fs = pr.feasible_set
    truth = true_answers(fs.space, pool, pr.theta_star)
    asked = with_answer(fs, pool, 2, bool(truth[2]))
    assert asked.labels[-2 if fs.n_policy_comparisons else -1].startswith("candidate 2: ")
    rank = rank_queries(asked, pr.c, pool, method="lp")
    col = 0 if bool(truth[2]) else 1
    assert bool(rank.answer_implied[2, col]) and float(rank.gains[2]) == pytest.approx(0.0, abs=1e-12)
    # a margin larger than any return difference (returns lie in [0, H]): neither answer is possible
    far = TrajectoryComparisons(pool.preferred_states[:2], pool.preferred_actions[:2], pool.rejected_states[:2],
                                pool.rejected_actions[:2], torch.full((2,), -10.0, dtype=torch.float64))
    r2 = rank_queries(fs, pr.c, far, method="lp")
    assert not bool(r2.answer_possible.any()) and bool(torch.isnan(r2.gains).all()) and r2.solved == 0


def test_when_every_worst_case_gain_is_zero_the_best_case_breaks_the_tie():
    """Here each candidate has an answer that teaches nothing (worst-case gain 0 for all): the ranking still puts
    first a query whose other answer would shrink the uninformativeness, not an arbitrary one."""
    pr = random_problem(5, 3, 4, seed=2, demonstrations=1, trajectory_comparisons=2, policy_comparisons=0, features=4)
    g = torch.Generator().manual_seed(1002)
    st, ac = sample_trajectories(pr.mdp, random_policy(5, 3, 4, generator=g), 60, generator=g)
    pool = TrajectoryComparisons(st[:30], ac[:30], st[30:], ac[30:], torch.zeros(30, dtype=torch.float64))
    rank = rank_queries(pr.feasible_set, pr.c, pool, method="lp")
    assert float(rank.gains.abs().max()) <= 1e-9
    top = int(rank.order[0])
    assert float(rank.best_gains[top]) == pytest.approx(float(rank.best_gains.max()), abs=1e-12)
    assert float(rank.best_gains[top]) > 0.5 * float(rank.uninformativeness)


def test_the_worst_case_gain_is_guaranteed_whatever_the_answer():
    """For each candidate, answered truthfully (theta* lies in F): I_{F + answer} <= I_F - IG."""
    pr, pool = _setup(seed=8)
    fs = pr.feasible_set
    rank = rank_queries(fs, pr.c, pool, method="lp")
    truth = true_answers(fs.space, pool, pr.theta_star)
    for j in range(8):
        after = float(audit_objective(with_answer(fs, pool, j, bool(truth[j])), pr.c, method="lp",
                                      feasibility="skip").uninformativeness)
        assert after <= float(rank.uninformativeness - rank.gains[j]) + 1e-8


def test_pdsm_warm_started_gains_agree_with_the_lp():
    pr, pool = _setup(seed=1)
    fs = pr.feasible_set
    lp = rank_queries(fs, pr.c, pool, method="lp")
    cfg = PDSMConfig(warn=False)
    (lo, hi), state = pdsm_solve(fs, pr.c, cfg)
    warm = rank_queries(fs, pr.c, pool, method="pdsm", config=cfg, current=(lo, hi), state=state, warm_start=True)
    cold = rank_queries(fs, pr.c, pool, method="pdsm", config=cfg)
    for r in (warm, cold):  # each bound to tol * H = 6e-3: a gain to about twice that
        assert torch.allclose(r.gains, lp.gains, atol=1.5e-2)
        assert float(lp.gains[r.order[0]]) >= float(lp.gains.max()) - 1.5e-2
    tiled = _tiled_state(state, 3)
    assert tiled.theta.shape == (6, fs.space.dim)
    assert torch.equal(tiled.theta[:3], state.theta[0].expand(3, -1))  # problem p * B + b: sense p, copy b
    assert torch.equal(tiled.theta[3:], state.theta[1].expand(3, -1))
    assert torch.equal(tiled.cuts[4], state.cuts[1])


def test_asking_the_top_ranked_queries_shrinks_the_uninformativeness_faster_than_random_ones():
    """The seeded experiment of docs/active-queries.md, small: 12 candidates, 4 answers, the exact LP."""
    pr = random_problem(5, 3, 4, seed=0, demonstrations=0, trajectory_comparisons=2, policy_comparisons=0, features=4)
    fs, c = pr.feasible_set, pr.c
    g = torch.Generator().manual_seed(100)
    st, ac = sample_trajectories(pr.mdp, random_policy(5, 3, 4, generator=g), 24, generator=g)
    pool = TrajectoryComparisons(st[:12], ac[:12], st[12:], ac[12:], torch.zeros(12, dtype=torch.float64))
    truth = true_answers(fs.space, pool, pr.theta_star)

    def unin(f):
        return float(audit_objective(f, c, method="lp", feasibility="skip").uninformativeness)

    active, F = [unin(fs)], fs
    for _ in range(4):
        j = int(rank_queries(F, c, pool, method="lp").top(1)[0])
        F = with_answer(F, pool, j, bool(truth[j]))
        active.append(unin(F))
    randoms = []
    for seed in range(3):
        perm, F, curve = torch.randperm(12, generator=torch.Generator().manual_seed(seed)), fs, [unin(fs)]
        for j in perm[:4].tolist():
            F = with_answer(F, pool, j, bool(truth[j]))
            curve.append(unin(F))
        randoms.append(curve)
    mean = torch.tensor(randoms).mean(0)
    assert all(b <= a + 1e-9 for a, b in zip(active, active[1:]))  # more answers never widen
    assert all(a <= float(r) + 1e-9 for a, r in zip(active, mean))  # at or below the random mean at every step
    assert active[-1] < 0.7 * float(mean[-1])  # and clearly below after 4 answers (0.0218 vs 0.0354 here)


def test_bad_inputs_are_clear_errors():
    pr, pool = _setup()
    fs = pr.feasible_set
    with pytest.raises(InputDataError, match="single feasible set"):
        rank_queries(FeasibleSet.stack([fs, fs]), pr.c, pool)
    with pytest.raises(InputDataError, match="no candidate query"):
        rank_queries(fs, pr.c, [])
    with pytest.raises(InputDataError, match="candidate 0 is a str"):
        rank_queries(fs, pr.c, ["w1"])
    empty = fs.with_thresholds(torch.full((fs.n_constraints,), -10.0, dtype=torch.float64))
    with pytest.raises(InfeasibleFeedbackError):
        rank_queries(empty, pr.c, pool, method="lp")
    with pytest.raises(InputDataError, match="out of range"):
        with_answer(fs, pool, 8, True)


def test_worst_case_gains_within_a_tolerance_step_tie_and_the_best_case_breaks_it():
    """The order's rule written out on gains that differ by rounding only (1e-12, below the tie step 1e-9): those
    tie and go by decreasing best-case gain, then index; a gain larger by a clear margin goes first; NaN last."""
    from robrel_torch.auditing.active_queries import _order

    gains = torch.tensor([0.5, 0.5 + 1e-12, math.nan, 0.7, 0.5 - 1e-12], dtype=torch.float64)
    best = torch.tensor([0.1, 0.05, 1.0, 0.0, 0.2], dtype=torch.float64)
    assert _order(gains, best, 1e-9).tolist() == [3, 4, 0, 1, 2]
