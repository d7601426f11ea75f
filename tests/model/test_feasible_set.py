"""Constraint tensors against direct, loop-based computations of each feedback's definition."""

import pytest
import torch

from robrel_torch import (
    Demonstration, FeasibleSet, InputDataError, PolicyComparison, RewardSpace, Trajectory, TrajectoryComparison,
    TrajectoryComparisons, backward_induction,
)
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
