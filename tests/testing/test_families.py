"""The problem families of robrel_torch.testing.families: feasible, the advertised structure, and solved to
0.01 H by the default PDHG (and by ``method="auto"``) against the exact LP (scipy HiGHS)."""

import pytest
import torch

from robrel_torch.errors import InputDataError
from robrel_torch.model.mdp import backward_induction
from robrel_torch.model.sparse_dynamics import max_successors
from robrel_torch.solvers.lp import lp_bounds
from robrel_torch.solvers.pdhg import PDHGConfig, pdhg_bounds
from robrel_torch.solvers.table import solve_bounds
from robrel_torch.testing import FAMILIES, family_problem

#: Small enough for the whole file to run in well under a minute, large enough that 5 successors is sparse.
SIZE = dict(S=20, A=3, H=5)


@pytest.fixture(scope="module")
def problems():
    return {name: family_problem(name, **SIZE, seed=3) for name in FAMILIES}


def _expert_gaps(fs, r_star):
    """``J*(r*) - <d^E, r*>`` per demonstration ``(mD,)``."""
    sol = backward_induction(fs.demo_transitions, fs.demo_initial, r_star)
    return sol.value - (fs.demo_expert * r_star).sum((-3, -2, -1))


def test_at_least_six_families_and_bad_name():
    assert len(FAMILIES) >= 6
    with pytest.raises(InputDataError, match="family must be one of"):
        family_problem("nope", **SIZE)


@pytest.mark.parametrize("name", list(FAMILIES))
def test_family_is_feasible_seeded_and_sized(problems, name):
    pr, fam = problems[name], FAMILIES[name]
    fs = pr.feasible_set
    H = SIZE["H"]
    assert tuple(fs.space.shape) == (H, SIZE["S"], SIZE["A"])
    assert (fs.n_demonstrations, fs.n_trajectory_comparisons, fs.n_policy_comparisons) == \
        (fam.demonstrations, fam.trajectory_comparisons, fam.policy_comparisons)
    # theta_star satisfies every constraint, with a slack in [0, margin H] (each threshold is its value plus U[0, margin H])
    slack = -fs.values(pr.theta_star)
    assert float(slack.min()) >= -1e-9 and float(slack.max()) <= fam.margin * H + 1e-9
    again = family_problem(name, **SIZE, seed=3).feasible_set
    assert torch.equal(again.demo_transitions, fs.demo_transitions) and torch.equal(again.tc_t, fs.tc_t)
    other = family_problem(name, **SIZE, seed=4).feasible_set
    assert not torch.equal(other.tc_t, fs.tc_t)


@pytest.mark.parametrize("name", list(FAMILIES))
def test_family_structure(problems, name):
    pr, fam = problems[name], FAMILIES[name]
    fs, S = pr.feasible_set, SIZE["S"]
    P = fs.demo_transitions
    for p in (P, pr.mdp.transitions):
        assert max_successors(p) == (S if fam.successors is None else fam.successors)
        assert bool((p[..., 1:, :, :, :] == p[..., :1, :, :, :]).all()) == fam.stationary
    if fam.features is None:
        assert fs.space.is_tabular
    else:
        assert tuple(fs.space.features.shape) == (SIZE["H"], S, SIZE["A"], fam.features)
    r_star = fs.space.reward(pr.theta_star)
    gaps = _expert_gaps(fs, r_star)
    per_state = (fs.demo_expert > 0).sum(-1)  # actions with positive mass at each (d, h, s)
    if fam.expert == "optimal":
        assert float(gaps.abs().max()) <= 1e-9 and int(per_state.max()) <= 1
    elif fam.expert == "deterministic":
        assert int(per_state.max()) <= 1 and float(gaps.min()) > 0.1
    else:
        assert int(per_state.max()) == SIZE["A"]  # stochastic: every action in some visited state
        assert float(gaps.min()) > 0


def _comparison_regret(pr):
    """``J* - G`` averaged over the rejected trajectories of the trajectory comparisons (application MDP)."""
    fs = pr.feasible_set
    r = fs.space.reward(pr.theta_star)
    jstar = float(backward_induction(pr.mdp.transitions, pr.mdp.initial, r).value)
    return jstar - float(r.reshape(-1)[fs.tc_rejected.long()].sum(-1).mean())


def test_softmax_experts_and_near_optimal_comparisons_are_near_optimal(problems):
    """Softmax-optimal experts lose less than random ones; even the rejected rollouts of near-optimal
    comparisons lose less than half of what random rollouts lose."""
    soft, rand = problems["near_optimal"], problems["random_experts"]
    g_soft = _expert_gaps(soft.feasible_set, soft.feasible_set.space.reward(soft.theta_star))
    g_rand = _expert_gaps(rand.feasible_set, rand.feasible_set.space.reward(rand.theta_star))
    assert float(g_soft.max()) < float(g_rand.min())
    assert _comparison_regret(soft) < 0.5 * _comparison_regret(rand)


@pytest.mark.parametrize("name", list(FAMILIES))
def test_default_solvers_meet_the_target_on_every_family(problems, name):
    """The default PDHG and ``method="auto"``: both bounds within 0.01 H of the exact LP, dual bounds valid."""
    pr = problems[name]
    fs, c, H = pr.feasible_set, pr.c, SIZE["H"]
    m, M = (float(r.value) for r in lp_bounds(fs, c))
    for lo, hi in (pdhg_bounds(fs, c, PDHGConfig()), solve_bounds(fs, c)):
        assert abs(float(lo.value) - m) <= 0.01 * H and abs(float(hi.value) - M) <= 0.01 * H
        assert float(lo.dual_bound) <= m + 1e-9 and float(hi.dual_bound) >= M - 1e-9
        assert float(lo.max_violation) <= 0.01 * H and float(hi.max_violation) <= 0.01 * H
