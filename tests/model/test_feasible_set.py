"""Constraint tensors against direct, loop-based computations of each feedback's definition."""

import pytest
import torch

from robrel_torch import (
    Demonstration,
    FeasibleSet,
    InputDataError,
    PolicyComparison,
    RewardSpace,
    Trajectory,
    TrajectoryComparison,
    TrajectoryComparisons,
)
from robrel_torch.model.mdp import backward_induction
from robrel_torch.model.feedback import LinearFeedback
from robrel_torch.model.sparse_dynamics import SparseTransitions
from robrel_torch.testing import random_mdp, random_policy, random_problem


def direct_values(pr_fs, theta, demos, comparisons, policy_comparisons):
    r = pr_fs.space.reward(theta)
    out = []
    for d in demos:
        jstar = backward_induction(d.mdp.transitions, d.mdp.initial, r).value
        out.append(float(jstar - (d.expert_occupancy * r).sum() - d.t))
    for c in comparisons:
        G = lambda tr: sum(float(r[h, tr.states[h], tr.actions[h]]) for h in range(tr.horizon))
        out.append(G(c.rejected) - G(c.preferred) - c.t)
    for p in policy_comparisons:
        out.append(float(((p.rejected_occupancy - p.preferred_occupancy) * r).sum() - p.t))
    return torch.tensor(out, dtype=torch.float64)


def build(seed=0, features=None):
    g = torch.Generator().manual_seed(seed)
    H, S, A = 3, 4, 2
    space = RewardSpace.tabular(H, S, A) if features is None else RewardSpace.linear(
        torch.rand(H, S, A, features, generator=g, dtype=torch.float64))
    demos = []
    for _ in range(2):
        m = random_mdp(S, A, H, generator=g)
        demos.append(Demonstration(m, m.occupancy(random_policy(S, A, H, generator=g)), 0.3))
    comps = [TrajectoryComparison(Trajectory(torch.randint(S, (H,), generator=g), torch.randint(A, (H,), generator=g)),
                                  Trajectory(torch.randint(S, (H,), generator=g), torch.randint(A, (H,), generator=g)),
                                  t=float(torch.randn(1, generator=g))) for _ in range(4)]
    m = random_mdp(S, A, H, generator=g)
    pcs = [PolicyComparison(m.occupancy(random_policy(S, A, H, generator=g)),
                            m.occupancy(random_policy(S, A, H, generator=g)), -0.1) for _ in range(2)]
    return FeasibleSet(space, demos, comps, pcs), demos, comps, pcs, g


@pytest.mark.parametrize("features", [None, 3])
def test_values_match_definitions(features):
    fs, demos, comps, pcs, g = build(features=features)
    theta = torch.rand(5, fs.space.dim, generator=g, dtype=torch.float64)
    vals = fs.values(theta)
    assert vals.shape == (5, 8)
    for i in range(5):
        assert torch.allclose(vals[i], direct_values(fs, theta[i], demos, comps, pcs), atol=1e-12)
    assert fs.labels[0] == "demonstration 1" and fs.labels[2] == "trajectory comparison 1"


def test_values_are_differentiable_penalty():
    fs, *_ , g = build()
    theta = torch.rand(fs.space.dim, generator=g, dtype=torch.float64, requires_grad=True)
    penalty = torch.relu(fs.values(theta)).sum()
    penalty.backward()
    assert theta.grad is not None and torch.isfinite(theta.grad).all()
    # gradient of a single linear constraint is its coefficient vector (policy comparison 1)
    theta.grad = None
    fs.values(theta)[-2].backward()
    assert torch.allclose(theta.grad, fs.pc_coef[0].reshape(-1))


def test_stack_pads_and_matches_single_sets():
    p1 = random_problem(4, 2, 3, seed=1, trajectory_comparisons=3, policy_comparisons=1)
    fs1 = p1.feasible_set
    fs2 = fs1.with_feedback(trajectory_comparisons=TrajectoryComparisons(
        fs1.tc_preferred.new_zeros(2, 3), fs1.tc_preferred.new_zeros(2, 3),
        fs1.tc_preferred.new_ones(2, 3), fs1.tc_preferred.new_zeros(2, 3), torch.tensor([0.5, 0.1])))
    batch = FeasibleSet.stack([fs1, fs2])
    theta = torch.rand(2, fs1.space.dim, dtype=torch.float64)
    vals = batch.values(theta)
    v1, v2 = fs1.values(theta[0]), fs2.values(theta[1])
    labels1 = batch.constraint_labels(0)
    real1 = torch.tensor([lab is not None for lab in labels1])
    assert torch.allclose(vals[0][real1], v1)
    assert torch.all(vals[0][~real1] == 0)  # padding constraints are exactly 0 <= 0
    assert torch.allclose(vals[1][torch.tensor([lab is not None for lab in batch.constraint_labels(1)])], v2)
    assert torch.allclose(batch[1].values(theta[1]), v2)


def test_index_and_threshold_errors():
    space = RewardSpace.tabular(2, 3, 2)
    bad = TrajectoryComparison(Trajectory(torch.tensor([0, 3]), torch.tensor([0, 0])),
                               Trajectory(torch.tensor([0, 1]), torch.tensor([0, 0])))
    with pytest.raises(InputDataError, match="preferred state 3 at step 1 is out of range 0..2"):
        FeasibleSet(space, trajectory_comparisons=[bad])
    with pytest.raises(InputDataError, match="finite"):
        TrajectoryComparison(bad.preferred, bad.rejected, t=float("nan"))
    with pytest.raises(InputDataError, match="different lengths"):
        TrajectoryComparison(Trajectory(torch.tensor([0]), torch.tensor([0])), bad.rejected)
    with pytest.raises(InputDataError, match="integer"):
        Trajectory(torch.tensor([0.0, 1.0]), torch.tensor([0, 0]))
    with pytest.raises(InputDataError, match="expected H=2"):
        FeasibleSet(space, trajectory_comparisons=[TrajectoryComparison(
            Trajectory(torch.tensor([0, 0, 0]), torch.tensor([0, 0, 0])),
            Trajectory(torch.tensor([0, 0, 0]), torch.tensor([0, 0, 0])))])


def test_occupancy_errors():
    d = torch.full((2, 3, 2), 1 / 6, dtype=torch.float64)
    bad = d.clone(); bad[1, 0, 0] = 0.5
    with pytest.raises(InputDataError, match="stage h=1 sums to"):
        PolicyComparison(d, bad)
    with pytest.raises(InputDataError, match="expected shape"):
        PolicyComparison(d, d[:, :2])
    g = torch.Generator().manual_seed(0)
    m = random_mdp(3, 2, 2, generator=g)
    with pytest.raises(InputDataError, match="MDP has"):
        FeasibleSet(RewardSpace.tabular(2, 4, 2), [Demonstration(m, d, 0.0)])


def test_contains_and_violation():
    pr = random_problem(5, 3, 4, seed=3)
    fs = pr.feasible_set
    assert bool(fs.contains(pr.theta_star))
    assert float(fs.violation(pr.theta_star)) == 0.0
    # pushing a preferred trajectory's reward to 0 and the rejected one's up violates it
    far = torch.full_like(pr.theta_star, 5.0)
    assert not bool(fs.contains(far))


def test_chunked_return_differences_match_dense_and_gradcheck(monkeypatch):
    import robrel_torch.model.feasible_set as feasible_mod

    monkeypatch.setattr(feasible_mod, "RETURN_CHUNK", 3)  # several chunks, one partial
    g = torch.Generator().manual_seed(9)
    H, S, A, m = 4, 3, 2, 8
    space = RewardSpace.tabular(H, S, A)
    tc = TrajectoryComparisons(torch.randint(S, (m, H), generator=g), torch.randint(A, (m, H), generator=g),
                               torch.randint(S, (m, H), generator=g), torch.randint(A, (m, H), generator=g),
                               torch.randn(m, generator=g, dtype=torch.float64))
    fs = FeasibleSet(space, trajectory_comparisons=tc)
    theta = torch.rand(2, space.dim, generator=g, dtype=torch.float64, requires_grad=True)
    r = space.reward(theta)
    h = torch.arange(H)
    dense = (r[:, h, tc.rejected_states, tc.rejected_actions].sum(-1)
             - r[:, h, tc.preferred_states, tc.preferred_actions].sum(-1) - tc.t)
    assert torch.allclose(fs.values(theta), dense, atol=1e-12)
    assert torch.autograd.gradcheck(lambda th: fs.values(th), (theta,), eps=1e-6, atol=1e-8)


# ---------------------------------------------------------------------------------------- linear feedback
def _linear_set(features, seed=0, m=5):
    fs, demos, comps, pcs, g = build(seed, features)
    k = fs.space.dim
    coef = torch.randn(m, k, generator=g, dtype=torch.float64)
    t = torch.randn(m, generator=g, dtype=torch.float64)
    lf = LinearFeedback(coef, t)
    return FeasibleSet(fs.space, demos, comps, pcs, linear_feedback=lf), (demos, comps, pcs), coef, t, g


@pytest.mark.parametrize("features", [None, 3])
def test_linear_feedback_values_match_a_loop_over_its_definition(features):
    fs, (demos, comps, pcs), coef, t, g = _linear_set(features)
    k, m = fs.space.dim, coef.shape[0]
    theta = torch.rand(4, k, generator=g, dtype=torch.float64)
    vals = fs.values(theta)
    assert vals.shape == (4, 8 + m) and fs.n_linear_feedback == m
    for e in range(4):
        loop = [sum(float(coef[i, j]) * float(theta[e, j]) for j in range(k)) - float(t[i]) for i in range(m)]
        ref = torch.cat([direct_values(fs, theta[e], demos, comps, pcs), torch.tensor(loop, dtype=torch.float64)])
        torch.testing.assert_close(vals[e], ref, rtol=0, atol=1e-12)
    assert fs.labels[-m:] == tuple(f"linear feedback {i + 1}" for i in range(m))
    # linear rows: J w = g w, gradient norms ||g_i||, the theta-space rows are g itself
    w = torch.randn(4, k, generator=g, dtype=torch.float64)
    torch.testing.assert_close(fs.jvp(theta, w)[:, -m:], w @ coef.T, rtol=0, atol=1e-12)
    torch.testing.assert_close(fs.gradient_norms(theta[0])[-m:], coef.norm(dim=-1), rtol=0, atol=1e-12)
    rows, rhs = fs.comparison_rows()
    assert rows.shape == (4 + 2 + m, k)
    assert torch.equal(rows[-m:], coef) and torch.equal(rhs[-m:], t)
    torch.testing.assert_close(theta @ rows.T - rhs, vals[:, 2:], rtol=0, atol=1e-12)
    # differentiable: the gradient of one row is its coefficient vector
    th = theta[0].clone().requires_grad_(True)
    fs.values(th)[-1].backward()
    torch.testing.assert_close(th.grad, coef[-1], rtol=0, atol=0)


def test_linear_feedback_in_reward_space_is_a_policy_comparison_row():
    """``from_reward_coefficients`` with ``w = d^rej - d^pref`` is the policy comparison: same values, same LP bounds."""
    from robrel_torch.solvers.lp import lp_bound

    for features in (None, 3):
        pr = random_problem(4, 2, 3, seed=5, features=features, demonstrations=1, trajectory_comparisons=3,
                            policy_comparisons=2)
        fs = pr.feasible_set
        lf = LinearFeedback.from_reward_coefficients(fs.space, fs.pc_coef, fs.pc_t)
        no_pc = torch.tensor([i < 4 for i in range(fs.n_constraints)])
        other = fs.select(no_pc).concat(FeasibleSet(fs.space, linear_feedback=lf))
        assert other.n_policy_comparisons == 0 and other.n_linear_feedback == 2
        theta = torch.rand(3, fs.space.dim, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
        torch.testing.assert_close(other.values(theta), fs.values(theta), rtol=0, atol=1e-12)
        for sense in ("min", "max"):
            assert abs(float(lp_bound(other, pr.c, sense).value - lp_bound(fs, pr.c, sense).value)) <= 1e-9


def test_linear_feedback_errors():
    space = RewardSpace.linear(torch.rand(2, 3, 2, 4, dtype=torch.float64))
    with pytest.raises(InputDataError, match="coefficients have k=3 columns, the reward space has k=4"):
        FeasibleSet(space, linear_feedback=LinearFeedback(torch.zeros(2, 3), torch.zeros(2)))
    with pytest.raises(InputDataError, match="expected a LinearFeedback"):
        FeasibleSet(space, linear_feedback=(torch.zeros(2, 4), torch.zeros(2)))
    with pytest.raises(InputDataError, match="expected 3 labels, got 1"):
        FeasibleSet(space, labels=["x"], linear_feedback=LinearFeedback(torch.zeros(3, 4), torch.zeros(3)))


def test_large_linear_feedback_is_one_matrix_product():
    """10^4 rows with k = 384 in float32: values are the product ``theta g^T - t``, the stack pads with zero rows."""
    g = torch.Generator().manual_seed(4)
    k, m = 384, 10_000
    space = RewardSpace.linear(torch.rand(2, 2, 2, k, generator=g), lower=-1.0, upper=1.0)
    coef, t = torch.randn(m, k, generator=g), torch.randn(m, generator=g)
    fs = FeasibleSet(space, linear_feedback=LinearFeedback(coef, t))
    assert fs.lf_coef.dtype == torch.float32 and fs.lf_coef.data_ptr() == coef.data_ptr()  # no copy
    theta = torch.rand(3, k, generator=g) * 2 - 1
    torch.testing.assert_close(fs.values(theta), theta @ coef.T - t, rtol=1e-6, atol=1e-4)
    small = FeasibleSet(space, linear_feedback=LinearFeedback(coef[:10], t[:10]))
    batch = FeasibleSet.stack([fs, small])
    assert batch.lf_coef.shape == (2, m, k) and bool((batch.lf_coef[1, 10:] == 0).all())
    vals = batch.values(torch.stack([theta, theta], 1))
    assert bool((vals[:, 1, 10:] == 0).all())


def test_demo_dynamics_is_cached_and_shared_by_derived_sets():
    pr = random_problem(70, 2, 3, seed=2, successors=3, demonstrations=2, trajectory_comparisons=3)
    fs = pr.feasible_set
    dyn = fs.demo_dynamics
    assert isinstance(dyn, SparseTransitions) and fs.demo_dynamics is dyn  # chosen once
    assert fs.with_thresholds(torch.zeros(fs.n_constraints)).demo_dynamics is dyn
    assert fs.concat(FeasibleSet(fs.space)).demo_dynamics is dyn
    batch = FeasibleSet.stack([fs, fs])
    assert batch.demo_dynamics is dyn and batch[1].demo_dynamics is dyn
    dense = fs.with_dynamics(False)
    assert dense.demo_dynamics is fs.demo_transitions and fs.demo_dynamics is dyn
    assert isinstance(fs.to(dtype=torch.float32).demo_dynamics, SparseTransitions)


def test_gradient_norms_of_segments_that_share_a_step_are_exact():
    """Two segments sharing step 1 with the same (state, action): that entry cancels, the row has two entries."""
    from robrel_torch import Trajectory, TrajectoryComparison

    space = RewardSpace.tabular(3, 2, 2)
    a = Trajectory(torch.tensor([0, 1]), torch.tensor([0, 1]), start=0)   # steps 0, 1: (0, 0), (1, 1)
    b = Trajectory(torch.tensor([1, 0]), torch.tensor([1, 1]), start=1)   # steps 1, 2: (1, 1), (0, 1)
    whole = Trajectory(torch.tensor([0, 1, 1]), torch.tensor([0, 1, 0]))
    fs = FeasibleSet(space, (), [TrajectoryComparison(a, b), TrajectoryComparison(whole, whole.__class__(
        torch.tensor([0, 0, 1]), torch.tensor([0, 1, 0])))])
    rows, _ = fs.comparison_rows()
    assert (rows[0] != 0).sum() == 2  # +r_2(0, 1) - r_0(0, 0): the shared step cancels
    norms = fs.gradient_norms(torch.zeros(space.dim, dtype=torch.float64))
    torch.testing.assert_close(norms, rows.norm(dim=-1), rtol=0, atol=1e-15)
    assert float(norms[0]) == pytest.approx(2 ** 0.5)


def test_a_linear_feedback_row_beyond_max_reward_is_refused_by_label():
    """A row scaled by 1e15 made HiGHS refuse the Slater LP ("Model error") for every method; its left side's reach
    over the space (sum |g_j| max(|lower_j|, |upper_j|) on a box, radius ||g|| on a ball) is now capped as rewards
    are."""
    from robrel_torch import LinearFeedback
    from robrel_torch.model.rewards import MAX_REWARD

    rows = torch.tensor([[1.0, -2.0, 0.5], [3e14, -4e14, 0.0]], dtype=torch.float64)
    lf = LinearFeedback(rows, torch.zeros(2, dtype=torch.float64))
    box = RewardSpace.parameters(3, lower=-1.0, upper=2.0)
    with pytest.raises(InputDataError, match=r"^prefs\.jsonl line 9: its left side reaches 1\.4e\+15 over the "
                                             r"reward space, beyond 1e\+12; rescale the row and its threshold$"):
        FeasibleSet(box, labels=["line 2", "prefs.jsonl line 9"], linear_feedback=lf)
    ball = RewardSpace.parameters(3, radius=1.0)
    with pytest.raises(InputDataError, match=r"linear feedback 2: its left side reaches 1e\+15"):
        FeasibleSet(ball, linear_feedback=LinearFeedback(rows * 2, torch.zeros(2, dtype=torch.float64)))
    at_limit = LinearFeedback(torch.tensor([[MAX_REWARD / 2, 0.0, 0.0]], dtype=torch.float64),
                              torch.zeros(1, dtype=torch.float64))
    assert FeasibleSet(box, linear_feedback=at_limit).n_linear_feedback == 1  # reach 1e12: allowed
